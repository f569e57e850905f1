"""Stereo VO: refinement maths (against GTSAM and numerical derivatives), covariance
consistency, and the whole pipeline on synthetic stereo pairs with exact poses, including the
bad frames of the issue (black, textureless, repeated, swapped cameras)."""

from __future__ import annotations

import tracemalloc

import gtsam
import numpy as np
import pytest

from furrow.config import VOConfig
from furrow.errors import DataError
from furrow.estimation.vo import StereoVO, run_vo
from furrow.estimation.vo_refine import (
    StereoIntrinsics,
    _meas,
    _meas_jacobian,
    _Problem,
    adjoint_pose3,
    refine_two_view,
    se3_exp,
    se3_inverse,
    se3_log,
    so3_exp,
    so3_log,
    stereo_project,
    triangulate,
)
from furrow.estimation.vo_synthetic import synthetic_sequence
from furrow.metrics.trajectory import relative_pose_nees
from furrow.streams import StereoSequence

K = StereoIntrinsics(500.0, 500.0, 320.0, 240.0, 0.3)


def _scene(rng, n=300):
    return np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-3, 1.5, n), rng.uniform(3, 40, n)])


def _observe(rng, X, T, sigma, mono_every=4):
    """Stereo observations in the (u, disparity, v) noise model at the reference and at T."""
    P = (X - T[:3, 3]) @ T[:3, :3]
    out = []
    for Y in (X, P):
        m = np.column_stack(
            [
                K.fx * Y[:, 0] / Y[:, 2] + K.cx,
                K.fx * K.baseline_m / Y[:, 2],
                K.fy * Y[:, 1] / Y[:, 2] + K.cy,
            ]
        ) + rng.normal(0.0, sigma, Y.shape)
        out.append(np.column_stack([m[:, 0], m[:, 0] - m[:, 1], m[:, 2]]))
    z_ref, z_cur = out
    z_cur[::mono_every, 1] = np.nan
    return z_ref, z_cur


# --------------------------------------------------------------------------- geometry
def test_se3_exp_log_and_adjoint_match_gtsam():
    rng = np.random.default_rng(3)
    for _ in range(20):
        xi = rng.normal(0, 0.5, 6)
        T = se3_exp(xi)
        assert np.allclose(T, gtsam.Pose3.Expmap(xi).matrix(), atol=1e-12)
        assert np.allclose(se3_log(T), xi, atol=1e-9)
        assert np.allclose(adjoint_pose3(T), gtsam.Pose3(T).AdjointMap(), atol=1e-12)
        w = rng.normal(0, 1.0, 3)
        assert np.allclose(
            so3_log(so3_exp(w)), w if np.linalg.norm(w) < np.pi else so3_log(so3_exp(w))
        )
    R = so3_exp(np.array([0.0, np.pi - 1e-6, 0.0]))
    assert np.allclose(so3_exp(so3_log(R)), R, atol=1e-6)


def test_triangulate_inverts_projection():
    rng = np.random.default_rng(0)
    X = _scene(rng)
    z = stereo_project(X, K)
    assert np.allclose(triangulate(z[:, 0], z[:, 1], z[:, 2], K), X)


def test_measurement_and_pose_jacobians_match_numerical_derivatives():
    rng = np.random.default_rng(1)
    X = _scene(rng, 40)
    T = se3_exp(np.array([0.02, -0.01, 0.03, 0.1, -0.05, 0.8]))
    eps = 1e-6
    J = _meas_jacobian(X, K)
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        num = (_meas(X + d, K) - _meas(X - d, K)) / (2 * eps)
        assert np.allclose(J[:, :, k], num, rtol=1e-6, atol=1e-6)
    # pose Jacobian (right perturbation) and point Jacobian of the current-frame residual
    z_ref, z_cur = _observe(rng, X, T, 0.0, mono_every=10**9)
    m_ref = np.column_stack([z_ref[:, 0], z_ref[:, 0] - z_ref[:, 1], z_ref[:, 2]])
    m_cur = np.column_stack([z_cur[:, 0], z_cur[:, 0] - z_cur[:, 1], z_cur[:, 2]])
    pb = _Problem(m_ref, m_cur, np.ones((40, 3), bool), K, 1.0)
    P, _, _ = pb.residuals(T, X)
    _, J_X, J_xi, _ = pb.jacobians(T, X, P, np.ones(40, bool))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        num = (pb.residuals(T @ se3_exp(d), X)[2] - pb.residuals(T @ se3_exp(-d), X)[2]) / (2 * eps)
        assert np.allclose(J_xi[:, :, k], num, rtol=1e-5, atol=1e-5)
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        num = (pb.residuals(T, X + d)[2] - pb.residuals(T, X - d)[2]) / (2 * eps)
        assert np.allclose(J_X[:, :, k], num, rtol=1e-5, atol=1e-5)


