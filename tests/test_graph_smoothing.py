"""Batch and fixed-lag smoothing on synthetic runs with known slip (furrow.graph.synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

from furrow.config import FurrowConfig
from furrow.errors import DataError
from furrow.graph import (
    STATES_COLUMNS,
    RelativeMotions,
    batch_smooth,
    build_problem,
    fixed_lag_smooth,
    read_states_csv,
    select_keyframes,
    smooth_run,
)
from furrow.graph.api import evaluate_against_truth
from furrow.graph.metrics import patch_ids, patch_slip
from furrow.graph.synthetic import synthetic_run
from furrow.io.trajectory import Trajectory, read_tum
from furrow.metrics.trajectory import ape
from furrow.streams import Run


def _ate(t_ns, T, T_ref) -> float:
    est = Trajectory.from_matrices(t_ns, T)
    ref = Trajectory.from_matrices(t_ns, T_ref)
    return ape(est, ref, "se3", rotation=False).translation_m.rmse


@pytest.fixture(scope="module")
def mixed():
    syn = synthetic_run(150.0, seed=4, terrain="mixed")
    cfg = FurrowConfig()
    problem = build_problem(syn.run, cfg, syn.vo)
    return syn, cfg, problem, batch_smooth(problem, cfg)


def test_batch_recovers_slip_and_beats_vo_and_wheels(mixed):
    syn, cfg, problem, res = mixed
    assert res.stats["converged"]
    assert len(res) == syn.t_ns.size
    np.testing.assert_array_equal(res.t_ns, syn.t_ns)
    err = res.slip - syn.slip_true
    assert np.sqrt(np.mean(err**2)) < 0.015
    # run-level travel reduction within 3 sigma of the truth
    W = problem.wheel.travel_m
    tr_true = 1.0 - (syn.distance_m[-1] - syn.distance_m[0]) / np.sum(W)
    assert res.travel_reduction_std is not None and res.travel_reduction_std > 0
    assert abs(res.travel_reduction - tr_true) < 3 * res.travel_reduction_std + 1e-3
    # calibrated: the truth inside +-2 sigma for most keyframes, sigma not absurdly large
    inside = np.mean(np.abs(err) <= 2 * res.slip_std)
    assert 0.85 <= inside <= 1.0
    assert np.median(res.slip_std) < 0.03
    ate_fused = _ate(res.t_ns, res.T_world_body, syn.T_world_body)
    ate_wheel = _ate(res.t_ns, res.wheel_only, syn.T_world_body)
    ate_vo = _ate(res.t_ns, res.vo_only, syn.T_world_body)
    assert ate_fused < ate_vo
    assert ate_fused < 0.2 * ate_wheel
    assert res.pose_cov_6x6 is not None and res.pose_cov_6x6.shape == (len(res), 6, 6)
    assert np.all(np.linalg.eigvalsh(res.pose_cov_6x6[::50]) > 0)
    # the synthetic gyro bias is found
    assert np.all(np.isfinite(res.gyro_bias_rad_s))


def test_dead_reckonings_start_at_the_fused_first_pose(mixed):
    """VO-only and wheel-only share the fused world frame: same first pose, own motion."""
    _, _, problem, res = mixed
    for mine, raw in ((res.wheel_only, problem.wheel_only), (res.vo_only, problem.vo_only)):
        np.testing.assert_allclose(mine[0], res.T_world_body[0], atol=1e-9)
        rel = np.linalg.inv(mine[:-1]) @ mine[1:]
        rel_raw = np.linalg.inv(raw[:-1]) @ raw[1:]
        np.testing.assert_allclose(rel, rel_raw, atol=1e-9)


def test_per_patch_slip_beats_naive_estimate(mixed):
    syn, _, problem, res = mixed
    ids = patch_ids(syn.distance_m)[:-1]
    step_true = np.diff(syn.distance_m)
    ps = patch_slip(
        ids,
        problem.wheel.travel_m,
        res.slip[:-1],
        step_true,
        step_true / (1.0 - syn.slip_true[:-1]),
        np.linalg.norm(syn.vo.T_rel[:, :3, 3], axis=1),
    )
    assert ps.rmse("estimate") < ps.rmse("naive")


def test_fixed_lag_agrees_with_batch(mixed):
    syn, cfg, problem, res = mixed
    cfg_fl = cfg.model_copy(deep=True)
    cfg_fl.graph.smoother = "fixed_lag"
    cfg_fl.graph.fixed_lag_s = 15.0
    fl = fixed_lag_smooth(problem, cfg_fl)
    assert fl.smoother == "fixed_lag" and fl.stats["windows"] > 3
    assert np.all(np.isfinite(fl.slip_std))
    rms_b = np.sqrt(np.mean((res.slip - syn.slip_true) ** 2))
    rms_f = np.sqrt(np.mean((fl.slip - syn.slip_true) ** 2))
    assert rms_f < 1.3 * rms_b
    assert _ate(fl.t_ns, fl.T_world_body, syn.T_world_body) < 1.5 * _ate(
        res.t_ns, res.T_world_body, syn.T_world_body
    )
    # fixed-lag marginals use less data than the full smoother's: not smaller on average
    assert np.median(fl.slip_std) >= 0.95 * np.median(res.slip_std)


def test_dropped_vo_blocks_bridge_with_wheels(mixed):
    syn, cfg, _, res = mixed
    t = (syn.vo.t0_ns - syn.vo.t0_ns[0]) * 1e-9
    drop = np.isin(np.floor(t / 2.0) % 10, (1, 4, 7))  # 2-s blocks, 30 % of the steps
    vo_gap = syn.vo.with_valid(~drop)
    res_gap = smooth_run(syn.run, cfg, vo_gap)
    ate_full = _ate(res.t_ns, res.T_world_body, syn.T_world_body)
    ate_gap = _ate(res_gap.t_ns, res_gap.T_world_body, syn.T_world_body)
    # this synthetic VO is far better than the wheels (2.7 cm ATE over 90 m), so 2-s gaps
    # cost more here than on the simulator's runs (bench/graph_sim.py has those figures)
    assert ate_gap <= 3.0 * ate_full
    in_gap = np.zeros(len(res_gap), bool)
    in_gap[:-1] = drop
    assert np.median(res_gap.slip_std[in_gap]) > 1.2 * np.median(res_gap.slip_std[~in_gap])


def test_gnss_only_run_without_vo():
    syn = synthetic_run(120.0, seed=5, terrain="constant", gnss_hz=2.0, gnss_sigma_m=0.3)
    cfg = FurrowConfig()
    res = smooth_run(syn.run, cfg, vo=None)
    assert res.vo_only is None
    assert res.stats["gnss_factors"] > 200 and res.stats["vo_factors"] == 0
    m = evaluate_against_truth(res, syn.run)
    assert m["ate_fused_m"] < 0.5 * m["ate_wheel_m"]
    assert abs(res.travel_reduction - 0.05) < 3 * res.travel_reduction_std + 0.01


def test_writers_round_trip_and_interpolation(mixed, tmp_path):
    _, _, _, res = mixed
    files = res.write(tmp_path / "out")
    assert set(files) == {"trajectory", "states", "wheel", "vo"}
    traj = read_tum(files["trajectory"])
    np.testing.assert_array_equal(traj.t_ns, res.t_ns)
    np.testing.assert_allclose(traj.position_xyz_m, res.position_xyz_m, atol=1e-9)
    states = read_states_csv(files["states"])
    assert tuple(states) == STATES_COLUMNS
    np.testing.assert_array_equal(states["t_ns"], res.t_ns)
    np.testing.assert_array_equal(states["slip"], res.slip)
    np.testing.assert_array_equal(states["slip_std"], res.slip_std)
    np.testing.assert_allclose(states["pitch_rad"], res.pitch_rad)
    mid = (res.t_ns[10] + res.t_ns[11]) // 2
    at = res.interpolate(np.array([res.t_ns[10], mid]))
    np.testing.assert_allclose(at["T_world_body"][0], res.T_world_body[10], atol=1e-12)
    np.testing.assert_allclose(
        at["T_world_body"][1][:3, 3],
        0.5 * (res.position_xyz_m[10] + res.position_xyz_m[11]),
        atol=1e-6,
    )
    assert at["slip"][1] == pytest.approx(0.5 * (res.slip[10] + res.slip[11]), abs=1e-9)


def test_select_keyframes_fills_gaps_and_snaps_gnss():
    s = 1_000_000_000
    vo = np.array([0, s // 10, 2 * s // 10, 5 * s], np.int64)
    gnss = np.array([s // 10 + 1_000_000, 3 * s], np.int64)
    t, gi = select_keyframes(0, 6 * s, vo, gnss, rate_hz=10.0, snap_ns=5_000_000)
    assert np.all(np.diff(t) <= 0.15 * s + 1)
    assert set(vo).issubset(set(t))
    assert t[gi[0]] == s // 10  # snapped onto the VO keyframe
    assert t[gi[1]] == 3 * s  # a keyframe of its own
    assert t[0] == 0 and t[-1] == 6 * s


def test_build_problem_errors():
    syn = synthetic_run(5.0, seed=0)
    with pytest.raises(DataError, match="no wheel encoders"):
        build_problem(Run("imu-only", imu=syn.run.imu))
    with pytest.raises(DataError, match="step 0 ends"):
        RelativeMotions(
            np.array([5]), np.array([5]), np.eye(4)[None], np.eye(6)[None], np.array([True])
        )


def test_travel_reduction_sigma_matches_joint_marginal():
    """sigma of the run's travel reduction = sqrt(w^T Sigma_SS w) from GTSAM's joint marginal."""
    import gtsam

    from furrow.graph.factors import WheelSlipBlock
    from furrow.graph.keys import slip_key
    from furrow.graph.smoothers import _linear_system, _travel_weights, _weighted_slip_variance

    syn = synthetic_run(20.0, seed=1)
    problem = build_problem(syn.run, FurrowConfig(), syn.vo).with_fixed_radius()
    kf = np.arange(len(problem))
    v = problem.values()
    gfg = _linear_system(problem.graph(), WheelSlipBlock(problem.wheel), v, kf)
    w, wsum = _travel_weights(problem, kf)
    w = w / wsum
    joint = gtsam.Marginals(gfg, v).jointMarginalCovariance(
        gtsam.KeyVector([slip_key(k) for k in kf])
    )
    C = np.array([[joint.at(slip_key(i), slip_key(j))[0, 0] for j in kf] for i in kf])
    assert _weighted_slip_variance(gfg, kf, w) == pytest.approx(w @ C @ w, rel=1e-9)


@pytest.fixture(scope="module")
def linearised():
    """A short synthetic run's linear system at its initial guess: (gfg, keyframes, values)."""
    from furrow.graph.factors import WheelSlipBlock
    from furrow.graph.smoothers import _linear_system

    syn = synthetic_run(15.0, seed=2, gnss_hz=1.0)
    problem = build_problem(syn.run, FurrowConfig(), syn.vo).with_fixed_radius()
    kf = np.arange(len(problem))
    v = problem.values()
    return _linear_system(problem.graph(), WheelSlipBlock(problem.wheel), v, kf), kf, v


