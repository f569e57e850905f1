"""The VO scale as a latent variable: its Jacobian column, and what it does on a run whose VO
is short by a known factor, with and without GNSS."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from posejac import pose_jacobians

from furrow.config import FurrowConfig
from furrow.graph import build_problem, smooth
from furrow.graph.factors import robust_model, robust_threshold
from furrow.graph.keys import pose_key
from furrow.graph.lie import exp_so3
from furrow.graph.synthetic import synthetic_run
from furrow.graph.voscale import VO_SCALE_KEY, VOScaleBlock, VOScaleSteps, vo_scale_residuals


def _steps(kernel: str, seed: int = 0, offset: float = 0.01):
    rng = np.random.default_rng(seed)
    m = 4
    T = np.tile(np.eye(4), (m, 1, 1))
    T[:, :3, :3] = exp_so3(rng.normal(0, 0.05, (m, 3)))
    T[:, :3, 3] = rng.normal(0, 0.2, (m, 3))
    u = rng.normal(0, 0.2, (m, 3))
    A = rng.normal(0, 1, (m, 6, 6))
    cov = 1e-4 * (A @ np.swapaxes(A, -1, -2) + np.eye(6))
    k = robust_threshold(6, 0.95) if kernel != "none" else 0.0
    steps = VOScaleSteps(np.arange(m), np.arange(m) + 1, T, u, cov, kernel, k)
    P = np.tile(np.eye(4), (m + 1, 1, 1))
    for j in range(1, m + 1):
        d = np.eye(4)
        d[:3, :3] = exp_so3(rng.normal(0, offset, 3))
        d[:3, 3] = rng.normal(0, offset, 3)
        P[j] = P[j - 1] @ T[j - 1] @ d
    return steps, P


@pytest.mark.parametrize("drift", [None, (0.02, -0.05)])
def test_vo_scale_jacobians_match_numerical_derivatives(drift):
    steps, P = _steps("none")
    lam = 0.003
    T0, T1 = P[:-1], P[1:]
    beta = None if drift is None else np.array(drift)
    r, _, rr, H0, H1, Hl, Hd = vo_scale_residuals(T0, T1, lam, steps, True, beta)
    np.testing.assert_allclose(rr, r)  # no kernel: no reweighting
    h = 1e-6
    nums = pose_jacobians(
        lambda a, b: vo_scale_residuals(a, b, lam, steps, False, beta)[0], T0, T1, h
    )
    for H, num in zip((H0, H1), nums, strict=True):
        np.testing.assert_allclose(H, num, atol=1e-5 * np.abs(H).max())
    num = (
        vo_scale_residuals(T0, T1, lam + h, steps, False, beta)[0]
        - vo_scale_residuals(T0, T1, lam - h, steps, False, beta)[0]
    ) / (2 * h)
    np.testing.assert_allclose(Hl[:, :, 0], num, atol=1e-5 * np.abs(Hl).max())
    if beta is None:
        assert Hd is None
        return
    for j in range(2):
        d = np.zeros(2)
        d[j] = h
        num = (
            vo_scale_residuals(T0, T1, lam, steps, False, beta + d)[0]
            - vo_scale_residuals(T0, T1, lam, steps, False, beta - d)[0]
        ) / (2 * h)
        np.testing.assert_allclose(Hd[:, :, j], num, atol=1e-5 * np.abs(Hd).max())
    # the drift moves the rotation rows only, lambda the translation rows only
    assert not Hd[:, 3:].any() and not Hl[:, :3].any()


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy"])
def test_vo_scale_factor_is_gtsams_between_factor_to_first_order(kernel):
    # small residuals (0.1 mrad, 0.1 mm) inside the kernel; then large ones (outliers)
    for offset in (1e-4, 0.05):
        steps, P = _steps(kernel, seed=2, offset=offset)
        lam = 0.004
        r_w, loss = vo_scale_residuals(P[:-1], P[1:], lam, steps)
        v = gtsam.Values()
        for j in range(P.shape[0]):
            v.insert(pose_key(j), gtsam.Pose3(P[j]))
        for j in range(len(steps)):
            Tm = steps.T_body[j].copy()
            Tm[:3, 3] += lam * steps.u[j]
            model = robust_model(
                gtsam.noiseModel.Gaussian.Covariance(steps.cov[j]), 6, kernel, 0.95
            )
            f = gtsam.BetweenFactorPose3(pose_key(j), pose_key(j + 1), gtsam.Pose3(Tm), model)
            assert loss[j] == pytest.approx(f.error(v), rel=0.05 if offset > 0.01 else 1e-3)


def test_vo_scale_block_error_and_linear_factors():
    steps, P = _steps("huber", seed=3, offset=0.02)
    v = gtsam.Values()
    for j in range(P.shape[0]):
        v.insert(pose_key(j), gtsam.Pose3(P[j]))
    v.insert(VO_SCALE_KEY, np.array([0.002]))
    block = VOScaleBlock(steps)
    err, lin = block.evaluate(v, np.arange(P.shape[0]))
    assert err == pytest.approx(float(np.sum(vo_scale_residuals(P[:-1], P[1:], 0.002, steps)[1])))
    g = gtsam.GaussianFactorGraph()
    block.push_linear(g, lin)
    assert g.size() == len(steps)
    assert sorted(g.keys()) == sorted([pose_key(j) for j in range(P.shape[0])] + [VO_SCALE_KEY])


def _short_vo_run(scale: float, gnss: bool, gnss_sigma_m: float = 0.01):
    cfg = FurrowConfig()
    syn = synthetic_run(
        90.0,
        seed=3,
        terrain="constant",
        vo_trans_sigma_frac=0.001,
        vo_trans_sigma_floor_m=1e-4,
        gnss_hz=5.0 if gnss else None,
        gnss_sigma_m=gnss_sigma_m,
    )
    T = syn.vo.T_rel.copy()
    T[:, :3, 3] *= scale  # the VO's translations short by 1 - scale
    return syn, dataclasses.replace(syn.vo, T_rel=T), cfg


def test_with_gnss_the_graph_finds_the_vo_scale_and_unbiases_the_slip():
    syn, vo, cfg = _short_vo_run(0.995, gnss=True)
    res = smooth(build_problem(syn.run, cfg, vo), cfg)
    lam, lam_std = res.stats["vo_scale"], res.stats["vo_scale_std"]
    assert lam == pytest.approx(1 / 0.995 - 1, abs=max(3 * lam_std, 2e-4))
    # cm fixes over 50 m observe the scale: nearly all its information is theirs
    assert res.stats["vo_scale_estimated"]
    assert res.stats["vo_scale_fixes_share"] > 0.99
    off = cfg.model_copy(deep=True)
    off.graph.vo_scale = "off"
    res_off = smooth(build_problem(syn.run, off, vo), off)
    truth = float(np.mean(syn.slip_true))  # one terrain: 5 % everywhere
    bias = res.travel_reduction - truth
    bias_off = res_off.travel_reduction - truth
    # measured: +0.008 % with the scale, +0.16 % without
    assert abs(bias_off) > 0.001  # part of the VO's 0.5 % went into the slip (0.16 %)
    assert abs(bias) < 0.3 * abs(bias_off)


def test_without_gnss_the_scale_is_only_its_prior_and_widens_the_slip_sigma():
    syn, vo, cfg = _short_vo_run(0.995, gnss=False)
    cfg.graph.vo_scale = "always"
    res = smooth(build_problem(syn.run, cfg, vo), cfg)
    assert res.stats["vo_scale_std"] == pytest.approx(cfg.graph.vo_scale_prior_sigma, rel=0.05)
    off = cfg.model_copy(deep=True)
    off.graph.vo_scale = "off"
    res_off = smooth(build_problem(syn.run, off, vo), off)
    # scale and slip are degenerate without an absolute reference: the slip is the same and
    # its sigma now carries the scale's
    np.testing.assert_allclose(res.slip, res_off.slip, atol=2e-3)
    want = np.sqrt(res_off.slip_std**2 + (cfg.graph.vo_scale_prior_sigma * (1 - res.slip)) ** 2)
    np.testing.assert_allclose(np.median(res.slip_std), np.median(want), rtol=0.1)


def test_a_scale_the_fixes_barely_observe_stays_at_its_prior():
    # 0.5 m fixes, read as an SBAS receiver's (a 0.5 m, 120 s bias state), over 90 s: the
    # fixes hold a small share of the scale's information, so the scale stays at its prior
    # mean (the VO's own) instead of moving by what the slip and wheel residuals prefer
    syn, vo, cfg = _short_vo_run(0.995, gnss=True, gnss_sigma_m=0.5)
    problem = build_problem(syn.run, cfg, vo)
    assert problem.gnss_receiver.name == "sbas"
    res = smooth(problem, cfg)
    st = res.stats
    assert st["vo_scale_fixes_share"] < cfg.graph.vo_scale_min_information
    assert not st["vo_scale_estimated"]
    assert st["vo_scale"] == 0.0  # the prior mean
    assert st["vo_scale_data_std"] == pytest.approx(
        st["vo_scale_without_fixes_std"] * np.sqrt(1 - st["vo_scale_fixes_share"])
    )
    assert st["vo_scale_data_std"] <= st["vo_scale_without_fixes_std"] <= st["vo_scale_prior_std"]
    # the same threshold at 0 estimates it: the scale then moves off its prior
    est = cfg.model_copy(deep=True)
    est.graph.vo_scale_min_information = 0.0
    res_est = smooth(build_problem(syn.run, est, vo), est)
    assert res_est.stats["vo_scale_estimated"]
    assert res_est.stats["vo_scale"] != 0.0


@pytest.mark.slow
def test_the_vos_tilt_drift_no_longer_rolls_the_body_in_turns():
    # the case that showed the roll bias: furrow.sim's parcels route (RTK, a 20 deg and a 10 deg
    # turn over 55 m), its IMU as simulated (orientation errors 0.2 deg over 10 s), VO steps
    # from the truth with the pitch drift of furrow's stereo VO on its rendered images there
    # (+0.040 deg/m on seed 1). Without the drift state the graph rolled the body to turn the
    # yaw rate into the pitch rate the VO claimed (rendered: 0.76 deg; here 0.6 deg)
    import math

    from furrow.graph.api import nees_blocks
    from furrow.graph.simeval import vo_from_truth
    from furrow.sim import build_run

    sim = build_run("parcels", seed=1, images=False)
    cfg = FurrowConfig.model_validate(sim.config.model_dump())
    g = cfg.graph
    g.attitude_correlation_s = 10.0  # the attitude sigma, 0.2 deg, comes from the IMU's covariance
    g.gyro_noise_rad_s_sqrt_hz = math.radians(0.03) * 1.5
    vo = vo_from_truth(sim.run, cfg, np.random.default_rng(1))
    drift = 0.040  # deg/m, pitch
    R_bc = cfg.sensors.T_body_cam()[:3, :3]
    step = np.linalg.norm(vo.T_rel[:, :3, 3], axis=1)
    R_drift = exp_so3(np.outer(step * math.radians(drift), [0.0, 1.0, 0.0]))  # body frame
    T = vo.T_rel.copy()
    T[:, :3, :3] = T[:, :3, :3] @ (R_bc.T @ R_drift @ R_bc)
    vo = dataclasses.replace(vo, T_rel=T)
    off = cfg.model_copy(deep=True)
    off.graph.vo_tilt_drift = "off"
    nb_off = nees_blocks(smooth(build_problem(sim.run, off, vo), off), sim.run)
    # this case's drift is one constant: the drift as one constant for the run
    one = cfg.model_copy(deep=True)
    one.graph.vo_tilt_drift_walk_deg_per_m_sqrt_m = 0.0
    res = smooth(build_problem(sim.run, one, vo), one)
    assert res.stats["attitude_sigma"]["source"] == "log"
    assert res.stats["attitude_sigma"]["sigma_deg"] == pytest.approx(0.2)
    nb = nees_blocks(res, sim.run)
    # the default, a drift that may wander from node to node (5 m)
    nb_walk = nees_blocks(smooth(build_problem(sim.run, cfg, vo), cfg), sim.run)
    # measured: without the drift roll 0.63 deg, NEES 105 for 2 dof; one drift 0.068 deg, 1.34,
    # drift 0.043 deg/m; wandering 0.060 deg, 1.03 (its sigmas wider than this case needs)
    assert abs(nb_off["roll_error_mean_deg"]) > 0.4
    assert nb_off["nees_roll_pitch_mean"] / 2 > 5
    for b in (nb, nb_walk):
        assert abs(b["roll_error_mean_deg"]) < 0.15 and abs(b["pitch_error_mean_deg"]) < 0.15
    assert 0.5 <= nb["nees_roll_pitch_mean"] / nb["nees_roll_pitch_dof"] <= 2.0
    assert nb_walk["nees_roll_pitch_mean"] < nb["nees_roll_pitch_mean"]
    assert res.stats["vo_tilt_drift_deg_per_m"][1] == pytest.approx(drift, abs=0.01)