def test_disparity_offset_jacobians_match_numerical_derivatives():
    rng = np.random.default_rng(11)
    X = _scene(rng, 40)
    T = se3_exp(np.array([0.02, -0.01, 0.03, 0.1, -0.05, 0.8]))
    z_ref, z_cur = _observe(rng, X, T, 0.2, mono_every=3)
    m_ref = np.column_stack([z_ref[:, 0], z_ref[:, 0] - z_ref[:, 1], z_ref[:, 2]])
    m_cur = np.column_stack([z_cur[:, 0], z_cur[:, 0] - z_cur[:, 1], z_cur[:, 2]])
    valid = np.ones((40, 3), bool)
    valid[:, 1] = np.isfinite(m_cur[:, 1])
    pb = _Problem(m_ref, m_cur, valid, K, 1.0, delta=0.2, estimate_offset=True)
    P, _, _ = pb.residuals(T, X)
    _, _, J_cur_p, J_ref_p = pb.jacobians(T, X, P, np.ones(40, bool))
    eps = 1e-6
    _, r_ref_p, r_cur_p = pb.residuals(T, X, 0.2 + eps)
    _, r_ref_m, r_cur_m = pb.residuals(T, X, 0.2 - eps)
    assert np.allclose(J_ref_p[:, :, 6], (r_ref_p - r_ref_m) / (2 * eps), atol=1e-6)
    assert np.allclose(J_cur_p[:, :, 6], (r_cur_p - r_cur_m) / (2 * eps), atol=1e-6)


def _full_jacobian_normal_equations(pb, T, X, active, iv):
    """The normal equations and leverages as products of the full Jacobians (the reference
    the 3x3-block formulas of _Problem must equal)."""
    P, r_ref, r_cur = pb.residuals(T, X)
    w_ref, w_cur = pb.weights(r_ref, r_cur, active, iv)
    J_ref_X, J_cur_X, J_cur_p, J_ref_p = pb.jacobians(T, X, P, active)
    n, dim = X.shape[0], pb.dim
    if J_ref_p is None:
        J_ref_p = np.zeros((n, 3, dim))
    H_XX = np.einsum("nki,nk,nkj->nij", J_ref_X, w_ref, J_ref_X)
    H_XX += np.einsum("nki,nk,nkj->nij", J_cur_X, w_cur, J_cur_X)
    H_XX[~active] = np.eye(3)
    H_pX = np.einsum("nki,nk,nkj->nij", J_cur_p, w_cur, J_cur_X)
    H_pX += np.einsum("nki,nk,nkj->nij", J_ref_p, w_ref, J_ref_X)
    H_pp = np.einsum("nki,nk,nkj->ij", J_cur_p, w_cur, J_cur_p)
    H_pp += np.einsum("nki,nk,nkj->ij", J_ref_p, w_ref, J_ref_p)
    g_p = np.einsum("nki,nk,nk->i", J_cur_p, w_cur, r_cur)
    g_p += np.einsum("nki,nk,nk->i", J_ref_p, w_ref, r_ref)
    g_X = np.einsum("nki,nk,nk->ni", J_ref_X, w_ref, r_ref)
    g_X += np.einsum("nki,nk,nk->ni", J_cur_X, w_cur, r_cur)
    if pb.est:
        H_pp[6, 6] += pb.prior_iv
        g_p[6] += pb.prior_iv * (pb.delta - pb.delta0)
    # joint covariance of (pose block, point) and the leverage of each observation row
    Hi = np.linalg.inv(H_XX)
    S = H_pp - np.einsum("nij,njk,nlk->il", H_pX, Hi, H_pX)
    S_inv = np.linalg.inv(S)
    S_pX = -S_inv @ (H_pX @ Hi)
    S_XX = Hi + (H_pX @ Hi).transpose(0, 2, 1) @ S_inv @ (H_pX @ Hi)
    lev = []
    for Jp, JX, w in ((J_ref_p, J_ref_X, w_ref), (J_cur_p, J_cur_X, w_cur)):
        C = (
            np.einsum("nki,ij,nkj->nk", Jp, S_inv, Jp)
            + 2 * np.einsum("nki,nij,nkj->nk", Jp, S_pX, JX)
            + np.einsum("nki,nij,nkj->nk", JX, S_XX, JX)
        )
        lev.append(C * w)
    return (H_pp, H_pX, H_XX, g_p, g_X), lev


