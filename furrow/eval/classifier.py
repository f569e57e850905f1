"""Classifier reports: the paper's per-class tables and confusion matrix for one feature set
under one protocol, as text, Markdown, CSV and a PNG figure.

The confusion matrix follows the paper's figure (MATLAB's ``plotconfusion`` layout): rows are
predicted classes, columns target classes; each cell holds the count and its share of all
patches; the extra column gives each predicted class's precision, the extra row each target
class's recall, and the bottom-right cell the overall accuracy.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from furrow.classify.cv import (
    PROTOCOLS,
    Predictions,
    cross_validate,
    cv_accuracies,
    headline_line,
    holdout,
)
from furrow.config import ClassifierConfig, FurrowConfig
from furrow.errors import ClassifierError, WriterError
from furrow.io.usable import RunUsage
from furrow.metrics.classifier import (
    METRIC_COLUMNS,
    UNKNOWN,
    confusion_matrix,
    macro_f1,
    overall_accuracy,
    per_class_metrics,
)

__all__ = [
    "PROTOCOLS",
    "ClassifierReport",
    "cv_accuracies",
    "evaluate_classifier",
    "headline_line",
    "evaluate_paths",
    "plot_confusion",
    "report_from_predictions",
    "write_report",
]

log = logging.getLogger(__name__)

_HEADER = {
    "recall": "Recall (%)",
    "specificity": "Specificity (%)",
    "precision": "Precision (%)",
    "accuracy": "Accuracy (%)",
    "f1": "F1-score (%)",
}


def _pct(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{100 * x:.1f}"


@dataclass
class ClassifierReport:
    """Metrics of one feature set under one protocol (fractions, not percentages)."""

    features: str
    protocol: str
    classes: list[str]
    confusion: np.ndarray
    per_class: pd.DataFrame
    overall_accuracy: float
    macro_f1: float
    n_patches: int
    n_runs: int
    fold_accuracies: list[float] = field(default_factory=list)
    dropped_classes: list[str] = field(default_factory=list)
    n_unclassified: int = 0
    predictions: pd.DataFrame | None = field(default=None, repr=False)
    usage: RunUsage | None = field(default=None, repr=False)
    n_rejected: int = 0
    """Patches labelled :data:`UNKNOWN` (``classifier.reject_below``): outside the confusion
    matrix and the metrics, which are those of the accepted patches."""
    cv: dict[str, float | None] = field(default_factory=dict)
    """Accuracy under both cross-validations (``grouped``, ``kfold``; None where the runs do
    not allow it), the headline beside this report's own protocol."""

    @property
    def coverage(self) -> float:
        """Share of the classified patches that were accepted (1 without rejection)."""
        n = self.n_patches + self.n_rejected
        return self.n_patches / n if n else float("nan")

    cv_splits: int = 5

    def headline(self) -> str:
        """``accuracy grouped by run X % (5-fold Y %)``: the figure for new runs first."""
        return headline_line(self.cv, f"{self.cv_splits}-fold")

    def per_class_table(self) -> pd.DataFrame:
        """The paper's table: one row per class, the five metrics in %, and the support."""
        t = self.per_class[METRIC_COLUMNS].map(lambda v: float(np.round(100 * v, 1)))
        t.columns = [_HEADER[c] for c in METRIC_COLUMNS]
        t["Patches"] = self.per_class["support"]
        return t

    def confusion_table(self) -> pd.DataFrame:
        """Confusion matrix as the paper's figure: rows predicted, columns target, cells
        ``count (share %)``, an extra column of precision and row of recall, and the overall
        accuracy at the bottom right."""
        cm = self.confusion
        n = cm.sum()
        pc = self.per_class
        rows = {}
        for i, c in enumerate(self.classes):
            cells = [f"{cm[i, j]} ({100 * cm[i, j] / n:.1f}%)" for j in range(len(self.classes))]
            rows[f"predicted {c}"] = cells + [_pct(pc["precision"].iloc[i]) + "%"]
        rows["recall"] = [_pct(v) + "%" for v in pc["recall"]] + [_pct(self.overall_accuracy) + "%"]
        cols = [f"target {c}" for c in self.classes] + ["precision"]
        return pd.DataFrame.from_dict(rows, orient="index", columns=cols)

    def summary_line(self) -> str:
        folds = ""
        if len(self.fold_accuracies) > 1:
            a = np.asarray(self.fold_accuracies)
            folds = f", folds {100 * a.mean():.1f} +- {100 * a.std():.1f} %"
        dropped = f"; left out (one run): {', '.join(self.dropped_classes)}" * bool(
            self.dropped_classes
        )
        rejected = (
            f"; {self.n_rejected} rejected as {UNKNOWN} (coverage {100 * self.coverage:.1f} %, "
            "accuracy of the accepted)"
        ) * bool(self.n_rejected)
        return (
            f"{self.features} / {self.protocol}: {self.n_patches} patches, {self.n_runs} runs, "
            f"accuracy {100 * self.overall_accuracy:.1f} %, macro F1 "
            f"{100 * self.macro_f1:.1f} %{folds}{dropped}{rejected}"
        )

    def to_markdown(self) -> str:
        """Per-class table and confusion matrix as Markdown."""

        def md(df: pd.DataFrame, index_name: str) -> str:
            head = "| " + " | ".join([index_name, *map(str, df.columns)]) + " |"
            sep = "|" + "---|" * (len(df.columns) + 1)
            body = [
                "| " + " | ".join([str(i), *[_cell(v) for v in r]]) + " |"
                for i, r in zip(df.index, df.astype(object).to_numpy(), strict=True)
            ]
            return "\n".join([head, sep, *body])

        parts = [
            f"### {self.features} ({self.protocol})",
            "",
            *([self.headline(), ""] if self.cv else []),
            self.summary_line(),
            *(["", self.usage.to_markdown().rstrip()] if self.usage is not None else []),
            "",
            md(self.per_class_table(), "Terrain type"),
            "",
            "Confusion matrix (rows predicted, columns target):",
            "",
            md(self.confusion_table(), ""),
        ]
        if self.n_unclassified:
            parts += ["", f"{self.n_unclassified} patch(es) left unclassified (drop policy)."]
        return "\n".join(parts) + "\n"

    def to_text(self) -> str:
        """Plain-text tables for the terminal, ending with ``overall accuracy: 0.912``."""
        with pd.option_context("display.width", 200, "display.max_columns", 20):
            pc = self.per_class_table().to_string(na_rep="-")
            cm = self.confusion_table().to_string()
        runs = f"runs: {self.usage.summary_line()}\n" if self.usage is not None else ""
        head = f"{self.headline()}\n" if self.cv else ""
        return (
            f"{head}{self.summary_line()}\n{runs}\n{pc}\n\n"
            "confusion (rows predicted, columns target):\n"
            f"{cm}\n\noverall accuracy: {self.overall_accuracy:.3f}\n"
            f"macro F1: {self.macro_f1:.3f}\n"
        )


