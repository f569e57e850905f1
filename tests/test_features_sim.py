"""Per-patch features on furrow.sim runs against the simulator's truth (issue 6).

The truth helpers (footprint colour from the renderer's albedo, patch means of f_r and slip)
live in bench/features_sim.py, which prints the full-size figures; these tests run the same
checks on short runs at 320x240, smoothing without VO (encoders, IMU, GNSS) to stay fast."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import simruns

from furrow.config import FurrowConfig
from furrow.features.extract import run_features
from furrow.features.proprio import VehicleStates, proprio_feature_table
from furrow.graph import smooth_run
from furrow.sim import build_run

_BENCH = Path(__file__).resolve().parents[1] / "bench" / "features_sim.py"


def _bench():
    spec = importlib.util.spec_from_file_location("features_sim_bench", _BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def fs():
    return _bench()


@pytest.fixture(scope="module")
def undulating():
    """olive-grove (unploughed, 3.5 deg RMS ground slope, turns, a stop), no images, smoothed."""
    # realism off: the estimator's latent rolling radius lands with the rest of issue 14
    sim = build_run(simruns.realism_off("olive-grove"), seed=1, images=False)
    cfg = sim.config.model_copy(deep=True)
    cfg.features.joint_patch_slip_sigma = True
    smoothed = smooth_run(sim.run, cfg)
    table = proprio_feature_table(sim.run, cfg, VehicleStates.from_smoothed(smoothed))
    return sim, smoothed, table


@pytest.mark.slow
def test_extended_compensation_flattens_fr_on_undulating_ground(undulating, fs):
    """bench/load_compensation.py: std of f_r across patches cut by 69-83 % (seeds 1-3) by
    the extended compensation; the issue's target for a compensation is >= 50 %."""
    sim, _, table = undulating
    ok = table["valid_proprio"].to_numpy(bool)
    std = {c: table[c].to_numpy(float)[ok].std() for c in ("fr_uncomp", "fr_extended")}
    assert 1 - std["fr_extended"] / std["fr_uncomp"] >= 0.5
    truth = fs.patch_truth(sim.run, table)["fr_true"].to_numpy()[ok]
    # what remains is the soil's own along-path variation (10 % of the mean)
    assert std["fr_extended"] < 1.6 * truth.std()


@pytest.mark.slow
def test_patch_fr_and_slip_agree_with_the_truth(undulating, fs):
    sim, _, table = undulating
    tr = fs.patch_truth(sim.run, table)
    ok = table["valid_proprio"].to_numpy(bool)
    rel = (table["fr"] / tr["fr_true"] - 1.0).to_numpy()[ok]
    assert np.mean(np.abs(rel) <= 0.05) >= 0.9
    z = ((table["slip_mean"] - tr["slip_true"]) / table["slip_sigma"]).to_numpy()[ok]
    assert np.mean(np.abs(z) <= 2.0) >= 0.9
    # the patch mean's sigma from the joint posterior: below the mean keyframe sigma
    assert np.all(table["slip_sigma"].to_numpy()[ok] <= table["slip_sigma_mean"].to_numpy()[ok])


@pytest.mark.slow
def test_stitched_colour_means_match_the_ground_albedo(fs, monkeypatch):
    """Rendered without the simulator's aerial haze (its 35 m haze distance tints the ground
    seen from 1-2 m by 0.006-0.06 rad in c1c2c3, see bench/features_sim.py), the stitched
    c1c2c3 means of each footprint are within 0.01 rad of the albedo for >= 90 % of the
    patches with colour."""
    import furrow.sim.render as render

    monkeypatch.setattr(render, "HAZE_M", 1e9)
    # the look of before issue 16: white balance and cloud shadows tint what the camera sees
    # away from the albedo by design (they are light, not ground)
    route = simruns.appearance_off("train-ploughed")
    sim = build_run(route, seed=2, duration_s=16.0, resolution=(320, 240))
    cfg = sim.config
    smoothed = smooth_run(sim.run, cfg)
    feats = run_features(sim.run, smoothed, cfg)
    ag = fs.agreement(sim.run, smoothed, feats, sim, haze_m=1e9, cfg=cfg)
    assert int(feats.table["valid_colour"].sum()) >= 8
    assert ag.colour_within >= 0.9
    assert ag.colour_within_hazed >= 0.9
    err = ag.table.loc[ag.table["valid_colour"], ["c1_err", "c2_err", "c3_err"]]
    assert float(np.nanmax(np.abs(err.to_numpy()))) < 0.02


def test_patch_truth_means_over_the_patch_span(fs):
    """The truth helper: time means of f_r and slip over each patch's span."""
    import pandas as pd

    from furrow.streams import GroundTruth, Run

    t = np.arange(0, 10_000_000_000, 10_000_000, dtype=np.int64)
    fr = np.where(t < 5_000_000_000, 0.05, 0.15)
    gt = GroundTruth(t_ns=t, slip=fr / 10, labels=np.where(fr < 0.1, "a", "b"), extra={"f_r": fr})
    run = Run(name="x", ground_truth=gt)
    table = pd.DataFrame(
        {"t_start_ns": [0, 4_000_000_000], "t_end_ns": [4_000_000_000, 6_000_000_000]}
    )
    tr = fs.patch_truth(run, table)
    assert np.allclose(tr["fr_true"], [0.05, 0.10])
    assert np.allclose(tr["slip_true"], [0.005, 0.010])
    assert list(tr["label_true"])[0] == "a"


