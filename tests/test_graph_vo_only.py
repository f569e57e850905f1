"""The VO-only graph (a log with stereo but no wheel data): the motion prior's Jacobians, the
smoothed trajectory of a synthetic run against its truth, and the error without any odometry."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from posejac import retract

from furrow.config import FurrowConfig
from furrow.errors import DataError
from furrow.graph import smooth_run
from furrow.graph.api import evaluate_against_truth
from furrow.graph.lie import exp_so3
from furrow.graph.synthetic import synthetic_run
from furrow.graph.vo_only import NO_WHEELS_REASON, MotionPriorBlock


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = exp_so3(rng.normal(0, 0.3, (n, 3)))
    T[:, :3, 3] = np.cumsum(rng.normal(0.5, 0.2, (n, 3)), axis=0)
    return T


def test_motion_prior_jacobians_match_numerical_differentiation():
    T = _poses(5, 0)
    dt = np.array([0.1, 0.12, 0.09, 0.1])
    block = MotionPriorBlock(dt, np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0]))
    r, A, B, C = block.residuals(T)
    h = 1e-6
    for k in range(len(block)):
        for which, H in ((k, A), (k + 1, B), (k + 2, C)):
            num = np.zeros((6, 6))
            for j in range(6):
                d = np.zeros(6)
                d[j] = h
                Tp, Tm = T.copy(), T.copy()
                Tp[which] = retract(T[which : which + 1], d)[0]
                Tm[which] = retract(T[which : which + 1], -d)[0]
                num[:, j] = (
                    block.residuals(Tp, False)[0][k] - block.residuals(Tm, False)[0][k]
                ) / (2 * h)
            np.testing.assert_allclose(H[k], num, atol=1e-6, rtol=1e-5)


def test_motion_prior_is_zero_for_a_constant_twist():
    step = gtsam.Pose3.Expmap(np.array([0.0, 0.01, 0.05, 0.6, 0.0, 0.02])).matrix()
    T = [np.eye(4)]
    for _ in range(6):
        T.append(T[-1] @ step)
    block = MotionPriorBlock(np.full(6, 0.1), np.ones(6))
    assert np.abs(block.residuals(np.stack(T), False)[0]).max() < 1e-12


def test_vo_only_graph_recovers_a_synthetic_trajectory():
    cfg = FurrowConfig()
    sr = synthetic_run(20.0, seed=3, config=cfg)
    run = dataclasses.replace(sr.run, wheels=None, imu=None)
    # two failed VO steps: the motion prior carries the trajectory across them
    valid = sr.vo.valid.copy()
    valid[[40, 90]] = False
    res = smooth_run(run, cfg, vo=sr.vo.with_valid(valid))
    assert len(res) == sr.t_ns.size
    assert res.stats["graph"] == "vo_only" and res.stats["converged"]
    assert res.stats["vo_factors"] == valid.sum()
    assert res.wheel_only is None and res.vo_only is not None
    assert np.isnan(res.slip).all() and np.isnan(res.travel_reduction)
    assert res.stats["slip_note"] == NO_WHEELS_REASON
    truth = evaluate_against_truth(res, run)
    dist = np.linalg.norm(np.diff(sr.T_world_body[:, :3, 3], axis=0), axis=1).sum()
    # the synthetic VO's noise (1 % of the step) drifts a few cm over 12 m
    assert truth["ate_fused_m"] < 0.01 * dist, (truth, dist)
    assert "slip_rmse" not in truth  # no slip is estimated without wheel travel
    # the relative motion across a failed step follows its neighbours (constant velocity)
    step = np.linalg.norm(np.diff(res.position_xyz_m, axis=0), axis=1)
    true_step = np.linalg.norm(np.diff(sr.T_world_body[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(step[[40, 90]], true_step[[40, 90]], atol=0.01)
    speed_true = true_step / np.diff(sr.t_ns * 1e-9)
    assert abs(np.median(res.speed_m_s) - np.median(speed_true)) < 0.02
    assert res.pose_cov_6x6 is not None and np.all(np.isfinite(res.pose_cov_6x6))
    # the position's uncertainty grows along the run (no absolute reference)
    sd = np.sqrt(res.pose_cov_6x6[:, 3, 3])
    assert sd[-1] > sd[1]


def test_a_log_without_wheels_odometry_or_stereo_fails_naming_the_fix():
    sr = synthetic_run(5.0, seed=0)
    run = dataclasses.replace(sr.run, wheels=None, wheel_odom=None)
    with pytest.raises(DataError, match=r"no wheel encoders.*left_image / right_image") as e:
        smooth_run(run, FurrowConfig(), vo=None)
    assert "\n" not in str(e.value)
