"""Turning patches (issue 15): flagged from the gyro, left out of the slip study and of
proprio training by default."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from furrow.config import FurrowConfig
from furrow.eval.slip_study import slip_study
from furrow.features.proprio import proprio_feature_table
from furrow.jobs.train import exclude_turning_from_proprio
from furrow.sim import build_run


def test_turning_patches_are_flagged_within_one_patch_of_the_true_turns():
    route = {
        "name": "turns",
        "segments": [
            {"terrain": "dirt_road", "length_m": 6.0},
            {"terrain": "dirt_road", "length_m": 6.0, "turn_deg": 90.0},
            {"terrain": "dirt_road", "length_m": 6.0},
            {"terrain": "dirt_road", "length_m": 6.0, "turn_deg": -90.0},
            {"terrain": "dirt_road", "length_m": 6.0},
        ],
        "settings": {"gnss_profile": "rtk"},
    }
    sim = build_run(route, seed=5, images=False)
    cfg = FurrowConfig()
    table = proprio_feature_table(sim.run, cfg)
    assert {"turn_rate_deg_s", "turning"} <= set(table.columns)
    # the truth: the mean yaw rate of the body over each patch's time span
    gt = sim.run.ground_truth
    yaw = np.unwrap(gt.extra["yaw"])
    t0 = table["t_start_ns"].to_numpy(np.int64)
    t1 = table["t_end_ns"].to_numpy(np.int64)
    dpsi = np.interp(t1, gt.t_ns, yaw) - np.interp(t0, gt.t_ns, yaw)
    true_rate = np.degrees(dpsi / ((t1 - t0) * 1e-9))
    true_turn = np.abs(true_rate) > cfg.patches.turning_rate_deg_s
    flagged = table["turning"].to_numpy(bool)
    assert true_turn.sum() >= 4 and flagged.sum() >= 4
    near_true = np.convolve(true_turn, [1, 1, 1], "same") > 0
    near_flag = np.convolve(flagged, [1, 1, 1], "same") > 0
    assert flagged[~near_true].sum() == 0  # no flag more than one patch from a true turn
    assert true_turn[~near_flag].sum() == 0  # no true turn more than one patch from a flag
    # the signs: a left turn first, then a right turn
    rates = table["turn_rate_deg_s"].to_numpy()[flagged]
    assert rates[0] > 0 and rates[-1] < 0
    # proprio training leaves them out by default, keeps them when asked
    out = exclude_turning_from_proprio(table, cfg)
    assert not out.loc[flagged, "valid_proprio"].any()
    assert out.loc[~flagged, "valid_proprio"].equals(table.loc[~flagged, "valid_proprio"])
    keep = cfg.model_copy(
        update={"patches": cfg.patches.model_copy(update={"turning_exclude": False})}
    )
    assert exclude_turning_from_proprio(table, keep)["valid_proprio"].equals(table["valid_proprio"])


def _folder(root, name, turning_slip):
    d = root / name
    d.mkdir()
    n = 40
    rng = np.random.default_rng(len(name))
    turning = np.arange(n) % 4 == 0
    slip = np.where(turning, turning_slip, 0.004) + rng.normal(0, 1e-4, n)
    pd.DataFrame(
        {
            "slip_mean": slip,
            "slip_true": np.full(n, 0.004),
            "label": "dirt_road",
            "turning": turning,
        }
    ).to_csv(d / "patches.csv", index=False)
    return d


def test_slip_study_leaves_turning_patches_out_by_default(tmp_path):
    dirs = [_folder(tmp_path, f"run{i}", 0.05) for i in range(3)]
    straight = slip_study(dirs).table.iloc[0]
    assert straight["n_patches"] == 90
    assert straight["mean"] == pytest.approx(0.004, abs=1e-4)
    both = slip_study(dirs, include_turning=True).table.iloc[0]
    assert both["n_patches"] == 120
    assert both["mean"] - both["true_mean"] > 0.01  # the turns bias the class's slip
