"""Calibrated probabilities, the reject option, run balancing and the stacked fusion of the
terrain classifier, on small synthetic FeatureTables with known answers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from furrow.classify import UNKNOWN, TerrainClassifier, cross_validate, holdout, run_weights
from furrow.classify.sets import spec_name
from furrow.config import ClassifierConfig
from furrow.errors import ClassifierError
from furrow.eval.classifier import cv_accuracies, report_from_predictions
from furrow.features.table import FEATURE_SETS, concat_tables, finalize_table
from furrow.mapping.layers import MapLayers, encode_labels
from furrow.metrics.classifier import expected_calibration_error

COLOUR = FEATURE_SETS["colour"]
PROPRIO = ["fr", "az_rms_m_s2", "az_std_m_s2"]
CLASSES = ["dirt_road", "gravel", "ploughed"]


def table(n_per_run=40, runs_per_class=3, seed=0, sep=1.2, run_offset=0.0, proprio_sep=1.2):
    """Three classes, several runs each. Colour: class centres ``sep`` apart on a circle
    (overlapping classes, so probabilities matter). Proprio: the class offset
    ``proprio_sep`` plus a per-run offset of std ``run_offset`` (a modality that does not
    transfer between runs when that is large)."""
    rng = np.random.default_rng(seed)
    parts = []
    for k, cls in enumerate(CLASSES):
        for r in range(runs_per_class):
            n = n_per_run
            c = rng.normal(0, 1, (n, len(COLOUR)))
            c[:, :2] += sep * np.array([np.cos(2.1 * k), np.sin(2.1 * k)])
            p = rng.normal(0, 1, (n, 3))
            p[:, 0] += proprio_sep * k
            p += rng.normal(0, run_offset, 3) * 1.0
            t = pd.DataFrame(c, columns=COLOUR)
            t[PROPRIO] = p
            t.insert(0, "patch_id", np.arange(n))
            t.insert(1, "run", f"{cls}/{seed}-{r}")
            t.insert(2, "t_start_ns", np.arange(n) * 1_400_000_000)
            t.insert(3, "t_end_ns", (np.arange(n) + 1) * 1_400_000_000)
            t["label"] = cls
            parts.append(finalize_table(t))
    return concat_tables(parts)


def test_calibrated_probabilities_are_reliable():
    train, test = table(n_per_run=150, seed=0), table(n_per_run=150, seed=1)
    model = TerrainClassifier("colour").fit(train)
    pred = model.predict(test)
    scores = pred[[f"score_{c}" for c in model.classes_]].to_numpy()
    assert np.allclose(scores.sum(axis=1), 1.0)
    p_top = scores.max(axis=1)
    correct = (pred["predicted_label"] == test["label"]).to_numpy()
    # overlapping classes: neither sure nor hopeless, so the probabilities have work to do
    assert 0.6 < correct.mean() < 0.9
    assert p_top.min() < 0.6
    ece = expected_calibration_error(p_top, correct)
    assert ece < 0.05, ece
    # the measure itself: always right at 0.75 is off by 0.25
    assert expected_calibration_error(np.full(4, 0.75), np.ones(4, bool)) == pytest.approx(0.25)
    # a mean confidence that matches the accuracy (an SVM's raw votes would not)
    assert abs(p_top.mean() - correct.mean()) < 0.03


def test_reject_below_labels_unknown_and_reports_coverage():
    train, test = table(seed=0), table(seed=1)
    base = TerrainClassifier("colour").fit(train)
    thr = 0.6
    rej = TerrainClassifier("colour", reject_below=thr).fit(train)
    p0, p1 = base.predict(test), rej.predict(test)
    score_of_pred = np.array(
        [p0.loc[i, f"score_{c}"] for i, c in zip(p0.index, p0["predicted_label"], strict=True)]
    )
    low = score_of_pred < thr
    assert low.any() and not low.all()
    assert (p1.loc[low, "predicted_label"] == UNKNOWN).all()
    assert (p1.loc[~low, "predicted_label"] == p0.loc[~low, "predicted_label"]).all()
    # accepted patches are right more often than all of them
    ok = (p0["predicted_label"] == test["label"]).to_numpy()
    assert ok[~low].mean() > ok.mean()
    # the protocols and the report count them apart
    cfg = ClassifierConfig(reject_below=thr)
    rep = report_from_predictions(holdout(train, test, "colour", cfg))
    assert rep.n_rejected == int(low.sum())
    assert rep.n_patches == int((~low).sum())
    assert np.isclose(rep.overall_accuracy, ok[~low].mean())
    assert "rejected as unknown" in rep.summary_line()
    assert UNKNOWN not in rep.classes
    # map layers take it as no class: -1 in the numeric layers, the word in the label strings
    lab = np.array(["gravel", UNKNOWN, ""], dtype=object)
    assert encode_labels(lab, CLASSES).tolist() == [1, -1, -1]
    layers = MapLayers(
        t_ns=np.arange(3, dtype=np.int64),
        position_xyz_m=np.zeros((3, 3)),
        label=lab,
        class_names=tuple(CLASSES),
    )
    assert layers.label_index.tolist() == [1, -1, -1]
    with pytest.raises(ClassifierError, match="reject_below"):
        TerrainClassifier("colour", reject_below=1.5)
    renamed = train.assign(label=train["label"].replace("gravel", UNKNOWN))
    with pytest.raises(ClassifierError, match="rename it"):
        TerrainClassifier("colour").fit(renamed)


def test_run_weights_give_every_run_of_a_class_the_same_weight():
    y = np.array(["a"] * 10 + ["a"] * 30 + ["b"] * 20)
    runs = np.array(["r1"] * 10 + ["r2"] * 30 + ["r3"] * 20)
    w = run_weights(y, runs)
    assert np.isclose(w[:10].sum(), w[10:40].sum())  # the two runs of a weigh the same
    assert np.isclose(w[:40].sum(), 40) and np.isclose(w[40:].sum(), 20)  # class totals kept


def test_stack_does_not_fall_below_its_best_member():
    # proprio separates the classes within a run but carries a large per-run offset: 5-fold
    # over patches believes it, a new run does not
    kw = dict(run_offset=8.0, proprio_sep=3.0, sep=2.0, runs_per_class=5, n_per_run=30)
    train, test = table(seed=0, **kw), table(seed=5, **kw)
    concat = TerrainClassifier("colour+proprio", fusion="concat").fit(train)
    stack = TerrainClassifier("colour+proprio").fit(train)
    colour = TerrainClassifier("colour").fit(train)

    def acc(m):
        return float((m.predict(test)["predicted_label"] == test["label"]).mean())

    st = stack.stacks_[("colour", "proprio")]
    assert st.protocol == "grouped"
    assert set(st.cv_accuracy) == {"colour", "proprio", "colour+proprio", "stack"}
    # out of fold (grouped by run) colour alone is well above the joint SVM, and takes over
    assert st.chosen == "colour"
    assert st.cv_accuracy["colour"] > st.cv_accuracy["colour+proprio"] + 0.1
    assert acc(stack) >= acc(colour) - 0.02
    assert acc(stack) > acc(concat) + 0.05
    # scores are probabilities either way
    s = stack.predict(test)[[f"score_{c}" for c in CLASSES]].to_numpy()
    assert np.allclose(s.sum(axis=1), 1.0)


def test_no_stack_without_three_runs_per_class():
    # folds within a run would favour the set that memorises it: the joint SVM instead
    for n_runs in (1, 2):  # with two, each grouped fold trains on one run per class
        t = table(runs_per_class=n_runs, run_offset=3.0)
        m = TerrainClassifier("colour+proprio").fit(t)
        c = TerrainClassifier("colour+proprio", fusion="concat").fit(t)
        assert m.stacks_ == {}
        assert m.predict(t)["predicted_label"].equals(c.predict(t)["predicted_label"])


def test_stack_uses_both_modalities_when_both_transfer():
    train, test = table(seed=0, sep=1.0, proprio_sep=1.0), table(seed=3, sep=1.0, proprio_sep=1.0)
    stack = TerrainClassifier("colour+proprio").fit(train)
    colour = TerrainClassifier("colour").fit(train)
    proprio = TerrainClassifier("proprio").fit(train)

    def acc(m):
        return float((m.predict(test)["predicted_label"] == test["label"]).mean())

    assert acc(stack) > max(acc(colour), acc(proprio)) + 0.02


def test_training_reports_grouped_and_kfold():
    t = table(n_per_run=10)
    cv, notes = cv_accuracies(t, "colour", ClassifierConfig())
    assert set(cv) == {"grouped", "kfold"} and not notes
    assert all(0.5 < v <= 1 for v in cv.values())
    one_run = t[t["run"].str.endswith("-0")]
    cv1, notes1 = cv_accuracies(one_run, "colour", ClassifierConfig())
    assert cv1["grouped"] is None and cv1["kfold"] is not None and "grouped" in notes1[0]
    rep = report_from_predictions(cross_validate(t, "colour", "kfold"))
    assert rep.cv == {}


def test_the_report_shows_the_models_cross_validated_accuracy():
    from furrow.mapping.report import overview_rows

    rows = overview_rows({"model_cv_accuracy": {"grouped": 0.812, "kfold": 0.95}})
    (row,) = [r for r in rows if r[0] == "Terrain model, cross-validated"]
    assert row[1] == "by run 81.2 % / 5-fold 95.0 %"
    rows = overview_rows({"model_cv_accuracy": {"grouped": None, "kfold": 0.9}})
    assert [r[1] for r in rows if r[0].startswith("Terrain model")] == [
        "by run n/a / 5-fold 90.0 %"
    ]


def test_a_candidate_replaces_the_joint_svm_only_when_significantly_better():
    from furrow.classify.model import _significantly_better

    runs = np.repeat(np.arange(12), 10)
    joint = np.tile(np.r_[np.ones(7), np.zeros(3)], 12).astype(bool)  # 70 % in every run
    better = np.tile(np.r_[np.ones(9), np.zeros(1)], 12).astype(bool)  # 90 % in every run
    assert _significantly_better({"j": joint, "b": better}, "j", runs) == "b"
    # 90 % on average, but from runs at 100 % and at 40 %: no evidence it transfers
    mixed = better.copy()
    for r in range(0, 12, 3):
        mixed[runs == r] = np.r_[np.ones(4), np.zeros(6)].astype(bool)
    for r in [r for r in range(12) if r % 3]:
        mixed[runs == r] = True
    assert mixed.mean() > joint.mean()
    assert _significantly_better({"j": joint, "m": mixed}, "j", runs) == "j"


def _acc(model, test):
    return float((model.predict(test)["predicted_label"] == test["label"]).mean())


def test_late_fusion_does_not_fall_below_its_best_member_with_two_runs_per_class():
    # proprio separates the classes within a run but not across runs; two runs per class, as
    # the demo's out-and-back training: the stack does not engage, the late fusion does
    kw = dict(run_offset=8.0, proprio_sep=3.0, sep=2.0, runs_per_class=2, n_per_run=30)
    train, test = table(seed=0, **kw), table(seed=5, **kw)
    late = TerrainClassifier("colour+proprio", fusion="late").fit(train)
    concat = TerrainClassifier("colour+proprio", fusion="concat").fit(train)
    colour = TerrainClassifier("colour").fit(train)
    pool = late.pools_[("colour", "proprio")]
    assert [spec_name(m) for m in pool.members] == ["colour", "proprio", "colour+proprio"]
    assert pool.weights[0] > 0 and pool.weights[1] == 0.0  # proprio does not transfer
    assert pool.cv_accuracy["pool"] >= max(v for k, v in pool.cv_accuracy.items() if k != "pool")
    assert _acc(late, test) >= _acc(colour, test) - 0.02
    assert _acc(late, test) > _acc(concat, test) + 0.2
    s = late.predict(test)[[f"score_{c}" for c in CLASSES]].to_numpy()
    assert np.allclose(s.sum(axis=1), 1.0)


def test_late_fusion_round_trips_with_its_weights_in_the_sidecar(tmp_path):
    import json

    from furrow.classify import load_model, save_model

    train, test = table(seed=0, sep=1.0, proprio_sep=1.0), table(seed=3, sep=1.0, proprio_sep=1.0)
    late = TerrainClassifier("colour+proprio", fusion="late").fit(train)
    d = save_model(late, tmp_path / "m")
    (pool,) = json.loads((d / "model.json").read_text())["pools"]
    assert pool["members"] == ["colour", "proprio", "colour+proprio"]
    assert pool["weights"] == late.pools_[("colour", "proprio")].weights
    loaded, _ = load_model(d)
    pd.testing.assert_frame_equal(loaded.predict(test), late.predict(test))


def test_late_fusion_uses_both_modalities_when_both_transfer():
    train, test = table(seed=0, sep=1.0, proprio_sep=1.0), table(seed=3, sep=1.0, proprio_sep=1.0)
    late = TerrainClassifier("colour+proprio", fusion="late").fit(train)
    pool = late.pools_[("colour", "proprio")]
    assert pool.weights[0] > 0 and pool.weights[1] > 0
    best = max(_acc(TerrainClassifier(s).fit(train), test) for s in ("colour", "proprio"))
    assert _acc(late, test) > best + 0.03


def test_late_fusion_needs_two_classes_with_two_runs():
    t = table(runs_per_class=1, run_offset=3.0)
    late = TerrainClassifier("colour+proprio", fusion="late").fit(t)
    concat = TerrainClassifier("colour+proprio", fusion="concat").fit(t)
    assert late.pools_ == {}
    assert late.predict(t)["predicted_label"].equals(concat.predict(t)["predicted_label"])


def test_pool_weights_drop_a_member_that_is_confidently_wrong():
    from furrow.classify.model import pool_weights, pooled_log_proba

    rng = np.random.default_rng(0)
    n, k = 300, 3
    y = rng.integers(0, k, n)
    good = np.full((n, k), 0.15)
    good[np.arange(n), y] = 0.7  # right, moderately sure
    bad = np.full((n, k), 0.01)
    bad[np.arange(n), rng.integers(0, k, n)] = 0.98  # at chance, always sure
    logp = np.log(np.stack([good, bad]))
    w, acc, loss = pool_weights(logp, y)
    assert w[1] == 0.0 and w[0] > 0
    assert acc["pool"] == pytest.approx(1.0) and loss["pool"] <= loss["0"] + 1e-12
    p = np.exp(pooled_log_proba(logp, np.array([0.0, 0.0])))  # no weight: uniform
    assert np.allclose(p, 1 / k)