def _cell(v: object) -> str:
    if isinstance(v, float):
        return "-" if not np.isfinite(v) else f"{v:.1f}"
    return str(v)


def report_from_predictions(pred: Predictions) -> ClassifierReport:
    """Metrics of out-of-sample predictions (unclassified patches are left out and counted;
    patches rejected as :data:`UNKNOWN` are left out of the metrics and counted apart)."""
    done = pred.table[pred.table["predicted_label"].notna()]
    rejected = done["predicted_label"].eq(UNKNOWN)
    t = done[~rejected]
    if t.empty:
        raise ClassifierError(
            f"{pred.features}: no patch was classified"
            + (f" ({int(rejected.sum())} rejected as {UNKNOWN})" if rejected.any() else "")
            + "; nothing to report"
        )
    classes = list(pred.classes)
    cm = confusion_matrix(t["label"], t["predicted_label"], classes)
    return ClassifierReport(
        features=pred.features,
        protocol=pred.protocol,
        classes=classes,
        confusion=cm,
        per_class=per_class_metrics(cm, classes),
        overall_accuracy=overall_accuracy(cm),
        macro_f1=macro_f1(cm),
        n_patches=len(t),
        n_runs=int(pred.table["run"].nunique()),
        fold_accuracies=pred.fold_accuracies(),
        dropped_classes=list(pred.dropped_classes),
        n_unclassified=pred.n_unclassified,
        predictions=pred.table,
        n_rejected=int(rejected.sum()),
    )


def evaluate_classifier(
    table: pd.DataFrame,
    features: str,
    protocol: str = "kfold",
    config: ClassifierConfig | None = None,
    test_table: pd.DataFrame | None = None,
    with_cv: bool = False,
) -> ClassifierReport:
    """Evaluate a classifier on ``features`` with ``protocol`` (``kfold``, ``grouped``, or
    ``holdout`` with ``test_table``) and compute the paper's metrics. ``with_cv`` (kfold or
    grouped): also run the other cross-validation, so that the report heads with the grouped
    figure and the k-fold one beside it (``report.cv``).

    Raises:
        ClassifierError: see :func:`furrow.classify.cross_validate` and
            :func:`furrow.classify.holdout`.
    """
    if protocol == "holdout":
        if test_table is None:
            raise ClassifierError("the holdout protocol needs test runs (--test RUNS)")
        return report_from_predictions(holdout(table, test_table, features, config))
    report = report_from_predictions(cross_validate(table, features, protocol, config))
    if with_cv:
        other = "kfold" if protocol == "grouped" else "grouped"
        report.cv = {protocol: report.overall_accuracy}
        report.cv_splits = (config or ClassifierConfig()).n_splits
        try:
            rep2 = report_from_predictions(cross_validate(table, features, other, config))
            report.cv[other] = rep2.overall_accuracy
        except ClassifierError as err:
            log.info("%s CV beside the %s one: not possible (%s)", other, protocol, err)
            report.cv[other] = None
    return report


