"""Simulated stereo images: geometry, matchability, trackability, class colours."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from furrow.features.colour import c1c2c3
from furrow.io import read_run
from furrow.jobs.simulate import simulate
from furrow.sim import build_run

RES = (320, 240)


@pytest.fixture(scope="module")
def dirt():
    return build_run("train-dirt-road", seed=4, duration_s=8.0, resolution=RES)


def _frame(sim, i):
    T = sim.T_world_body(float(sim.camera_t_s[i]))
    return T, sim.renderer


def _points_from_depth(sim, T, depth, cam=0):
    """World points of the pixels' ground hits (H, W, 3)."""
    r = sim.renderer
    Tc = r.T_world_cam(T, cam)
    cal = r.cal
    u, v = np.meshgrid(np.arange(cal.width), np.arange(cal.height))
    ray = np.stack([(u - cal.cx) / cal.fx, (v - cal.cy) / cal.fy, np.ones_like(u, float)], -1)
    return Tc[:3, 3] + depth[..., None] * (ray @ Tc[:3, :3].T)


def test_both_cameras_see_the_same_ground(dirt):
    T, r = _frame(dirt, 30)
    cal = r.cal
    zl = r.depth(T, 0)
    zr = r.depth(T, 1)
    X = _points_from_depth(dirt, T, zl)
    Tr = r.T_world_cam(T, 1)  # the rig's true baseline
    Xr = (X - Tr[:3, 3]) @ Tr[:3, :3]  # in the right camera frame
    # the right camera's principal point sits the disparity offset left of the calibration's
    ur = cal.fx * Xr[..., 0] / Xr[..., 2] + cal.cx - r.disparity_offset_px
    vr = cal.fy * Xr[..., 1] / Xr[..., 2] + cal.cy
    u, v = np.meshgrid(np.arange(cal.width), np.arange(cal.height))
    ok = np.isfinite(zl) & (zl > 1.0) & (zl < 15.0) & (ur > 1) & (ur < cal.width - 2)
    assert ok.mean() > 0.4
    np.testing.assert_allclose(vr[ok], v[ok], atol=1e-6)  # rectified: same row
    np.testing.assert_allclose(
        (u - ur)[ok], cal.fx * r.baseline_m / zl[ok] + r.disparity_offset_px, rtol=1e-6
    )
    # the right camera's own ray cast sees the same depth at that point (sub-pixel interp.)
    zr_at = cv2.remap(
        zr.astype(np.float32), ur.astype(np.float32), vr.astype(np.float32), cv2.INTER_LINEAR
    )
    rel = np.abs(zr_at[ok] - Xr[..., 2][ok]) / Xr[..., 2][ok]
    assert np.median(rel) < 1e-3 and np.percentile(rel, 99) < 0.01


@pytest.mark.slow
def test_triangulated_ground_points_within_2px_of_disparity(tmp_path):
    out = tmp_path / "run"
    simulate("train-gravel", 6, out, duration_s=3.0, resolution=RES)
    run = read_run(out)  # images back from the bag (PNG)
    truth = build_run("train-gravel", seed=6, duration_s=3.0, resolution=RES)
    cal = run.stereo.calibration
    assert (cal.fx, cal.baseline_m) == (truth.renderer.cal.fx, 0.24)
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=64,
        blockSize=5,
        P1=8 * 25,
        P2=32 * 25,
        uniquenessRatio=10,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    errs = []
    for i in (5, 15):
        left, right = run.stereo.pair(i)
        disp = sgbm.compute(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), right).astype(float) / 16
        T = truth.T_world_body(float(truth.camera_t_s[i]))
        z = truth.renderer.depth(T, 0)
        # the rig's true baseline and disparity offset (the bag's calibration is nominal)
        d_true = cal.fx * truth.truth.baseline_true_m / z + truth.truth.disparity_offset_px
        ok = np.isfinite(z) & (z > 1.0) & (z < 8.0) & (disp > 0)
        ok[:, :64] = False  # no right-image overlap at the left edge
        assert ok.sum() > 0.2 * ok.size
        errs.append(disp[ok] - d_true[ok])
    err = np.abs(np.concatenate(errs))
    assert np.median(err) < 0.5
    assert (err < 2.0).mean() > 0.95