def test_selected_inverse_matches_gtsam_marginals(linearised):
    import gtsam

    from furrow.graph.keys import pose_key, slip_key
    from furrow.graph.smoothers import _posterior

    gfg, kf, v = linearised
    std, cov, _, _ = _posterior(gfg, kf, kf, True)
    m = gtsam.Marginals(gfg, v)
    for k in (0, 7, len(kf) // 2, len(kf) - 1):
        assert std[k] == pytest.approx(np.sqrt(m.marginalCovariance(slip_key(k))[0, 0]), rel=1e-7)
        np.testing.assert_allclose(cov[k], m.marginalCovariance(pose_key(k)), rtol=1e-6, atol=1e-15)


def test_latent_constants_posterior_matches_gtsam_marginals():
    """With the rolling radii and the VO scale in (a GNSS-free run: both are consider
    parameters), the selected inverse's cross-covariances of every slip with the constants
    and the constants' own covariance match gtsam.Marginals; the systematic part of a slip's
    variance is Sigma_St Sigma_tt^-1 Sigma_tS, and what is left is the variance with the
    constants known (the marginal of the same graph with them clamped)."""
    import gtsam

    from furrow.graph.factors import WheelSlipBlock
    from furrow.graph.keys import RADIUS_KEY, slip_key
    from furrow.graph.smoothers import _linear_system, _posterior, constants_prior_factor
    from furrow.graph.voscale import VO_SCALE_KEY, CombinedBlock, VOScaleBlock

    syn = synthetic_run(15.0, seed=2)
    problem = build_problem(syn.run, FurrowConfig(), syn.vo)
    assert problem.latent_radius and problem.vo_scale is not None
    kf = np.arange(len(problem))
    tail = (RADIUS_KEY, VO_SCALE_KEY)
    v = problem.values()
    v.insert(RADIUS_KEY, np.zeros(2))
    v.insert(VO_SCALE_KEY, np.zeros(1))
    g = problem.graph(exclude=("vo",))
    g.add(constants_prior_factor(problem, tail))
    block = CombinedBlock(WheelSlipBlock(problem.wheel), VOScaleBlock(problem.vo_scale))
    gfg = _linear_system(g, block, v, kf)
    std, _, _, post = _posterior(gfg, kf, kf, False, None, tail)
    m = gtsam.Marginals(gfg, v)
    keys = gtsam.KeyVector([RADIUS_KEY, VO_SCALE_KEY])
    J = m.jointMarginalCovariance(keys)
    C = np.block([[J.at(a, b) for b in keys] for a in keys])
    np.testing.assert_allclose(post.cov, C, rtol=1e-6, atol=1e-14)
    # uncalibrated: the radius prior dominates, about 2 % on each side
    assert np.sqrt(np.diag(C))[:2] == pytest.approx([0.0206, 0.0206], rel=0.05)
    for k in (0, 5, len(kf) // 2, len(kf) - 2):
        Jk = m.jointMarginalCovariance(gtsam.KeyVector([slip_key(k), RADIUS_KEY, VO_SCALE_KEY]))
        cross = np.concatenate(
            [Jk.at(slip_key(k), RADIUS_KEY)[0], Jk.at(slip_key(k), VO_SCALE_KEY)[0]]
        )
        np.testing.assert_allclose(post.slip_cov[k], cross, rtol=1e-6, atol=1e-12)
    sys = post.keyframe_sys_std()
    # the constants known: clamp them with a very tight prior and take the marginal again
    tight = gtsam.GaussianFactorGraph()
    tight.push_back(gfg)
    tight.push_back(
        gtsam.JacobianFactor(
            RADIUS_KEY, np.eye(2) * 1e7, np.zeros(2), gtsam.noiseModel.Unit.Create(2)
        )
    )
    tight.push_back(
        gtsam.JacobianFactor(
            VO_SCALE_KEY, np.eye(1) * 1e7, np.zeros(1), gtsam.noiseModel.Unit.Create(1)
        )
    )
    std_known = _posterior(tight, kf, kf, False, None, tail)[0]
    np.testing.assert_allclose(np.sqrt(std**2 - sys**2), std_known, rtol=1e-4)
    # uncalibrated: both priors are in every slip's sigma, sqrt(0.0206^2 + 0.01^2) = 2.3 %
    assert np.all((sys > 0.018) & (sys < 0.025))


class _Steps:
    """The two things level_adaptive_slip_sigmas reads from a GraphProblem."""

    def __init__(self, travel_m: np.ndarray):
        self.slip_walk_travel_m = travel_m

    def __len__(self) -> int:
        return self.slip_walk_travel_m.size + 1


def test_level_adaptive_sigmas_follow_the_level_and_open_at_a_boundary():
    from furrow.graph.smoothers import level_adaptive_slip_sigmas

    cfg = FurrowConfig()
    g = cfg.graph  # rel 0.4, floor 0.001, window 1 m, jump gain 1, ceiling 0.05 per sqrt(m)
    d = np.full(400, 0.05)  # 20 m in 5 cm steps
    steps = _Steps(d)
    flat = level_adaptive_slip_sigmas(steps, np.full(401, 0.004), cfg)
    np.testing.assert_allclose(flat, g.slip_level_relative_sigma_per_sqrt_m * 0.004 * np.sqrt(d))
    firm = level_adaptive_slip_sigmas(steps, np.full(401, 0.0005), cfg)  # 0.4 * 0.05 % < floor
    np.testing.assert_allclose(firm, g.slip_level_sigma_min_per_sqrt_m * np.sqrt(d))
    # firm ground (0.5 %) then soft soil (8 %) at 10 m
    slip = np.where(np.arange(401) < 200, 0.005, 0.08)
    sig = level_adaptive_slip_sigmas(steps, slip, cfg) / np.sqrt(d)
    assert sig[199] == pytest.approx(g.slip_random_walk_sigma_per_sqrt_m)  # the jump: ceiling
    np.testing.assert_allclose(sig[:170], 0.4 * 0.005)  # > 1 m before it: the level's walk
    np.testing.assert_allclose(sig[230:], 0.4 * 0.08)
    assert np.all(np.diff(sig[170:200]) >= -1e-12)  # opens towards the boundary
    assert sig[185] > 5 * sig[100]
    with pytest.raises(Exception, match="slips for"):
        level_adaptive_slip_sigmas(steps, slip[:-1], cfg)


def test_with_slip_walk_replaces_only_the_walk(mixed):
    from furrow.errors import EstimationError

    _, cfg, problem, _ = mixed
    n = len(problem)
    p2 = problem.with_slip_walk(np.full(n - 1, 1e-3))
    assert len(p2.factors) == len(problem.factors)
    assert np.array_equal(np.sort(p2.kinds), np.sort(problem.kinds))
    keep = problem.kinds != "slip_rw"
    assert [id(f) for f, k in zip(problem.factors, keep, strict=True) if k] == [
        id(f) for f, k in zip(p2.factors, p2.kinds != "slip_rw", strict=True) if k
    ]
    with pytest.raises(EstimationError, match="slip random-walk sigmas"):
        problem.with_slip_walk(np.full(n - 2, 1e-3))
    with pytest.raises(EstimationError, match="finite positive"):
        problem.with_slip_walk(np.zeros(n - 1))


def test_level_adaptive_two_passes_batch_and_fixed_lag_agree(mixed):
    from furrow.graph import smooth

    syn, cfg, problem, res_rw = mixed  # the fixture's result: batch, one pass
    batch = smooth(problem, cfg)  # default: level_adaptive, two passes
    cfg_fl = cfg.model_copy(deep=True)
    cfg_fl.graph.smoother = "fixed_lag"
    cfg_fl.graph.fixed_lag_s = 15.0
    fl = smooth(problem, cfg_fl)
    assert batch.smoother == "batch" and fl.smoother == "fixed_lag"
    assert batch.stats["first_pass_iterations"] <= 2
    rms = {
        k: float(np.sqrt(np.mean((r.slip - syn.slip_true) ** 2)))
        for k, r in (("rw", res_rw), ("batch", batch), ("fl", fl))
    }
    assert rms["batch"] <= 1.05 * rms["rw"]
    assert rms["fl"] < 1.3 * rms["batch"]
    assert np.all(np.isfinite(fl.slip_std)) and np.all(np.isfinite(batch.slip_std))


def test_level_passes_take_the_walk_to_the_truths_on_firm_ground():
    """On firm ground (0.3 % slip) the run-wide walk's slip is as noisy as the slip itself,
    so the walk its level and jumps give is several times the one the true slip gives; each
    level pass takes the level from a less noisy slip (graph.slip_level_passes)."""
    from furrow.graph import smooth
    from furrow.graph.smoothers import level_adaptive_slip_sigmas

    syn = synthetic_run(60.0, seed=4, terrain="firm")
    cfg = FurrowConfig()
    problem = build_problem(syn.run, cfg, syn.vo)
    truth = level_adaptive_slip_sigmas(problem, syn.slip_true, cfg)

    def walk_over_truth(slip: np.ndarray) -> float:
        return float(np.median(level_adaptive_slip_sigmas(problem, slip, cfg) / truth))

    ratios, rmse = [walk_over_truth(batch_smooth(problem, cfg).slip)], []
    for passes in (1, 2):
        c = cfg.model_copy(deep=True)
        c.graph.slip_level_passes = passes
        res = smooth(problem, c)
        assert res.stats["slip_level_passes"] == passes
        ratios.append(walk_over_truth(res.slip))
        rmse.append(float(np.sqrt(np.mean((res.slip - syn.slip_true) ** 2))))
    assert ratios[0] > 2.5  # the first pass's noise: 3.6x
    assert ratios[0] > ratios[1] > ratios[2]  # 1.8x, then 1.5x
    assert ratios[2] < 0.5 * ratios[0]
    assert rmse[1] < 0.8 * rmse[0]


def test_slip_weighted_sum_std_matches_the_joint_marginal(linearised):
    import gtsam

    from furrow.graph.keys import Z_DIM, slip_key
    from furrow.graph.smoothers import SlipPosterior

    gfg, kf, v = linearised
    combos = [
        (np.arange(10, 30), np.full(20, 1 / 20)),
        (np.array([40, 41, 43]), np.array([0.2, 0.5, 0.3])),
        (np.array([5]), np.array([1.0])),
        (np.zeros(0, np.int64), np.zeros(0)),
    ]
    got = SlipPosterior(gfg, kf).weighted_sum_std(combos)
    m = gtsam.Marginals(gfg, v)
    for (idx, w), s in zip(combos[:3], got[:3], strict=True):
        keys = gtsam.KeyVector([slip_key(int(k)) for k in idx])
        J = m.jointMarginalCovariance(keys).fullMatrix()
        sel = np.arange(len(idx)) * Z_DIM  # the slip is the first of each Z's components
        want = float(np.sqrt(w @ J[np.ix_(sel, sel)] @ w))
        assert s == pytest.approx(want, rel=1e-6)
    assert np.isnan(got[3])
    # a mean of correlated slips is more certain than one, less than if they were independent
    std1 = SlipPosterior(gfg, kf).weighted_sum_std([(np.array([20]), np.array([1.0]))])[0]
    assert got[0] < std1


def test_batch_result_answers_patch_slip_sigma(mixed):
    syn, cfg, problem, res = mixed
    assert res.slip_posterior is not None
    idx = np.arange(100, 130)
    s = res.slip_weighted_sum_std([(idx, np.full(idx.size, 1 / idx.size))])[0]
    # never above the mean of the keyframe sigmas (Cauchy-Schwarz), here well below
    assert 0 < s < np.mean(res.slip_std[idx])
    fl_cfg = cfg.model_copy(deep=True)
    fl_cfg.graph.fixed_lag_s = 15.0
    assert fixed_lag_smooth(problem, fl_cfg).slip_weighted_sum_std([(idx, idx * 0.0)]) is None