@pytest.mark.parametrize("estimate_offset", [False, True])
def test_normal_equations_and_leverages_equal_the_full_jacobian_products(estimate_offset):
    """_Problem builds the normal equations and the leverages from the 3x3 blocks of each
    observation (no (N, 3, 7) Jacobian): the same numbers as the products of the full
    Jacobians, with inactive points, single-camera observations and Huber weights."""
    rng = np.random.default_rng(12)
    n = 60
    X = _scene(rng, n)
    T = se3_exp(np.array([0.02, -0.01, 0.03, 0.1, -0.05, 0.8]))
    z_ref, z_cur = _observe(rng, X, T, 0.8, mono_every=3)
    m_ref = np.column_stack([z_ref[:, 0], z_ref[:, 0] - z_ref[:, 1], z_ref[:, 2]])
    m_cur = np.column_stack([z_cur[:, 0], z_cur[:, 0] - z_cur[:, 1], z_cur[:, 2]])
    valid = np.ones((n, 3), bool)
    valid[:, 1] = np.isfinite(m_cur[:, 1])
    pb = _Problem(m_ref, m_cur, valid, K, 1.0, 0.2, estimate_offset, prior_iv=4.0)
    pb.delta = 0.25
    active = rng.random(n) > 0.2
    iv = (11.0, 25.0, 9.0, 16.0, 44.0, 10.0)
    X1 = X + rng.normal(0, 0.05, X.shape)  # off the solution: non-zero gradients
    want, lev = _full_jacobian_normal_equations(pb, T, X1, active, iv)
    for got, ref in zip(pb.normal_equations(T, X1, active, iv), want, strict=True):
        assert np.allclose(got, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    comps = pb.variance_components(T, X1, active, iv)
    a_ref, a_cur = pb.masks(active)
    redundancy = [a_ref[:, k].sum() - lev[0][:, k].sum() for k in range(3)]
    redundancy += [a_cur[:, k].sum() - lev[1][:, k].sum() for k in range(3)]
    assert np.allclose([r for _, r in comps], redundancy, rtol=1e-9)


def test_refinement_estimates_a_disparity_offset():
    """Disparities measured 0.3 px short (a stereo calibration error) bias the step's length;
    estimating the offset with the pose removes the bias and recovers the offset."""
    rng = np.random.default_rng(5)
    X = _scene(rng, 600)
    T_true = se3_exp(np.array([0.002, -0.004, 0.001, 0.05, -0.02, 1.2]))
    z_ref, z_cur = _observe(rng, X, T_true, 0.1, mono_every=10**9)
    z_ref[:, 1] += 0.3  # u_right too large: disparity too small
    z_cur[:, 1] += 0.3
    X0 = triangulate(z_ref[:, 0], z_ref[:, 1], z_ref[:, 2], K)
    T0 = se3_exp(np.r_[0, 0, 0, 0, 0, 1.0])
    plain = refine_two_view(z_ref, z_cur, X0, T0, K)
    est = refine_two_view(
        z_ref, z_cur, X0, T0, K, estimate_disparity_offset=True, disparity_offset_prior_sigma_px=1.0
    )
    step = np.linalg.norm(T_true[:3, 3])
    print(
        f"\nstep {step:.4f} m: plain {np.linalg.norm(plain.T_ref_cur[:3, 3]):.4f}, with the "
        f"offset {np.linalg.norm(est.T_ref_cur[:3, 3]):.4f}; offset "
        f"{est.disparity_offset_px:.3f} +- {est.disparity_offset_sigma_px:.3f} px (true 0.3)"
    )
    assert abs(np.linalg.norm(plain.T_ref_cur[:3, 3]) - step) > 0.01  # biased without
    assert abs(np.linalg.norm(est.T_ref_cur[:3, 3]) - step) < 0.003
    assert abs(est.disparity_offset_px - 0.3) < 3 * est.disparity_offset_sigma_px + 0.02
    assert 0 < est.disparity_offset_sigma_px < 0.1
    assert np.isnan(plain.disparity_offset_sigma_px) and plain.disparity_offset_px == 0.0


def test_refinement_pose_and_covariance_equal_gtsam_stereo_bundle_adjustment():
    """With fixed noise and no robust kernel, the two-view BA is the same problem as GTSAM's
    GenericStereoFactor3D / GenericProjectionFactor graph: same pose, same marginal."""
    rng = np.random.default_rng(7)
    X = _scene(rng, 200)
    T_true = se3_exp(np.array([0.01, -0.02, 0.005, 0.05, -0.02, 1.0]))
    sigma = 0.3
    z_ref, z_cur = _observe(rng, X, T_true, sigma)
    X0 = triangulate(z_ref[:, 0], z_ref[:, 1], z_ref[:, 2], K)
    res = refine_two_view(
        z_ref,
        z_cur,
        X0,
        se3_exp(np.r_[0, 0, 0, 0, 0, 0.9]),
        K,
        huber_px=1e6,
        outlier_px=1e6,
        max_iterations=30,
        sigmas_px=(sigma,) * 6,
    )
    cal = gtsam.Cal3_S2Stereo(K.fx, K.fy, 0.0, K.cx, K.cy, K.baseline_m)
    cal_mono = gtsam.Cal3_S2(K.fx, K.fy, 0.0, K.cx, K.cy)
    # (u, d, v) independent with sigma  <=>  (u_left, u_right, v) with this covariance
    stereo_noise = gtsam.noiseModel.Gaussian.Covariance(
        sigma**2 * np.array([[1.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]])
    )
    mono_noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma)
    x0, x1 = gtsam.symbol("x", 0), gtsam.symbol("x", 1)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    graph.add(gtsam.NonlinearEqualityPose3(x0, gtsam.Pose3()))
    values.insert(x0, gtsam.Pose3())
    values.insert(x1, gtsam.Pose3(se3_exp(np.r_[0, 0, 0, 0, 0, 0.9])))
    for i in range(len(X)):
        lm = gtsam.symbol("l", i)
        graph.add(
            gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*z_ref[i]), stereo_noise, x0, lm, cal)
        )
        if np.isfinite(z_cur[i, 1]):
            graph.add(
                gtsam.GenericStereoFactor3D(
                    gtsam.StereoPoint2(*z_cur[i]), stereo_noise, x1, lm, cal
                )
            )
        else:
            graph.add(
                gtsam.GenericProjectionFactorCal3_S2(
                    gtsam.Point2(z_cur[i, 0], z_cur[i, 2]), mono_noise, x1, lm, cal_mono
                )
            )
        values.insert(lm, X0[i])
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(1e-12)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    T_g = result.atPose3(x1).matrix()
    C_g = gtsam.Marginals(graph, result).marginalCovariance(x1)
    assert np.abs(se3_log(se3_inverse(T_g) @ res.T_ref_cur)).max() < 1e-7
    assert np.allclose(res.cov_6x6, C_g, rtol=1e-4, atol=1e-14)


