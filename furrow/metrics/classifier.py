"""Per-class classifier metrics exactly as the paper's Tables 2-5, and its confusion matrix.

The confusion matrix is laid out as the paper's figure: **rows are predicted classes,
columns are target (true) classes**; ``cm[i, j]`` counts patches of target class j predicted
as class i. Each class is scored one-vs-rest, with TP = cm[i, i], FP = row i minus TP,
FN = column i minus TP, TN = the rest:

- recall (true positive rate) = TP / (TP + FN)
- specificity (true negative rate) = TN / (TN + FP)
- precision (positive predictive value) = TP / (TP + FP)
- accuracy = (TP + TN) / N
- F1 = 2 precision recall / (precision + recall)

Undefined ratios (0 / 0: a class never predicted, or never present) are NaN, printed as the
paper's "-". Values are fractions (0.912), formatted as percentages only when written.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from furrow.errors import ClassifierError

__all__ = [
    "METRIC_COLUMNS",
    "UNKNOWN",
    "confusion_matrix",
    "expected_calibration_error",
    "macro_f1",
    "overall_accuracy",
    "per_class_metrics",
]

METRIC_COLUMNS = ["recall", "specificity", "precision", "accuracy", "f1"]

UNKNOWN = "unknown"
"""The label of a patch the classifier rejects (``classifier.reject_below``): no class of its
model, so no row of a confusion matrix; reports count such patches apart (coverage)."""


def confusion_matrix(
    y_true: Sequence[object], y_pred: Sequence[object], classes: Sequence[object]
) -> np.ndarray:
    """(K, K) int64 counts, rows predicted, columns target, in the order of ``classes``.

    Raises:
        ClassifierError: lengths differ, or a label is not one of ``classes``.
    """
    yt, yp = np.asarray(y_true, dtype=object), np.asarray(y_pred, dtype=object)
    if yt.shape != yp.shape:
        raise ClassifierError(f"{yt.size} true labels but {yp.size} predictions")
    index = {c: i for i, c in enumerate(classes)}
    unknown = {v for v in np.concatenate([yt, yp]) if v not in index}
    if unknown:
        raise ClassifierError(
            f"label(s) {', '.join(map(str, sorted(map(str, unknown))))} not among the classes "
            f"{', '.join(map(str, classes))}"
        )
    k = len(classes)
    ti = np.array([index[v] for v in yt], dtype=np.int64)
    pi = np.array([index[v] for v in yp], dtype=np.int64)
    return np.bincount(pi * k + ti, minlength=k * k).reshape(k, k)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    num, den = np.asarray(num, float), np.asarray(den, float)
    out = np.full(np.broadcast(num, den).shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


def per_class_metrics(cm: np.ndarray, classes: Sequence[object]) -> pd.DataFrame:
    """One row per class (index: the class), columns :data:`METRIC_COLUMNS` (fractions) and
    ``support`` (patches of that target class) and ``predicted`` (patches predicted as it)."""
    cm = np.asarray(cm, dtype=np.float64)
    n = cm.sum()
    tp = np.diag(cm)
    fp = cm.sum(axis=1) - tp
    fn = cm.sum(axis=0) - tp
    tn = n - tp - fp - fn
    recall = _ratio(tp, tp + fn)
    precision = _ratio(tp, tp + fp)
    table = pd.DataFrame(
        {
            "recall": recall,
            "specificity": _ratio(tn, tn + fp),
            "precision": precision,
            "accuracy": _ratio(tp + tn, np.full_like(tp, n)),
            "f1": _ratio(2 * precision * recall, precision + recall),
            "support": cm.sum(axis=0).astype(np.int64),
            "predicted": cm.sum(axis=1).astype(np.int64),
        },
        index=pd.Index([str(c) for c in classes], name="class"),
    )
    return table


def overall_accuracy(cm: np.ndarray) -> float:
    """Fraction of all patches on the diagonal (the paper's bottom-right cell)."""
    cm = np.asarray(cm, dtype=np.float64)
    return float(np.trace(cm) / cm.sum()) if cm.sum() > 0 else float("nan")


def macro_f1(cm: np.ndarray) -> float:
    """Unweighted mean of the per-class F1 over the classes that occur as targets; a class
    present but never predicted correctly counts as F1 = 0."""
    cm = np.asarray(cm, dtype=np.float64)
    present = cm.sum(axis=0) > 0
    f1 = per_class_metrics(cm, range(len(cm)))["f1"].to_numpy()
    f1 = np.where(np.isnan(f1), 0.0, f1)
    return float(f1[present].mean()) if present.any() else float("nan")


def expected_calibration_error(
    p_top: Sequence[float] | np.ndarray, correct: Sequence[bool] | np.ndarray, bins: int = 10
) -> float:
    """Top-label expected calibration error: over ``bins`` equal-width bins of the predicted
    class's probability ``p_top``, the sum of |accuracy - mean probability| weighted by the
    bin's share of the samples (0: every probability is the frequency it is right with).

    Raises:
        ClassifierError: lengths differ, or no sample.
    """
    p = np.asarray(p_top, dtype=np.float64)
    ok = np.asarray(correct, dtype=bool)
    if p.shape != ok.shape or p.size == 0:
        raise ClassifierError(f"calibration error: {p.size} probabilities, {ok.size} outcomes")
    k = np.clip((p * bins).astype(np.int64), 0, bins - 1)
    acc = np.bincount(k, ok.astype(np.float64), bins)
    conf = np.bincount(k, p, bins)
    return float(np.abs(acc - conf).sum() / p.size)