def test_features_track_with_the_true_motion(dirt):
    i = 40
    T0, r = _frame(dirt, i)
    T1, _ = _frame(dirt, i + 1)
    g0 = cv2.cvtColor(dirt.run.stereo.pair(i)[0], cv2.COLOR_RGB2GRAY)
    g1 = cv2.cvtColor(dirt.run.stereo.pair(i + 1)[0], cv2.COLOR_RGB2GRAY)
    z0 = r.depth(T0, 0)
    mask = (np.isfinite(z0) & (z0 < 15.0)).astype(np.uint8) * 255
    pts = cv2.goodFeaturesToTrack(g0, 400, 0.01, 5, mask=mask)
    assert pts is not None and len(pts) >= 150
    p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, pts, None, winSize=(21, 21), maxLevel=3)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, None, winSize=(21, 21), maxLevel=3)
    good = (st.ravel() == 1) & (st2.ravel() == 1)
    good &= np.linalg.norm((back - pts).reshape(-1, 2), axis=1) < 0.5
    assert good.mean() > 0.8
    # where the true geometry and motion put each feature in the next frame
    uv = pts.reshape(-1, 2)
    X = _points_from_depth(dirt, T0, z0)[uv[:, 1].round().astype(int), uv[:, 0].round().astype(int)]
    Tc1 = r.T_world_cam(T1, 0)
    Xc = (X - Tc1[:3, 3]) @ Tc1[:3, :3]
    pred = np.column_stack(
        [r.cal.fx * Xc[:, 0] / Xc[:, 2] + r.cal.cx, r.cal.fy * Xc[:, 1] / Xc[:, 2] + r.cal.cy]
    )
    # features sit at sub-pixel positions: compare the flow of the rounded pixel instead
    flow_true = pred - uv.round()
    flow_lk = (p1.reshape(-1, 2) - uv)[good]
    e = np.linalg.norm(flow_lk - flow_true[good], axis=1)
    assert np.median(e) < 0.3 and np.percentile(e, 90) < 1.0
    assert np.median(np.linalg.norm(flow_true[good], axis=1)) > 0.5  # it did move


def test_images_are_deterministic(dirt):
    a = dirt.run.stereo.pair(12)
    b = dirt.run.stereo.pair(12)
    again = build_run("train-dirt-road", seed=4, duration_s=8.0, resolution=RES)
    c = again.run.stereo.pair(12)
    for x, y, z in zip(a, b, c, strict=True):
        assert np.array_equal(x, y) and np.array_equal(x, z)
    assert a[0].shape == (240, 320, 3) and a[1].shape == (240, 320)


@pytest.mark.slow
def test_class_colours_relate_as_in_the_paper():
    means = {}
    for name in ("dirt_road", "unploughed", "ploughed", "gravel"):
        sim = build_run(
            f"train-{name.replace('_', '-')}", seed=8, duration_s=12.0, resolution=(160, 120)
        )
        vals = []
        for i in (20, 50, 80):
            T = sim.T_world_body(float(sim.camera_t_s[i]))
            z = sim.renderer.depth(T, 0)
            left = sim.run.stereo.pair(i)[0]
            ground = np.isfinite(z) & (z < 6.0)
            vals.append(c1c2c3(left[ground].astype(float)))
        means[name] = np.concatenate(vals).mean(axis=0)

    def dist(a, b):
        return float(np.linalg.norm(means[a] - means[b]))

    assert dist("dirt_road", "unploughed") < dist("dirt_road", "ploughed")
    assert dist("dirt_road", "unploughed") < dist("unploughed", "ploughed")
    # gravel is the most neutral (white/grey): its three channels are the closest together
    spread = {k: float(np.ptp(v)) for k, v in means.items()}
    assert min(spread, key=spread.get) == "gravel"


def test_ground_albedo_is_what_the_left_camera_sees_before_shading(dirt):
    T, r = _frame(dirt, 25)
    ray = r.raycast(r.T_world_cam(T, 0), T)
    hit = np.flatnonzero(ray["hit"] & (ray["t"] < 4.0))[::50]
    # the renderer's own mip level for those pixels, then the public albedo there
    rgb = r._shade(ray)[hit]
    albedo = r.ground_albedo(ray["x"][hit], ray["y"][hit], 0.0)
    assert albedo.shape == (hit.size, 3)
    # same colours up to the shading gain and the mip blur: compare chromaticity
    chroma = lambda c: c / c.sum(axis=1, keepdims=True)  # noqa: E731
    assert np.median(np.abs(chroma(rgb) - chroma(albedo))) < 0.01