def test_refinement_covariance_is_consistent_under_white_noise():
    """Monte Carlo: with estimated noise (variance components), mean NEES ~ 6."""
    rng = np.random.default_rng(11)
    nees, sig = [], []
    for _ in range(40):
        X = _scene(rng, 250)
        T_true = se3_exp(np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 2), 0.5])
        z_ref, z_cur = _observe(rng, X, T_true, 0.25)
        X0 = triangulate(z_ref[:, 0], z_ref[:, 1], z_ref[:, 2], K)
        res = refine_two_view(z_ref, z_cur, X0, np.eye(4), K, huber_px=2.0, outlier_px=3.0)
        e = se3_log(se3_inverse(res.T_ref_cur) @ T_true)
        nees.append(e @ np.linalg.solve(res.cov_6x6, e))
        sig.append(res.sigmas_px)
    print(f"\nwhite-noise NEES mean {np.mean(nees):.2f} (6 expected); sigmas {np.mean(sig, 0)}")
    assert 4.8 < np.mean(nees) < 7.4
    assert np.allclose(np.mean(sig, 0), 0.25, rtol=0.1)


def test_refinement_rejects_outliers():
    rng = np.random.default_rng(5)
    X = _scene(rng, 200)
    T_true = se3_exp(np.r_[0.0, 0.01, 0.0, 0.0, 0.0, 0.6])
    z_ref, z_cur = _observe(rng, X, T_true, 0.2)
    z_cur[:20, :2] += 15.0
    X0 = triangulate(z_ref[:, 0], z_ref[:, 1], z_ref[:, 2], K)
    res = refine_two_view(z_ref, z_cur, X0, T_true @ se3_exp(np.r_[0, 0, 0, 0.01, 0, 0.02]), K)
    assert not res.inliers[:20].any() and res.inliers[20:].mean() > 0.95
    assert np.abs(se3_log(se3_inverse(res.T_ref_cur) @ T_true)[3:]).max() < 0.005


