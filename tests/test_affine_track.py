"""The VO's short tracks on furrowed ground (issue 26): tracked from the keyframe, the ground's
image expands and shears over LK's window, and LK's single shift comes out short; the
first-order window-bias correction leaves part of it, the refinement under the local affine
warp (:func:`furrow.estimation.affine_track.refine_affine`) removes it."""

from __future__ import annotations

import numpy as np

from furrow.estimation.affine_track import local_flow_gradient, refine_affine
from furrow.estimation.stereo_frontend import (
    detect_bucketed,
    highpass,
    to_grey,
    track_klt,
    window_bias,
)
from furrow.estimation.vo_refine import se3_inverse


def _along_flow_pct(p: np.ndarray, true: np.ndarray, src: np.ndarray) -> float:
    """Tracks' error projected on the true flow, in % of the flow (negative: short)."""
    f = true - src
    e = p - true
    return float(100.0 * (e * f).sum() / (f * f).sum())


def test_affine_refinement_removes_the_short_tracks_on_ploughed_ground():
    """Two rendered frames of the simulated ploughed field 0.2 m apart (the VO's keyframe
    step), the keyframe's corners tracked with the true flow as the start: LK with the
    window-bias correction is short by more than 0.2 % of the flow, the affine refinement
    within 0.1 %."""
    from furrow.sim.simulate import build_run

    sim = build_run("train-ploughed", 1, 1.0, (320, 240), images=True)
    r, cal = sim.renderer, sim.run.stereo.calibration
    T0 = sim.T_world_body(float(sim.camera_t_s[0]))
    T1 = T0.copy()
    T1[:3, 3] += T0[:3, 0] * 0.2
    I0 = highpass(to_grey(r.render(T0, 0)[0]), 5.0)
    I1 = highpass(to_grey(r.render(T1, 1)[0]), 5.0)
    src = detect_bucketed(
        I0, np.zeros((0, 2)), bucket_px=50, per_bucket=30, fast_threshold=20, border_px=8
    ).astype(float)
    # true flow: each (integer) corner's depth from the renderer, projected into frame 1
    D = r.depth(T0, 0)
    Z = D[src[:, 1].astype(int), src[:, 0].astype(int)]
    X = np.column_stack([(src[:, 0] - cal.cx) * Z / cal.fx, (src[:, 1] - cal.cy) * Z / cal.fy, Z])
    T_bc = sim.config.sensors.T_body_cam()
    T = se3_inverse(T0 @ T_bc) @ (T1 @ T_bc)
    P = (X - T[:3, 3]) @ T[:3, :3]
    true = np.column_stack(
        [cal.fx * P[:, 0] / P[:, 2] + cal.cx, cal.fy * P[:, 1] / P[:, 2] + cal.cy]
    )
    g = np.isfinite(true).all(axis=1)
    src, true = src[g], true[g]
    p, ok = track_klt(I0, I1, src, true, window_px=9, levels=3)
    p = p.astype(float)
    wb = p.copy()
    wb[ok] -= window_bias(I0, src[ok], p[ok] - src[ok], 9)
    aff = p.copy()
    done = np.zeros(len(p), bool)
    aff[ok], done[ok] = refine_affine(I0, I1, src[ok], p[ok], 9)
    m = done & (np.abs(aff - true).max(axis=1) < 1.0)
    assert m.sum() > 300 and m.sum() > 0.85 * ok.sum()
    k_wb, k_aff = _along_flow_pct(wb[m], true[m], src[m]), _along_flow_pct(aff[m], true[m], src[m])
    print(f"\nalong-flow error, % of the flow: window bias {k_wb:+.3f}, affine {k_aff:+.3f}")
    assert k_wb < -0.2
    assert abs(k_aff) < 0.1


def test_local_flow_gradient_survives_a_wrong_neighbour():
    """An affine flow field with one track 4 px off: the plain fit's spread (over 1 px at the
    points near it) would have rejected their fits; the refit without it recovers J."""
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 200, (300, 2))
    J = np.array([[0.06, 0.01], [-0.02, 0.09]])
    flow = (uv - 100.0) @ J.T + np.array([1.5, -0.5]) + rng.normal(0, 0.02, uv.shape)
    flow[7] += [4.0, 0.0]
    Jf, ok = local_flow_gradient(uv, flow)
    assert ok.mean() > 0.98
    assert np.abs(Jf[ok] - J).max() < 0.02


def test_refine_affine_recovers_an_expanding_texture():
    """A texture expanded 8 % about the image centre: refined from LK's result, the tracks
    sit on the true positions to within 0.03 px on average."""
    import cv2

    rng = np.random.default_rng(5)
    tex = cv2.GaussianBlur(rng.standard_normal((480, 640)).astype(np.float32), (0, 0), 1.2)
    tex = 128 + 40 * tex / tex.std()
    c = np.array([319.5, 239.5])
    s = 1.08
    M = np.array([[s, 0, c[0] * (1 - s)], [0, s, c[1] * (1 - s)]], np.float32)
    I0 = np.clip(tex, 0, 255).astype(np.uint8)
    I1 = np.clip(cv2.warpAffine(tex, M, (640, 480), flags=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)
    src = detect_bucketed(I0, np.zeros((0, 2)), bucket_px=40, per_bucket=4, border_px=40)
    src = src.astype(float)
    true = c + s * (src - c)
    p, ok = track_klt(I0, I1, src, true, window_px=9, levels=2)
    q, done = refine_affine(I0, I1, src[ok], p[ok].astype(float), 9)
    assert done.mean() > 0.9
    err = np.linalg.norm(q[done] - true[ok][done], axis=1)
    raw = np.linalg.norm(p[ok][done] - true[ok][done], axis=1)
    print(f"\nmean error: LK {raw.mean():.4f} px, refined {err.mean():.4f} px")
    assert err.mean() < 0.04 and err.mean() < 0.5 * raw.mean()
