"""The paper's per-class metrics (Tables 2-5) against hand computations."""

from __future__ import annotations

import numpy as np
import pytest

from furrow.errors import ClassifierError
from furrow.metrics.classifier import (
    confusion_matrix,
    macro_f1,
    overall_accuracy,
    per_class_metrics,
)


def test_confusion_layout_rows_predicted_columns_target():
    y_true = ["a", "a", "a", "b", "b", "c"]
    y_pred = ["a", "b", "a", "b", "c", "c"]
    cm = confusion_matrix(y_true, y_pred, ["a", "b", "c"])
    # cm[predicted, target]
    assert cm.tolist() == [[2, 0, 0], [1, 1, 0], [0, 1, 1]]


def test_metrics_by_hand():
    # rows predicted, columns target; N = 20
    cm = np.array([[6, 1, 0], [2, 5, 1], [0, 1, 4]])
    m = per_class_metrics(cm, ["a", "b", "c"])
    # class a: TP 6, FP 1 (row), FN 2 (column), TN 20 - 9 = 11
    assert np.isclose(m.loc["a", "recall"], 6 / 8)
    assert np.isclose(m.loc["a", "specificity"], 11 / 12)
    assert np.isclose(m.loc["a", "precision"], 6 / 7)
    assert np.isclose(m.loc["a", "accuracy"], 17 / 20)
    p, r = 6 / 7, 6 / 8
    assert np.isclose(m.loc["a", "f1"], 2 * p * r / (p + r))
    # class b: TP 5, FP 3, FN 2, TN 10
    assert np.allclose(
        m.loc["b", ["recall", "specificity", "precision", "accuracy"]].to_numpy(float),
        [5 / 7, 10 / 13, 5 / 8, 15 / 20],
    )
    # class c: TP 4, FP 1, FN 1, TN 14
    assert np.isclose(m.loc["c", "f1"], 0.8)
    assert m["support"].tolist() == [8, 7, 5] and m["predicted"].tolist() == [7, 8, 5]
    assert np.isclose(overall_accuracy(cm), 15 / 20)
    f1 = [2 * (6 / 7) * (6 / 8) / (6 / 7 + 6 / 8), 2 * (5 / 8) * (5 / 7) / (5 / 8 + 5 / 7), 0.8]
    assert np.isclose(macro_f1(cm), np.mean(f1))


def test_never_predicted_class_is_undefined_as_in_the_paper():
    # the paper's Table 2 gravel row: recall 0, precision and F1 "-"
    cm = np.array([[5, 2], [0, 0]])
    m = per_class_metrics(cm, ["x", "gravel"])
    assert m.loc["gravel", "recall"] == 0.0
    assert np.isnan(m.loc["gravel", "precision"]) and np.isnan(m.loc["gravel", "f1"])
    assert m.loc["gravel", "specificity"] == 1.0
    assert np.isclose(macro_f1(cm), (2 * 1.0 * (5 / 7) / (1 + 5 / 7) + 0.0) / 2)


def test_paper_table4_from_a_confusion_with_its_marginals():
    # a confusion matrix consistent with the paper's Table 4 (colour + proprio, test mix
    # 108 ploughed, 48 dirt road, 125 unploughed, 21 gravel): its recall and precision
    # columns and its 89.1 % of correct predictions
    cm = np.array([[106, 0, 1, 0], [2, 42, 18, 2], [0, 6, 104, 2], [0, 0, 2, 17]])
    assert cm.sum(axis=0).tolist() == [108, 48, 125, 21]
    m = per_class_metrics(cm, ["ploughed", "dirt road", "unploughed", "gravel"])
    assert np.allclose(np.round(100 * m["recall"], 1), [98.1, 87.5, 83.2, 81.0])
    assert np.allclose(np.round(100 * m["precision"], 1), [99.1, 65.6, 92.9, 89.5])
    assert np.allclose(np.round(100 * m["f1"], 1), [98.6, 75.0, 87.8, 85.0])
    assert round(100 * overall_accuracy(cm), 1) == 89.1


def test_bad_labels():
    with pytest.raises(ClassifierError, match="not among the classes"):
        confusion_matrix(["a"], ["z"], ["a", "b"])
    with pytest.raises(ClassifierError, match="predictions"):
        confusion_matrix(["a", "b"], ["a"], ["a", "b"])