# --------------------------------------------------------------------------- synthetic runs
N_FRAMES = 14
STEP_M = 0.08  # slow vehicle: 0.8 m/s at 10 Hz; keyframes every ~3 frames


def _poses(n=N_FRAMES, step=STEP_M):
    T = [np.eye(4)]
    for i in range(n - 1):
        T.append(T[-1] @ se3_exp(np.r_[0.0, 0.004 * np.sin(i), 0.0, 0.005, 0.0, step]))
    return np.array(T)


@pytest.fixture(scope="module")
def frames():
    """Rendered pairs of a slow forward drive (cached: rendering is the slow part)."""
    T = _poses()
    seq = synthetic_sequence(T, size=(320, 240), f_px=260.0, baseline_m=0.12, seed=2)
    return T, seq.calibration, [seq.pair(i) for i in range(len(T))]


def _seq(calib, pairs, rate_hz=10.0):
    t_ns = np.round(np.arange(len(pairs)) / rate_hz * 1e9).astype(np.int64)
    return StereoSequence(t_ns=t_ns, calibration=calib, load=lambda i: pairs[i])


def _pose_errors(res, T_true):
    """Max position (m) and rotation (deg) error of the keyframes (world = first keyframe)."""
    T0 = T_true[res.frame_index[0]]
    E = [
        se3_log(se3_inverse(se3_inverse(T0) @ T_true[i]) @ T)
        for i, T in zip(res.frame_index, res.T_world_cam, strict=True)
    ]
    E = np.array(E)
    return float(np.abs(E[:, 3:]).max()), float(np.degrees(np.abs(E[:, :3]).max()))


def test_vo_recovers_slow_motion_with_keyframes(frames):
    T, calib, pairs = frames
    res = run_vo(_seq(calib, pairs), VOConfig())
    pos_err, rot_err = _pose_errors(res, T)
    travel = np.linalg.norm(T[-1][:3, 3])
    print(
        f"\nsynthetic: {len(res)} keyframes, pos err {pos_err * 1000:.1f} mm over "
        f"{travel:.2f} m, rot err {rot_err:.3f} deg"
    )
    assert res.n_failed == 0
    assert 3 <= len(res) < N_FRAMES  # keyframes, not every frame
    assert len(res.motions) == len(res) - 1
    steps = [np.linalg.norm(m.T_from_to[:3, 3]) for m in res.motions]
    assert min(steps) >= VOConfig().min_keyframe_motion_m - 1e-9
    assert pos_err < 0.01 * travel and rot_err < 0.1
    for m in res.motions:
        assert np.all(np.linalg.eigvalsh(m.cov_6x6) > 0)
        assert m.cov_6x6.shape == (6, 6) and np.allclose(m.cov_6x6, m.cov_6x6.T)
    q = res.quality
    assert len(q) == N_FRAMES and all(x.tracked > 50 and x.inliers > 50 for x in q[1:])
    Tt = np.array(
        [
            se3_inverse(T[res.frame_index[m.from_keyframe]]) @ T[res.frame_index[m.to_keyframe]]
            for m in res.motions
        ]
    )
    nees = relative_pose_nees(
        np.array([m.T_from_to for m in res.motions]), np.array([m.cov_6x6 for m in res.motions]), Tt
    )
    print(f"synthetic NEES mean {nees.mean:.1f} over {len(res.motions)} motions")
    assert nees.mean < 60  # a handful of motions: only a gross check (the sim run is the test)


