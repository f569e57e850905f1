"""The VO scale as a latent variable: its Jacobian column, and what it does on a run whose VO
is short by a known factor, with and without GNSS."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from furrow.config import FurrowConfig
from furrow.graph import build_problem, smooth
from furrow.graph.factors import robust_model
from furrow.graph.keys import pose_key
from furrow.graph.lie import exp_so3
from furrow.graph.synthetic import synthetic_run
from furrow.graph.voscale import VO_SCALE_KEY, VOScaleBlock, VOScaleSteps


def _steps(kernel: str, seed: int = 0):
    rng = np.random.default_rng(seed)
    m = 4
    T = np.tile(np.eye(4), (m, 1, 1))
    T[:, :3, :3] = exp_so3(rng.normal(0, 0.05, (m, 3)))
    T[:, :3, 3] = rng.normal(0, 0.2, (m, 3))
    u = rng.normal(0, 0.2, (m, 3))
    cov = np.diag([1e-4] * 3 + [1e-4] * 3)
    models = [
        robust_model(gtsam.noiseModel.Gaussian.Covariance(cov), 6, kernel, 0.95) for _ in range(m)
    ]
    steps = VOScaleSteps(np.arange(m), np.arange(m) + 1, T, u, models)
    v = gtsam.Values()
    P = np.tile(np.eye(4), (m + 1, 1, 1))
    for k in range(1, m + 1):
        d = np.eye(4)
        d[:3, :3] = exp_so3(rng.normal(0, 0.01, 3))
        d[:3, 3] = rng.normal(0, 0.01, 3)
        P[k] = P[k - 1] @ T[k - 1] @ d
    for k in range(m + 1):
        v.insert(pose_key(k), gtsam.Pose3(P[k]))
    v.insert(VO_SCALE_KEY, np.array([0.003]))
    return steps, v


@pytest.mark.parametrize("kernel", ["none", "huber"])
def test_scale_column_matches_the_derivative_of_the_whitened_residual(kernel):
    steps, v = _steps(kernel)
    block = VOScaleBlock(steps)
    _, lin = block.evaluate(v, np.arange(5))
    lam = float(v.atVector(VO_SCALE_KEY)[0])
    for j, jf in enumerate(lin):
        A, b = jf.jacobian()
        f = steps.factor(j, lam)
        # the pose columns and b are GTSAM's own linearisation of the scaled factor
        A_native, b_native = f.linearize(v).jacobian()
        np.testing.assert_allclose(A[:, :12], A_native, atol=1e-12)
        np.testing.assert_allclose(b, b_native, atol=1e-12)
        # the scale column: d(whitened residual)/d(lambda), the robust weight held fixed
        h = 1e-5
        e = (
            steps.factor(j, lam + h).whitenedError(v) - steps.factor(j, lam - h).whitenedError(v)
        ) / (2 * h)
        if kernel == "none":
            np.testing.assert_allclose(A[:, 12], e, rtol=1e-5, atol=1e-6)
        else:  # the weight varies with lambda too; at these small residuals it is 1
            np.testing.assert_allclose(A[:, 12], e, rtol=1e-4, atol=1e-4)
    assert block.evaluate(v, np.arange(5), jacobians=False)[0] == pytest.approx(
        sum(steps.factor(j, lam).error(v) for j in range(len(steps)))
    )


def _short_vo_run(scale: float, gnss: bool):
    cfg = FurrowConfig()
    syn = synthetic_run(
        90.0,
        seed=3,
        terrain="constant",
        vo_trans_sigma_frac=0.001,
        vo_trans_sigma_floor_m=1e-4,
        gnss_hz=5.0 if gnss else None,
        gnss_sigma_m=0.01,
    )
    T = syn.vo.T_rel.copy()
    T[:, :3, 3] *= scale  # the VO's translations short by 1 - scale
    return syn, dataclasses.replace(syn.vo, T_rel=T), cfg


def test_with_gnss_the_graph_finds_the_vo_scale_and_unbiases_the_slip():
    syn, vo, cfg = _short_vo_run(0.995, gnss=True)
    res = smooth(build_problem(syn.run, cfg, vo), cfg)
    lam, lam_std = res.stats["vo_scale"], res.stats["vo_scale_std"]
    assert lam == pytest.approx(1 / 0.995 - 1, abs=max(3 * lam_std, 2e-4))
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