def evaluate_paths(
    paths: Sequence[str | Path],
    features: str | None = None,
    protocol: str = "kfold",
    config: FurrowConfig | None = None,
    test_paths: Sequence[str | Path] | None = None,
    out_dir: str | Path | None = None,
    strict: bool = False,
) -> ClassifierReport:
    """The job behind ``furrow eval classifier``: features from the labelled runs at
    ``paths`` (proprio CSV trees, image folders, bags), then :func:`evaluate_classifier`;
    writes the report to ``out_dir`` when given.

    Runs that cannot serve are skipped with a warning
    (:func:`furrow.jobs.chain.usable_feature_table`); the report's ``usage`` (its text,
    Markdown and ``_runs.csv``) names them. ``strict``: fail on the first instead.

    Raises:
        FurrowError: no usable run, or with ``strict`` the first unusable one's error.
        ClassifierError: a class has fewer patches or runs than the protocol needs.
    """
    from furrow.jobs.chain import usable_feature_table

    cfg = config or FurrowConfig()
    spec = features or cfg.classifier.features
    what = "eval classifier"
    table, usage = usable_feature_table(paths, cfg, spec, strict=strict, what=what)
    test = None
    if test_paths:
        test, test_usage = usable_feature_table(
            test_paths, cfg, spec, strict=strict, what=f"{what} (--test)"
        )
        usage.merge(test_usage)
    report = evaluate_classifier(table, spec, protocol, cfg.classifier, test, with_cv=True)
    report.usage = usage
    if out_dir is not None:
        write_report(report, out_dir)
    return report


def write_report(report: ClassifierReport, out_dir: str | Path, stem: str | None = None) -> dict:
    """Write ``<stem>_per_class.csv``, ``<stem>_confusion.csv`` (counts, rows predicted),
    ``<stem>_predictions.csv``, ``<stem>.md`` and ``<stem>_confusion.png`` into ``out_dir``;
    the stem defaults to ``classifier_<features>_<protocol>``. Returns the paths by kind.

    Raises:
        WriterError: the folder cannot be written.
    """
    d = Path(out_dir)
    name = stem or f"classifier_{report.features.replace('+', '-')}_{report.protocol}"
    paths = {
        "per_class": d / f"{name}_per_class.csv",
        "confusion": d / f"{name}_confusion.csv",
        "markdown": d / f"{name}.md",
        "png": d / f"{name}_confusion.png",
    }
    try:
        d.mkdir(parents=True, exist_ok=True)
        report.per_class.to_csv(paths["per_class"], float_format="%.6f")
        cm = pd.DataFrame(
            report.confusion,
            index=pd.Index(report.classes, name="predicted\\target"),
            columns=report.classes,
        )
        cm.to_csv(paths["confusion"])
        paths["markdown"].write_text(report.to_markdown())
        if report.predictions is not None:
            paths["predictions"] = d / f"{name}_predictions.csv"
            report.predictions.to_csv(paths["predictions"], index=False)
        if report.usage is not None:
            paths["runs"] = d / f"{name}_runs.csv"
            paths["runs"].write_text(report.usage.to_csv())
        plot_confusion(report, paths["png"])
    except OSError as err:
        raise WriterError(f"{d}: cannot write the classifier report ({err})") from None
    return paths


def plot_confusion(report: ClassifierReport, path: str | Path) -> Path:
    """The confusion matrix as a PNG in the paper's layout (rows predicted, columns target,
    counts and shares, precision column, recall row, overall accuracy bottom right)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend state
    from matplotlib.patches import Rectangle

    cm = report.confusion
    k = len(report.classes)
    n = cm.sum()
    pc = report.per_class
    fig = Figure(figsize=(1.5 * (k + 1) + 1.5, 1.2 * (k + 1) + 1.2))
    ax = fig.subplots()
    for i in range(k + 1):
        for j in range(k + 1):
            if i < k and j < k:
                colour = "#9be39b" if i == j else "#f2a5a5"
                text = f"{cm[i, j]}\n{100 * cm[i, j] / n:.1f}%"
            else:
                colour = "#d0d0d0" if (i < k or j < k) else "#a8c4e8"
                if i < k:
                    v = pc["precision"].iloc[i]
                elif j < k:
                    v = pc["recall"].iloc[j]
                else:
                    v = report.overall_accuracy
                text = f"{_pct(v)}%\n{_pct(1 - v) if np.isfinite(v) else '-'}%"
            ax.add_patch(Rectangle((j, i), 1, 1, facecolor=colour, edgecolor="white"))
            ax.text(j + 0.5, i + 0.5, text, ha="center", va="center", fontsize=9)
    ax.set_xlim(0, k + 1)
    ax.set_ylim(k + 1, 0)
    ax.set_xticks(np.arange(k) + 0.5, report.classes, rotation=30, ha="right")
    ax.set_yticks(np.arange(k) + 0.5, report.classes)
    ax.set_xlabel("Target class")
    ax.set_ylabel("Output (predicted) class")
    ax.set_title(f"{report.features} ({report.protocol})")
    ax.set_aspect("equal")
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p, dpi=120)
    return p
