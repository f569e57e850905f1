"""Evaluation protocols: stratified k-fold (the paper's), grouped by run, held-out runs.

Each returns :class:`Predictions`: one row per evaluated patch with its true and predicted
label, the sub-model used, the fold, and the class scores. Patches of one run are strongly
correlated, so plain k-fold (which splits runs between training and test) is optimistic;
grouped cross-validation keeps every run whole on one side, and is the honest figure for new
runs. Classes with fewer than two runs cannot be grouped-validated and are left out (named in
``dropped_classes``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

from furrow.classify.model import TerrainClassifier
from furrow.config import ClassifierConfig
from furrow.errors import ClassifierError
from furrow.metrics.classifier import UNKNOWN

__all__ = [
    "PROTOCOLS",
    "Predictions",
    "accepted_accuracy",
    "cross_validate",
    "cv_accuracies",
    "headline_line",
    "holdout",
]

log = logging.getLogger(__name__)

PROTOCOLS = ("kfold", "grouped", "holdout")


@dataclass
class Predictions:
    """Out-of-sample predictions of one protocol.

    ``table`` has ``run``, ``patch_id``, ``label`` (true), ``predicted_label``,
    ``predicted_by``, ``fold`` and ``score_<class>``; unclassified patches (``drop`` policy, or
    no set available) have ``predicted_label`` None and count as errors in no metric.
    """

    protocol: str
    features: str
    classes: list[str]
    table: pd.DataFrame
    dropped_classes: list[str] = field(default_factory=list)
    n_unclassified: int = 0

    def fold_accuracies(self) -> list[float]:
        """Accuracy per fold over the accepted patches (neither unclassified nor
        :data:`~furrow.metrics.classifier.UNKNOWN`)."""
        p = self.table["predicted_label"]
        t = self.table[p.notna() & p.ne(UNKNOWN)]
        return [float((g["predicted_label"] == g["label"]).mean()) for _, g in t.groupby("fold")]


def _labelled(table: pd.DataFrame) -> pd.DataFrame:
    if "label" not in table.columns or table["label"].isna().all():
        raise ClassifierError("evaluation needs labelled patches; the table has no labels")
    t = table[table["label"].notna()].reset_index(drop=True)
    t["label"] = t["label"].astype(str)
    return t


def _run_folds(
    table: pd.DataFrame,
    splits: list[tuple[np.ndarray, np.ndarray]],
    features: str,
    cfg: ClassifierConfig,
    protocol: str,
    dropped: list[str],
) -> Predictions:
    parts = []
    for k, (train, test) in enumerate(splits):
        model = TerrainClassifier.from_config(cfg, features).fit(table.iloc[train])
        pred = model.predict(table.iloc[test])
        part = table.iloc[test][["run", "patch_id", "label"]].join(pred)
        part["fold"] = k
        parts.append(part)
    out = pd.concat(parts).sort_index()
    classes = sorted(table["label"].unique())
    for c in classes:  # a class missing from one fold's training leaves NaN scores
        col = f"score_{c}"
        if col not in out.columns:
            out[col] = np.nan
    score_cols = [f"score_{c}" for c in classes]
    out = out[["run", "patch_id", "label", "predicted_label", "predicted_by", "fold", *score_cols]]
    n_un = int(out["predicted_label"].isna().sum())
    return Predictions(protocol, features, classes, out.reset_index(drop=True), dropped, n_un)


def cross_validate(
    table: pd.DataFrame,
    features: str,
    protocol: str = "kfold",
    config: ClassifierConfig | None = None,
) -> Predictions:
    """Cross-validated predictions of a classifier on ``features`` over the labelled rows.

    ``protocol="kfold"``: stratified k-fold with shuffling (the paper's 5-fold; patches of one
    run fall on both sides). ``protocol="grouped"``: stratified k-fold by run
    (``StratifiedGroupKFold``, no run on both sides), over the classes that have at least two
    runs. ``config.n_splits`` folds, shuffled with ``config.random_state``.

    Raises:
        ClassifierError: unknown protocol, no labels, or too few patches/runs for the folds.
    """
    cfg = config or ClassifierConfig()
    t = _labelled(table)
    dropped: list[str] = []
    if protocol == "kfold":
        counts = t["label"].value_counts()
        n_min = int(counts.min())
        if n_min < cfg.n_splits:
            small = sorted(c for c, n in counts.items() if n < cfg.n_splits)
            raise ClassifierError(
                f"{cfg.n_splits}-fold needs >= {cfg.n_splits} patches per class; class "
                f"{small[0]!r} has {int(counts[small[0]])}"
                + (f" (also short: {', '.join(small[1:])})" if len(small) > 1 else "")
                + "; add runs of it or lower classifier.n_splits"
            )
        cv = StratifiedKFold(cfg.n_splits, shuffle=True, random_state=cfg.random_state)
        splits = list(cv.split(np.zeros(len(t)), t["label"]))
    elif protocol == "grouped":
        runs_per_class = t.groupby("label")["run"].nunique()
        dropped = sorted(runs_per_class[runs_per_class < 2].index)
        if dropped:
            log.info("grouped CV: classes with one run left out: %s", ", ".join(dropped))
            t = t[~t["label"].isin(dropped)].reset_index(drop=True)
        if t["label"].nunique() < 2:
            one = f" (one run only: {', '.join(dropped)})" if dropped else ""
            raise ClassifierError(
                "grouped cross-validation needs two or more classes with at least two runs "
                f"each{one}; add runs or use --protocol kfold"
            )
        n_groups = t["run"].nunique()
        n_splits = min(cfg.n_splits, n_groups)
        cv = StratifiedGroupKFold(n_splits, shuffle=True, random_state=cfg.random_state)
        splits = list(cv.split(np.zeros(len(t)), t["label"], groups=t["run"]))
    elif protocol == "holdout":
        raise ClassifierError("the holdout protocol needs separate test runs: use holdout()")
    else:
        raise ClassifierError(f"unknown protocol {protocol!r}; use one of {', '.join(PROTOCOLS)}")
    return _run_folds(t, splits, features, cfg, protocol, dropped)


def holdout(
    train_table: pd.DataFrame,
    test_table: pd.DataFrame,
    features: str,
    config: ClassifierConfig | None = None,
) -> Predictions:
    """Train on ``train_table``, predict the independent runs of ``test_table`` (the paper's
    protocol for its Tables 2-5). Test patches of classes absent from training are kept (they
    can only be errors).

    Raises:
        ClassifierError: a run is in both tables, or either table has no labels.
    """
    cfg = config or ClassifierConfig()
    tr, te = _labelled(train_table), _labelled(test_table)
    shared = set(tr["run"]) & set(te["run"])
    if shared:
        raise ClassifierError(
            f"run(s) {', '.join(sorted(shared))} are in both the training and the test set"
        )
    model = TerrainClassifier.from_config(cfg, features).fit(tr)
    pred = model.predict(te)
    out = te[["run", "patch_id", "label"]].join(pred)
    out["fold"] = 0
    classes = sorted(set(model.classes_) | set(te["label"]))
    for c in classes:
        if f"score_{c}" not in out.columns:
            out[f"score_{c}"] = 0.0
    cols = ["run", "patch_id", "label", "predicted_label", "predicted_by", "fold"]
    out = out[cols + [f"score_{c}" for c in classes]]
    n_un = int(out["predicted_label"].isna().sum())
    return Predictions("holdout", features, classes, out.reset_index(drop=True), [], n_un)


def accepted_accuracy(pred: Predictions) -> float:
    """Share of the accepted patches (classified, not :data:`UNKNOWN`) labelled right."""
    p = pred.table["predicted_label"]
    ok = p.notna() & p.ne(UNKNOWN)
    if not ok.any():
        raise ClassifierError(f"{pred.features}: no patch was classified; nothing to score")
    return float((p[ok] == pred.table.loc[ok, "label"]).mean())


def cv_accuracies(
    table: pd.DataFrame, features: str, config: ClassifierConfig | None = None
) -> tuple[dict[str, float | None], list[str]]:
    """Overall accuracy of ``features`` on ``table`` under grouped-by-run CV (the headline:
    a new run is what a user has) and stratified k-fold (the paper's, beside it), and why a
    protocol could not run (None for it)."""
    out: dict[str, float | None] = {}
    notes: list[str] = []
    for protocol in ("grouped", "kfold"):
        try:
            out[protocol] = accepted_accuracy(cross_validate(table, features, protocol, config))
        except ClassifierError as err:
            out[protocol] = None
            notes.append(f"{protocol}: {err}")
    return out, notes


def headline_line(cv: dict[str, float | None], kfold_name: str = "5-fold") -> str:
    """``accuracy grouped by run 91.2 % (5-fold 95.0 %)`` from :func:`cv_accuracies`."""

    def pct(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.1f} %"

    return f"accuracy grouped by run {pct(cv.get('grouped'))} ({kfold_name} {pct(cv.get('kfold'))})"
