"""The graph's factors: every Jacobian against numerical derivatives, frame conventions."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from posejac import pose_jacobians

from furrow.graph.factors import (
    WheelSlipBlock,
    WheelSlipMeasurements,
    attitude_factor,
    extract_state,
    gnss_factor,
    vo_between_factor,
    vo_measurement_in_body,
    wheel_count_factors,
    wheel_count_residuals,
    wheel_slip_custom_factor,
    wheel_slip_residuals,
)
from furrow.graph.keys import Z_DIM, pose_key, slip_key
from furrow.graph.lie import (
    compose_chain,
    exp_so3,
    interpolate_poses,
    jl_inv_so3,
    jl_so3,
    jr_inv_so3,
    log_so3,
    rpy_from_matrix,
)

EPS = 1e-6


def _random_problem(k: int = 6, seed: int = 0):
    rng = np.random.default_rng(seed)
    T0 = np.tile(np.eye(4), (k, 1, 1))
    T0[:, :3, :3] = exp_so3(rng.normal(size=(k, 3)))
    T0[:, :3, 3] = rng.normal(size=(k, 3))
    T1 = T0.copy()
    T1[:, :3, :3] = T0[:, :3, :3] @ exp_so3(rng.normal(size=(k, 3)) * 0.3)
    T1[:, :3, 3] += rng.normal(size=(k, 3))
    travel = rng.uniform(0.05, 1.0, k)
    meas = WheelSlipMeasurements(
        np.arange(k),
        np.arange(k) + 1,
        travel,
        exp_so3(rng.normal(size=(k, 3)) * 0.3),
        rng.uniform(0.05, 0.2, k),
        rng.uniform(0.01, 0.1, (k, 6)),
        np.cumsum(travel),
        rng.uniform(1e-4, 1e-3, k),
        rng.uniform(1e-4, 1e-3, k),
    )
    count = np.concatenate([[0.0], np.cumsum(travel)])[:k] + rng.normal(0, 1e-3, k)
    z = np.column_stack(
        [
            rng.uniform(-0.2, 0.5, k),
            rng.normal(0, 0.05, (k, 3)),
            count,
            travel + rng.normal(0, 1e-3, k),
        ]
    )
    return T0, T1, z, meas


def test_wheel_slip_jacobians_match_numerical_derivatives():
    T0, T1, z, meas = _random_problem()
    r, H0, H1, Hz = wheel_slip_residuals(T0, T1, z, meas, jacobians=True)
    nums = pose_jacobians(lambda a, b: wheel_slip_residuals(a, b, z, meas)[0], T0, T1, EPS)
    for H, num in zip((H0, H1), nums, strict=True):
        np.testing.assert_allclose(H, num, atol=1e-6 * np.abs(H).max())
    num = np.zeros_like(Hz)
    for j in range(Z_DIM):
        d = np.zeros(Z_DIM)
        d[j] = EPS
        rp = wheel_slip_residuals(T0, T1, z + d, meas)[0]
        rm = wheel_slip_residuals(T0, T1, z - d, meas)[0]
        num[:, :, j] = (rp - rm) / (2 * EPS)
    np.testing.assert_allclose(Hz, num, atol=1e-6 * np.abs(Hz).max())


def _with_sides(meas: WheelSlipMeasurements, seed: int) -> WheelSlipMeasurements:
    """``meas`` with left/right counts that differ (a turn) and average to its count."""
    from dataclasses import replace

    d = np.random.default_rng(seed).uniform(-0.05, 0.05, len(meas))
    sides = np.column_stack([meas.count_m - d, meas.count_m + d])
    return replace(meas, count_side_m=sides)


def test_wheel_count_jacobians_match_numerical_derivatives():
    """Against Z_k, Z_k+1 and the rolling-radius scales rho = [rho_L, rho_R]."""
    _, _, z, meas = _random_problem(k=5, seed=4)
    z0, z1 = z[:-1], z[1:]
    m = _with_sides(meas.subset(np.arange(4)), 4)
    rho = np.array([-0.012, -0.009])
    r, J0, J1, Jr = wheel_count_residuals(z0, z1, m, jacobians=True, rho=rho)
    for J, which in ((J0, 0), (J1, 1)):
        num = np.zeros_like(J)
        for j in range(Z_DIM):
            d = np.zeros(Z_DIM)
            d[j] = EPS
            a, b = (z0 + d, z1) if which == 0 else (z0, z1 + d)
            c, e = (z0 - d, z1) if which == 0 else (z0, z1 - d)
            num[:, :, j] = (
                wheel_count_residuals(a, b, m, rho=rho)[0]
                - wheel_count_residuals(c, e, m, rho=rho)[0]
            ) / (2 * EPS)
        np.testing.assert_allclose(J, num, atol=1e-6 * np.abs(J).max())
    num = np.zeros_like(Jr)
    for j in range(2):
        d = np.zeros(2)
        d[j] = EPS
        num[:, :, j] = (
            wheel_count_residuals(z0, z1, m, rho=rho + d)[0]
            - wheel_count_residuals(z0, z1, m, rho=rho - d)[0]
        ) / (2 * EPS)
    np.testing.assert_allclose(Jr, num, atol=1e-6 * np.abs(Jr).max())
    # a larger rolling radius means more true travel per count: the counted travel grows
    lo = wheel_count_residuals(z0, z1, m, rho=np.zeros(2), whiten=False)[0][:, 1]
    hi = wheel_count_residuals(z0, z1, m, rho=np.full(2, 0.01), whiten=False)[0][:, 1]
    np.testing.assert_allclose(lo - hi, 0.01 * m.count_m, rtol=1e-9)


def test_native_count_factors_reproduce_the_numpy_model_anywhere():
    """The LinearContainerFactors built at one Z give the count residuals at any other Z,
    with rho held fixed and with rho latent (``RADIUS_KEY``) at any other rho."""
    from furrow.graph.keys import RADIUS_KEY

    _, _, z, meas = _random_problem(k=5, seed=5)
    m = _with_sides(meas.subset(np.arange(4)), 5)
    rng = np.random.default_rng(6)
    z2 = z + rng.normal(0, 0.01, z.shape)
    v = gtsam.Values()
    for k in range(5):
        v.insert(slip_key(k), z2[k].copy())
    rho = np.array([-0.01, -0.013])
    fixed = wheel_count_factors(m, z, rho)
    want = wheel_count_residuals(z2[:-1], z2[1:], m, rho=rho)[0]
    got = [f.error(v) for f in fixed]
    np.testing.assert_allclose(got, 0.5 * np.sum(want**2, axis=1), rtol=1e-9)
    latent = wheel_count_factors(m, z, rho, latent=True)
    rho2 = rho + np.array([0.004, -0.002])
    v.insert(RADIUS_KEY, rho2)
    want = wheel_count_residuals(z2[:-1], z2[1:], m, rho=rho2)[0]
    got = [f.error(v) for f in latent]
    np.testing.assert_allclose(got, 0.5 * np.sum(want**2, axis=1), rtol=1e-9)


def test_a_latch_error_moves_one_count_not_the_travel_beyond():
    """Counts latched late at keyframe 1 (by 1 mm): the steps on either side of it move by
    -+1 mm, the travel from keyframe 0 to 2 does not; the count factor sees one count off."""
    W = np.array([0.05, 0.05])
    meas = WheelSlipMeasurements(
        np.array([0, 1]),
        np.array([1, 2]),
        W + np.array([0.001, -0.001]),
        np.tile(np.eye(3), (2, 1, 1)),
        np.array([0.1, 0.1]),
        np.ones((2, 6)),
        np.array([0.051, 0.1]),
        np.array([0.001, 0.001]),
        np.array([1e-5, 1e-5]),
    )
    z = np.array([[0, 0, 0, 0, 0.0, 0.05], [0, 0, 0, 0, 0.05, 0.05], [0, 0, 0, 0, 0.1, 0.0]])
    r = wheel_count_residuals(z[:-1], z[1:], meas)[0]
    np.testing.assert_allclose(r[:, 0], 0.0, atol=1e-12)  # true steps are consistent
    np.testing.assert_allclose(r[:, 1], [-1.0, 0.0], atol=1e-9)  # one count, 1 sigma off


def test_wheel_slip_residual_zero_for_consistent_motion():
    """Driving straight with slip S: forward step (1 - S) W, no lateral/vertical, no rotation."""
    W, S = 0.1, 0.2
    meas = WheelSlipMeasurements(
        np.array([0]),
        np.array([1]),
        np.array([W]),
        np.eye(3)[None],
        np.array([0.1]),
        np.ones((1, 6)),
        np.array([W]),
        np.array([1e-3]),
        np.array([1e-3]),
    )
    T0 = np.eye(4)[None]
    T1 = np.eye(4)[None].copy()
    T1[0, 0, 3] = (1 - S) * W
    z0, z1 = np.array([[S, 0, 0, 0, 0, W]]), np.array([[S, 0, 0, 0, W, 0]])
    r = wheel_slip_residuals(T0, T1, z0, meas)[0]
    np.testing.assert_allclose(r, 0.0, atol=1e-15)
    np.testing.assert_allclose(wheel_count_residuals(z0, z1, meas)[0], 0.0, atol=1e-15)


def test_wheel_slip_arc_chord_is_exact_for_constant_turn():
    """A constant-rate yaw turn over arc length d ends at the chord J_l(phi) e_x d."""
    psi, d = 0.4, 1.0
    meas = WheelSlipMeasurements(
        np.array([0]),
        np.array([1]),
        np.array([d]),
        exp_so3(np.array([[0, 0, psi]])),
        np.array([1.0]),
        np.ones((1, 6)),
        np.array([d]),
        np.array([1e-3]),
        np.array([1e-3]),
    )
    T1 = np.eye(4)[None].copy()
    T1[0, :3, :3] = exp_so3(np.array([0, 0, psi]))
    T1[0, :3, 3] = [np.sin(psi) / psi * d, (1 - np.cos(psi)) / psi * d, 0.0]
    r = wheel_slip_residuals(np.eye(4)[None], T1, np.array([[0, 0, 0, 0, 0, d]]), meas)[0]
    np.testing.assert_allclose(r, 0.0, atol=1e-12)


def test_custom_factor_and_block_agree_with_numpy_model():
    T0, T1, z, meas = _random_problem(k=3, seed=3)
    r, H0, H1, Hz = wheel_slip_residuals(T0, T1, z, meas, jacobians=True)
    v = gtsam.Values()
    for k in range(4):
        T = T0[k] if k < 3 else T1[2]
        v.insert(pose_key(k), gtsam.Pose3(T))
        v.insert(slip_key(k), z[min(k, 2)].copy())
    f = wheel_slip_custom_factor(meas, 1)
    # CustomFactor at interval 1 uses X1 = T0[1] and X2 = T0[2]; rebuild the expectation there
    r1, G0, G1, Gz = wheel_slip_residuals(T0[1:2], T0[2:3], z[1:2], meas.subset([1]), True)
    assert f.error(v) == pytest.approx(0.5 * np.sum(r1**2))
    A, b = f.linearize(v).jacobian()
    np.testing.assert_allclose(A, np.hstack([G0[0], G1[0], Gz[0]]), atol=1e-9)
    np.testing.assert_allclose(b, -r1[0], atol=1e-12)
    # the numpy block on consecutive keyframes from the same Values
    chain = WheelSlipMeasurements(
        np.arange(3),
        np.arange(3) + 1,
        meas.travel_m,
        meas.R_gyro,
        meas.dt_s,
        meas.sigma,
        meas.count_m,
        meas.count_sigma_m,
        meas.travel_sigma_m,
    )
    block = WheelSlipBlock(chain)
    poses, zz = extract_state(v)
    rb = wheel_slip_residuals(poses[:3], poses[1:], zz[:3], chain)[0]
    np.testing.assert_allclose(block.residuals(v, np.arange(4)), rb)
    g = gtsam.GaussianFactorGraph()
    block.linearize_into(g, v, np.arange(4))
    assert g.size() == 3
    assert block.error(v, np.arange(4)) == pytest.approx(0.5 * np.sum(rb**2))
    # the linear factors reproduce the residuals at zero step: |b|^2 = |r|^2
    zero = gtsam.VectorValues()
    for k in range(4):
        zero.insert(pose_key(k), np.zeros(6))
        zero.insert(slip_key(k), np.zeros(Z_DIM))
    assert g.error(zero) == pytest.approx(0.5 * np.sum(rb**2))


def _numerical_jacobian(factor, v: gtsam.Values, key: int, dim: int) -> np.ndarray:
    """Whitened-error Jacobian of a native factor by central differences on the manifold."""

    def err(vals):
        return factor.whitenedError(vals)

    cols = []
    for j in range(dim):
        d = np.zeros(dim)
        d[j] = EPS
        delta_p, delta_m = gtsam.VectorValues(), gtsam.VectorValues()
        delta_p.insert(key, d)
        delta_m.insert(key, -d)
        vp = v.retract(delta_p)
        vm = v.retract(delta_m)
        cols.append((err(vp) - err(vm)) / (2 * EPS))
    return np.column_stack(cols)


def test_vo_factor_moves_camera_motion_and_covariance_to_body():
    rng = np.random.default_rng(1)
    T_bc = np.eye(4)
    T_bc[:3, :3] = exp_so3(np.array([-1.9, 0.1, -1.4]))
    T_bc[:3, 3] = [0.3, 0.0, 0.8]
    T_wb0 = np.eye(4)
    T_wb0[:3, :3] = exp_so3(rng.normal(size=3) * 0.2)
    T_rel_b = np.eye(4)
    T_rel_b[:3, :3] = exp_so3(np.array([0.0, 0.0, 0.05]))
    T_rel_b[:3, 3] = [0.07, 0.002, 0.0]
    T_rel_c = np.linalg.inv(T_bc) @ T_rel_b @ T_bc
    Tb, cov_b = vo_measurement_in_body(T_rel_c, np.eye(6), T_bc)
    np.testing.assert_allclose(Tb.matrix(), T_rel_b, atol=1e-12)
    # covariance: a camera-frame perturbation xi_c is the body perturbation Ad(T_bc) xi_c
    xi_c = rng.normal(size=6) * 1e-4
    Tc_pert = gtsam.Pose3(T_rel_c).retract(xi_c).matrix()
    Tb_pert, _ = vo_measurement_in_body(Tc_pert, np.eye(6), T_bc)
    xi_b = gtsam.Pose3.Logmap(Tb.between(Tb_pert))
    Ad = gtsam.Pose3(T_bc).AdjointMap()
    np.testing.assert_allclose(xi_b, Ad @ xi_c, atol=1e-9)
    np.testing.assert_allclose(cov_b, Ad @ Ad.T, atol=1e-12)
    f = vo_between_factor(0, 1, T_rel_c, np.eye(6) * 1e-4, T_bc, kernel="none")
    v = gtsam.Values()
    v.insert(pose_key(0), gtsam.Pose3(T_wb0))
    v.insert(pose_key(1), gtsam.Pose3(T_wb0 @ T_rel_b))
    assert f.error(v) == pytest.approx(0.0, abs=1e-16)


def test_robust_vo_factor_downweights_an_outlier():
    T_bc = np.eye(4)
    T_rel = np.eye(4)
    T_rel[2, 3] = 0.07
    cov = np.diag([1e-6] * 3 + [1e-6] * 3)
    fr = vo_between_factor(0, 1, T_rel, cov, T_bc, kernel="huber")
    fg = vo_between_factor(0, 1, T_rel, cov, T_bc, kernel="none")
    v = gtsam.Values()
    v.insert(pose_key(0), gtsam.Pose3())
    v.insert(pose_key(1), gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 0.5])))
    assert fr.error(v) < 0.05 * fg.error(v)


def test_attitude_factor_constrains_roll_pitch_not_yaw():
    up = np.array([0.0, 0.0, 1.0])
    f = attitude_factor(0, up, 0.01)
    v = gtsam.Values()
    v.insert(pose_key(0), gtsam.Pose3(gtsam.Rot3.Yaw(1.2), np.zeros(3)))
    assert f.error(v) == pytest.approx(0.0, abs=1e-20)
    v.update(pose_key(0), gtsam.Pose3(gtsam.Rot3.Roll(0.01), np.zeros(3)))
    assert f.error(v) == pytest.approx(0.5, rel=1e-3)  # 1 sigma of roll
    # measured up axis of a body pitched by +0.1 rad (nose down, Eq. 14 convention)
    R = gtsam.Rot3.Ypr(0.3, 0.1, 0.0).matrix()
    f2 = attitude_factor(0, R.T @ up, 0.01)
    v.update(pose_key(0), gtsam.Pose3(gtsam.Rot3(R), np.zeros(3)))
    assert f2.error(v) == pytest.approx(0.0, abs=1e-18)


def test_gnss_factor_lever_arm():
    arm = np.array([0.2, -0.1, 0.5])
    T = gtsam.Pose3(gtsam.Rot3.Yaw(np.pi / 2), np.array([10.0, 5.0, 1.0]))
    antenna = T.transformFrom(arm)
    f = gnss_factor(0, antenna, np.eye(3) * 0.01, arm, kernel="none")
    v = gtsam.Values()
    v.insert(pose_key(0), T)
    assert f.error(v) == pytest.approx(0.0, abs=1e-18)
    f0 = gnss_factor(0, T.translation(), np.eye(3) * 0.01, np.zeros(3), kernel="none")
    assert f0.error(v) == pytest.approx(0.0, abs=1e-18)
    J = _numerical_jacobian(f, v, pose_key(0), 6)
    A, _ = f.linearize(v).jacobian()
    np.testing.assert_allclose(A, J, atol=1e-6)


def test_lie_helpers():
    rng = np.random.default_rng(2)
    phi = rng.normal(size=(20, 3))
    phi[0] = [0, 0, 0]
    phi[1] = [1e-8, 0, 0]
    phi[2] = [np.pi - 1e-6, 0, 0]
    R = exp_so3(phi)
    np.testing.assert_allclose(exp_so3(log_so3(R)), R, atol=1e-9)
    for i in range(3, 20):
        np.testing.assert_allclose(R[i], gtsam.Rot3.Expmap(phi[i]).matrix(), atol=1e-12)
    # J_l = integral of Exp(s phi) ds; Jr^-1 and Jl^-1 invert Jr and Jl
    p = phi[5]
    s = np.linspace(0, 1, 2001)
    integ = np.trapezoid(exp_so3(s[:, None] * p), s, axis=0)
    np.testing.assert_allclose(jl_so3(p), integ, atol=1e-6)
    np.testing.assert_allclose(jl_inv_so3(p) @ jl_so3(p), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(jr_inv_so3(p) @ jl_so3(-p), np.eye(3), atol=1e-12)
    rpy = rpy_from_matrix(gtsam.Rot3.Ypr(0.3, -0.2, 0.1).matrix())
    np.testing.assert_allclose(rpy, [0.1, -0.2, 0.3], atol=1e-12)
    steps = np.tile(np.eye(4), (9, 1, 1))
    steps[:, :3, :3] = exp_so3(rng.normal(size=(9, 3)) * 0.1)
    steps[:, :3, 3] = rng.normal(size=(9, 3))
    chain = compose_chain(np.eye(4), steps)
    ref = [np.eye(4)]
    for S in steps:
        ref.append(ref[-1] @ S)
    np.testing.assert_allclose(chain, np.stack(ref), atol=1e-12)
    t = np.array([0, 10, 20], np.int64)
    mid = interpolate_poses(t, chain[:3], np.array([5, 20, 30]))
    np.testing.assert_allclose(mid[0, :3, 3], 0.5 * (chain[0, :3, 3] + chain[1, :3, 3]))
    np.testing.assert_allclose(mid[1], chain[2], atol=1e-12)
    np.testing.assert_allclose(mid[2], chain[2], atol=1e-12)  # clamped
