import numpy as np
import pandas as pd
import pytest

from furrow.errors import FurrowError
from furrow.eval.slip_study import cluster_bootstrap_ci, slip_study


def _write(d, label, slip, n, rng):
    d.mkdir(parents=True)
    pd.DataFrame(
        {
            "patch_id": range(n),
            "label": label,
            "predicted_label": label,
            "slip_mean": rng.normal(slip, 0.002, n),
            "speed_mean": rng.uniform(0.4, 0.6, n),
        }
    ).to_csv(d / "patches.csv", index=False)


def test_slip_study_orders_classes_and_covers_truth(tmp_path):
    rng = np.random.default_rng(3)
    truth = {"dirt_road": 0.0021, "unploughed": 0.0029, "gravel": 0.0041, "ploughed": 0.0057}
    dirs = []
    for lab, s in truth.items():
        for r in range(2):
            d = tmp_path / f"{lab}_{r}"
            _write(d, lab, s, 40, rng)
            dirs.append(d)
    st = slip_study(dirs)
    assert st.by == "label"
    assert list(st.table["label"]) == list(truth)  # sorted by mean slip
    for row in st.table.itertuples():
        assert row.ci_low <= row.mean <= row.ci_high
        assert abs(row.mean - truth[row.label]) < 0.001
        assert row.n_runs == 2 and row.n_patches == 80
    assert "| label |" in st.to_markdown()


def test_cluster_bootstrap_widens_with_between_run_spread():
    rng = np.random.default_rng(0)
    a = np.r_[rng.normal(0.0, 0.01, 50), rng.normal(0.1, 0.01, 50)]
    g = np.r_[np.zeros(50), np.ones(50)]
    lo_c, hi_c = cluster_bootstrap_ci(a, g)
    lo_p, hi_p = cluster_bootstrap_ci(a, np.arange(100))  # every patch its own group
    assert hi_c - lo_c > 2 * (hi_p - lo_p)


def test_missing_patches_csv(tmp_path):
    with pytest.raises(FurrowError, match="no patches.csv"):
        slip_study([tmp_path])


def test_cluster_bootstrap_coverage():
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(100):
        run_means = rng.normal(0.01, 0.002, 4)
        a = np.concatenate([rng.normal(m, 0.003, 30) for m in run_means])
        g = np.repeat(np.arange(4), 30)
        lo, hi = cluster_bootstrap_ci(a, g, n_boot=500, seed=int(rng.integers(1 << 30)))
        hits += lo <= 0.01 <= hi
    assert 88 <= hits <= 100  # nominal 95 %


def test_systematic_part_is_kept_apart_and_cancels_in_differences(tmp_path):
    """Runs calibrated the same way share one systematic error: it stays in each class's
    total CI (it does not average down over runs) and cancels in the class difference."""
    import json

    rng = np.random.default_rng(11)
    dirs = []
    for lab, s in (("dirt_road", 0.0021), ("ploughed", 0.0057)):
        for r in range(3):
            d = tmp_path / f"{lab}_{r}"
            _write(d, lab, s, 40, rng)
            df = pd.read_csv(d / "patches.csv")
            df["travel_reduction_std_sys"] = 0.0015
            df.to_csv(d / "patches.csv", index=False)
            (d / "metrics.json").write_text(
                json.dumps({"calibrated": True, "calibration_sha256": "abc"})
            )
            dirs.append(d)
    st = slip_study(dirs)
    t = st.table.set_index("label")
    for lab in ("dirt_road", "ploughed"):
        row = t.loc[lab]
        assert row.sys_std == pytest.approx(0.0015)
        assert row.ci_high_total - row.ci_low_total > 2 * 1.96 * 0.0015  # wider than stat
        assert row.ci_high - row.ci_low < 0.002  # the statistical CI alone is narrow
    d = st.differences.iloc[0]
    assert d["from"] == "dirt_road" and d["to"] == "ploughed"
    assert d.sys_std == pytest.approx(0.0, abs=1e-12)  # one calibration: it cancels
    assert d.difference == pytest.approx(0.0036, abs=0.0005)
    assert d.z_score > 5
    # two classes from two different calibrations: the systematic parts add instead
    for r in range(3):
        m = tmp_path / f"ploughed_{r}" / "metrics.json"
        m.write_text(json.dumps({"calibrated": True, "calibration_sha256": "other"}))
    d2 = slip_study(dirs).differences.iloc[0]
    assert d2.sys_std == pytest.approx(np.hypot(0.0015, 0.0015))
    assert "sys_std" in st.to_markdown()