def _check_gap(res, T, bad: int):
    q = res.quality[bad]
    assert q.failed and q.reason and not q.keyframe
    assert bad not in set(res.frame_index.tolist())
    assert not res.quality[bad + 1].failed  # tracked again from the last good frame
    pos_err, rot_err = _pose_errors(res, T)
    assert pos_err < 0.02 and rot_err < 0.2  # no wild pose anywhere
    assert (res.segment == 0).all()  # one short gap does not break the trajectory


@pytest.mark.parametrize("kind", ["black", "textureless"])
def test_black_or_textureless_frame_is_flagged_and_bridged_by_measurement(frames, kind):
    T, calib, pairs = frames
    bad = 6
    L, _ = pairs[bad]
    img = np.zeros_like(L) if kind == "black" else np.full_like(L, 128)
    res = run_vo(_seq(calib, [*pairs[:bad], (img, img.copy()), *pairs[bad + 1 :]]), VOConfig())
    _check_gap(res, T, bad)


def test_swapped_cameras_frame_is_flagged(frames):
    T, calib, pairs = frames
    bad = 7
    swapped = [*pairs[:bad], (pairs[bad][1], pairs[bad][0]), *pairs[bad + 1 :]]
    res = run_vo(_seq(calib, swapped), VOConfig())
    _check_gap(res, T, bad)
    assert "stereo" in res.quality[bad].reason


def test_repeated_frame_gives_zero_motion(frames):
    T, calib, pairs = frames
    rep = 5
    seq_pairs = [*pairs[: rep + 1], pairs[rep], *pairs[rep + 1 :]]
    res = run_vo(_seq(calib, seq_pairs), VOConfig())
    assert res.n_failed == 0
    a, b = res.quality[rep], res.quality[rep + 1]  # b repeats a's images
    assert not b.keyframe
    assert abs(b.motion_m - (0.0 if a.keyframe else a.motion_m)) < 1e-3  # zero motion
    T_rep = np.array([*T[: rep + 1], T[rep], *T[rep + 1 :]])
    pos_err, rot_err = _pose_errors(res, T_rep)
    assert pos_err < 0.02 and rot_err < 0.2


def test_every_frame_black_gives_no_keyframe_and_no_exception(frames):
    _, calib, pairs = frames
    black = np.zeros_like(pairs[0][0])
    res = run_vo(_seq(calib, [(black, black)] * 4), VOConfig())
    assert len(res) == 0 and res.n_failed == 4 and res.motions == []
    assert res.T_world_cam.shape == (0, 4, 4)


def test_long_outage_starts_a_new_segment_without_a_linking_motion(frames):
    T, calib, pairs = frames
    cfg = VOConfig(max_lost_frames=2)
    black = np.zeros_like(pairs[0][0])
    seq_pairs = [*pairs[:5], *[(black, black)] * 4, *pairs[5:]]
    res = run_vo(_seq(calib, seq_pairs), cfg)
    assert set(res.segment.tolist()) == {0, 1}
    first_new = int(np.flatnonzero(res.segment == 1)[0])
    assert all(m.to_keyframe != first_new for m in res.motions)  # nothing bridges the gap
    assert len(res.motions) == len(res) - 2


def test_image_size_mismatch_raises_a_clear_error(frames):
    _, calib, pairs = frames
    L, R = pairs[0]
    vo = StereoVO(calib, VOConfig())
    with pytest.raises(DataError, match="calibration"):
        vo.process(0, L[:-2], R[:-2])


def test_unrectified_pair_is_rectified_and_motion_is_in_the_camera_frame():
    T = _poses(8, 0.1)
    seq = synthetic_sequence(T, size=(320, 240), f_px=260.0, baseline_m=0.12, raw=True, seed=4)
    assert not seq.calibration.rectified
    res = run_vo(seq, VOConfig(min_keyframe_motion_m=0.0))
    pos_err, rot_err = _pose_errors(res, T)
    print(f"\nraw pair: pos err {pos_err * 1000:.1f} mm, rot err {rot_err:.3f} deg")
    assert res.n_failed == 0 and len(res) == len(T)
    assert pos_err < 0.01 and rot_err < 0.1