def test_footprint_grid_covers_the_oriented_rectangle(fs):
    X, Y = fs.footprint_grid(np.array([[1.0, 2.0]]), np.array([np.pi / 2]), 0.7, 0.5, 0.01)
    assert X.shape == (1, 70 * 50)
    # heading north: the 0.7 m length runs along y, the 0.5 m width along x
    assert np.isclose(X.max() - X.min(), 0.49) and np.isclose(Y.max() - Y.min(), 0.69)
    assert np.isclose(X.mean(), 1.0) and np.isclose(Y.mean(), 2.0)


# ------------------------------------------------------------------ stitching internals
def _brute_force_assign(points, fp):
    """Reference for assign_points_to_patches: every point against every footprint."""
    xy, t = points.xyz_m[:, :2], points.t_ns
    best = np.full(len(t), np.inf)
    out = np.full(len(t), -1)
    for j, r in fp.reset_index(drop=True).iterrows():
        dx, dy = xy[:, 0] - r["centre_x_m"], xy[:, 1] - r["centre_y_m"]
        c, s = np.cos(r["yaw_rad"]), np.sin(r["yaw_rad"])
        inside = (np.abs(c * dx + s * dy) <= r["length_m"] / 2) & (
            np.abs(-s * dx + c * dy) <= r["width_m"] / 2
        )
        inside &= t < r["t_start_ns"]
        d = np.hypot(dx, dy)
        better = inside & (d < best)
        out[better], best[better] = j, d[better]
    return out


def test_hash_grid_assignment_equals_brute_force_on_a_turn():
    import pandas as pd

    from furrow.features.patches import GroundPointCloud, assign_points_to_patches

    rng = np.random.default_rng(4)
    # footprints along a 90 deg turn of radius 1.5 m (neighbours overlap on the inside)
    k = np.arange(12)
    ang = k * (np.pi / 2) / 11
    fp = pd.DataFrame(
        {
            "centre_x_m": 1.5 * np.sin(ang),
            "centre_y_m": 1.5 * (1 - np.cos(ang)),
            "yaw_rad": ang,
            "length_m": 0.7,
            "width_m": 0.7,
            "t_start_ns": (k * 1_000_000_000).astype(np.int64),
        }
    )
    n = 20_000
    xyz = np.column_stack([rng.uniform(-1, 3, n), rng.uniform(-1, 3, n), np.zeros(n)])
    t = rng.integers(0, 12_000_000_000, n).astype(np.int64)
    pts = GroundPointCloud(xyz, np.zeros((n, 3), np.uint8), t)
    got = assign_points_to_patches(pts, fp)
    assert np.array_equal(got, _brute_force_assign(pts, fp))
    assert (got >= 0).sum() > 1000


def test_downscaled_block_matching_recovers_a_fronto_parallel_plane():
    import cv2

    from furrow.features.patches import disparity_points
    from furrow.streams import StereoCalibration

    rng = np.random.default_rng(0)
    h, w, d = 240, 640, 32  # 640 px wide: matched at 320 px (k = 2)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + d)).astype(np.uint8), (5, 5), 0)
    left = np.ascontiguousarray(np.repeat(tex[:, :w, None], 3, axis=2))
    right = np.ascontiguousarray(tex[:, d:])
    calib = StereoCalibration(
        fx=400.0, fy=400.0, cx=319.5, cy=119.5, baseline_m=0.24, width=w, height=h
    )
    z_true = 400.0 * 0.24 / d
    xyz, rgb = disparity_points(left, right, calib, max_range_m=10.0, stride=4, first_row=60)
    assert len(xyz) > 2000
    assert np.median(np.abs(xyz[:, 2] - z_true)) < 0.01 * z_true
    # rows above first_row are not matched; points sit at block centres of 2 x 2 pixels
    v = xyz[:, 1] * calib.fy / xyz[:, 2] + calib.cy
    assert v.min() >= 60
    assert np.allclose((v - 0.5) % 2, 0.0, atol=1e-6)
    # colour: the full-size left pixel at the block corner
    u = np.rint(xyz[:, 0] * calib.fx / xyz[:, 2] + calib.cx - 0.5).astype(int)
    assert np.array_equal(rgb[:, 0], left[np.rint(v - 0.5).astype(int), u, 0])


def test_ground_view_of_the_simulated_rig():
    """Camera 0.8 m up, pitched 20 deg down (furrow's default rig), 640x480: flat ground at
    6 m depth dips 7.7 deg; with the 8 deg margin rows from just above the horizon are kept,
    and the nearest ground (bottom row, about 0.93 m deep) sets the largest disparity."""
    from furrow.features.patches import ground_view
    from furrow.sim.sensors import stereo_calibration

    calib = stereo_calibration(640, 480)
    T = FurrowConfig().sensors.T_body_cam()
    v0, d_max = ground_view(calib, T, 6.0)
    h_cam = T[2, 3]
    pitch = np.degrees(np.arctan2(-T[2, 2], np.hypot(T[0, 2], T[1, 2])))  # optical axis dip
    # the row whose ray dips (7.7 - 8) deg at the image centre column
    dip = np.degrees(np.arcsin(h_cam / 6.0)) - 8.0
    v_expect = calib.cy - calib.fy * np.tan(np.radians(pitch - dip))
    assert abs(v0 - v_expect) <= 3  # the corner columns dip slightly more
    z_bottom = h_cam / np.sin(np.radians(pitch) + np.arctan((479 - calib.cy) / calib.fy))
    z_bottom *= np.cos(np.arctan((479 - calib.cy) / calib.fy))  # depth along the axis
    assert abs(d_max - calib.fx * calib.baseline_m / (0.75 * z_bottom)) < 0.05 * d_max