def test_memory_does_not_grow_with_the_run_length(frames):
    _, calib, pairs = frames
    cfg = VOConfig()

    ping_pong = list(range(len(pairs))) + list(range(len(pairs) - 2, 0, -1))

    def peak(n):
        seq = _seq(calib, [pairs[ping_pong[i % len(ping_pong)]] for i in range(n)])
        tracemalloc.start()
        run_vo(seq, cfg)
        _, p = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return p

    p_short, p_long = peak(8), peak(40)
    print(f"\npeak traced memory: 8 pairs {p_short / 1e6:.2f} MB, 40 pairs {p_long / 1e6:.2f} MB")
    assert p_long - p_short < 1.5e6  # 32 more pairs are 4.9 MB of images; none are kept


def test_prefetch_gives_the_same_result_and_passes_decoding_errors_on(frames):
    _, calib, pairs = frames
    a = run_vo(_seq(calib, pairs), VOConfig(), prefetch=True)
    b = run_vo(_seq(calib, pairs), VOConfig(), prefetch=False)
    assert np.array_equal(a.frame_index, b.frame_index)
    assert np.allclose(a.T_world_cam, b.T_world_cam, atol=1e-3)

    def load(i):
        if i == 3:
            raise DataError("stereo: pair 3 cannot be decoded")
        return pairs[i]

    t_ns = np.arange(6, dtype=np.int64) * 100_000_000
    with pytest.raises(DataError, match="pair 3"):
        run_vo(StereoSequence(t_ns=t_ns, calibration=calib, load=load), VOConfig(), prefetch=True)


def test_model_error_term_adds_calibration_noise(frames):
    _, calib, pairs = frames
    base = run_vo(_seq(calib, pairs[:8]), VOConfig())
    more = run_vo(
        _seq(calib, pairs[:8]), VOConfig(model_trans_sigma_frac=0.01, model_rot_sigma_deg=0.05)
    )
    for a, b in zip(base.motions, more.motions, strict=True):
        step = np.linalg.norm(a.T_from_to[:3, 3])
        extra = np.diag(b.cov_6x6) - np.diag(a.cov_6x6)
        assert np.allclose(extra[:3], np.radians(0.05) ** 2, rtol=1e-3)
        assert np.allclose(extra[3:], (0.01 * step) ** 2, rtol=1e-2)


def test_covariance_scale_multiplies_every_reported_covariance(frames):
    _, calib, pairs = frames
    base = run_vo(_seq(calib, pairs[:8]), VOConfig(covariance_scale=1.0))
    scaled = run_vo(_seq(calib, pairs[:8]), VOConfig(covariance_scale=2.5))
    assert len(base.motions) == len(scaled.motions) > 0
    for a, b in zip(base.motions, scaled.motions, strict=True):
        np.testing.assert_array_equal(a.T_from_to, b.T_from_to)  # the motion is not touched
        np.testing.assert_allclose(b.cov_6x6, 2.5 * a.cov_6x6, rtol=1e-12)


def test_vo_runs_with_one_blas_thread_and_restores_the_pool(frames, monkeypatch):
    """OpenBLAS's idle threads spin against the VO's small products (2 threads: KITTI 15.1
    pairs/s, 1: 21.5): run_vo holds BLAS to VO_BLAS_THREADS while it runs, then gives the
    caller's pool back."""
    from threadpoolctl import threadpool_info, threadpool_limits

    import furrow.estimation.vo as vo_mod

    _, calib, pairs = frames
    seen: list[int] = []
    process = vo_mod.StereoVO.process

    def spy(self, *args, **kwargs):
        seen.append(max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"))
        return process(self, *args, **kwargs)

    monkeypatch.setattr(vo_mod.StereoVO, "process", spy)
    with threadpool_limits(limits=2, user_api="blas"):
        run_vo(_seq(calib, pairs[:3]), VOConfig())
        after = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    assert seen and set(seen) == {vo_mod.VO_BLAS_THREADS}
    assert after and set(after) == {2}
