"""The graph's GNSS inputs (issue 15): the receiver's covariance with an inflation and
floors, and the robust kernel against multipath jumps."""

from __future__ import annotations

import numpy as np
import pytest

from furrow.config import FurrowConfig
from furrow.errors import ConfigError
from furrow.graph import smooth_run
from furrow.graph.builder import gnss_covariances
from furrow.graph.lie import interpolate_poses
from furrow.graph.synthetic import synthetic_run
from furrow.streams import GnssData


def test_gnss_covariances_inflation_and_floors():
    gc = FurrowConfig().graph
    cov = np.array([np.diag([0.25, 1.0, 4.0]), np.diag([4.0, 4.0, 9.0])])
    cov[0, 0, 2] = cov[0, 2, 0] = 0.1
    np.testing.assert_array_equal(gnss_covariances(cov, gc), cov)  # defaults: as reported
    gc = gc.model_copy(
        update={
            "gnss_covariance_inflation": 4.0,
            "gnss_horizontal_sigma_min_m": 1.5,
            "gnss_vertical_sigma_min_m": 50.0,
        }
    )
    out = gnss_covariances(cov, gc)
    np.testing.assert_allclose(np.sqrt(out[0, [0, 1], [0, 1]]), [1.5, 2.0])  # floor, inflated
    np.testing.assert_allclose(np.sqrt(out[1, [0, 1], [0, 1]]), [4.0, 4.0])
    np.testing.assert_allclose(out[:, 2, 2], 2500.0)
    assert out[0, 0, 2] == 0.0 and out[0, 2, 0] == 0.0


def _with_jump(kernel: str, jump_m: float):
    syn = synthetic_run(60.0, seed=3, terrain="constant", gnss_hz=2.0, gnss_sigma_m=0.3)
    g = syn.run.gnss
    t = (g.t_ns - g.t_ns[0]) * 1e-9
    inside = (t > 30.0) & (t < 34.0)  # a 4-s multipath jump
    p = g.position_enu_m.copy()
    p[inside, 0] += jump_m
    cfg = FurrowConfig()
    cfg.graph.robust_kernel = kernel
    cfg.graph.covariances = "none"
    res = smooth_run(syn.run, cfg, vo=syn.vo, gnss=GnssData(g.t_ns, p, g.cov_3x3, g.origin_lla))
    truth = interpolate_poses(syn.t_ns, syn.T_world_body, g.t_ns[inside])[:, :3, 3]
    fused = interpolate_poses(res.t_ns, res.T_world_body, g.t_ns[inside])[:, :3, 3]
    return float(np.abs(fused - truth)[:, 0].max()), int(inside.sum())


def test_a_gnss_jump_is_down_weighted_by_the_robust_kernel():
    robust, n = _with_jump("huber", 15.0)
    plain, _ = _with_jump("none", 15.0)
    assert n >= 7
    assert plain > 3 * robust  # the kernel takes most of the jump out
    assert robust < 0.5  # 15 m of jump, under half a metre of it in the trajectory


def _nees(res, syn) -> float:
    p_true = interpolate_poses(syn.t_ns, syn.T_world_body, res.t_ns)[:, :3, 3]
    e = res.position_xyz_m - p_true
    R = res.T_world_body[:, :3, :3]
    S = R @ res.pose_cov_6x6[:, 3:, 3:] @ R.transpose(0, 2, 1)
    return float(np.einsum("ni,ni->n", e, np.linalg.solve(S, e[..., None])[..., 0]).mean())


def _offset_run(bias: str, offset_m: np.ndarray):
    syn = synthetic_run(60.0, seed=6, terrain="constant", gnss_hz=2.0, gnss_sigma_m=0.3)
    g = syn.run.gnss
    cfg = FurrowConfig()
    cfg.graph.gnss_bias = bias
    gnss = GnssData(g.t_ns, g.position_enu_m + offset_m, g.cov_3x3, g.origin_lla)
    return syn, smooth_run(syn.run, cfg, vo=syn.vo, gnss=gnss)


def test_a_constant_gnss_offset_is_absorbed_by_the_bias_state():
    offset = np.array([3.0, -2.0, 4.0])
    syn, white = _offset_run("off", offset)
    _, biased = _offset_run("consumer", offset)
    # white fixes: the offset is in the trajectory with 0.3 m sigmas, NEES in the hundreds
    assert _nees(white, syn) > 50
    # the bias state carries it: the position sigma holds the receiver's slow error (1.5 m
    # horizontal, 3.75 m vertical), so NEES is the offset's own distance under that prior
    expected = float(np.sum((offset / np.array([1.5, 1.5, 3.75])) ** 2))
    assert 0.5 * expected < _nees(biased, syn) < 1.5 * expected
    assert biased.stats["gnss_bias_rms_h_m"] < 3.6  # the bias is where the offset went
    # the relative motion and the slip are the same as without the offset
    _, clean = _offset_run("consumer", np.zeros(3))
    np.testing.assert_allclose(biased.slip, clean.slip, atol=2e-3)
    assert abs(biased.travel_reduction - clean.travel_reduction) < 1e-3


def test_bias_state_down_weights_a_jump_and_needs_the_batch_smoother():
    syn = synthetic_run(60.0, seed=3, terrain="constant", gnss_hz=2.0, gnss_sigma_m=0.3)
    g = syn.run.gnss
    t = (g.t_ns - g.t_ns[0]) * 1e-9
    inside = (t > 30.0) & (t < 34.0)
    p = g.position_enu_m.copy()
    p[inside, 0] += 15.0
    cfg = FurrowConfig()
    cfg.graph.gnss_bias = "consumer"
    cfg.graph.covariances = "none"
    gnss = GnssData(g.t_ns, p, g.cov_3x3, g.origin_lla)
    res = smooth_run(syn.run, cfg, vo=syn.vo, gnss=gnss)
    truth = interpolate_poses(syn.t_ns, syn.T_world_body, g.t_ns[inside])[:, :3, 3]
    fused = interpolate_poses(res.t_ns, res.T_world_body, g.t_ns[inside])[:, :3, 3]
    assert np.abs(fused - truth)[:, 0].max() < 0.5
    cfg.graph.smoother = "fixed_lag"
    with pytest.raises(ConfigError, match="graph.gnss_bias"):
        smooth_run(syn.run, cfg, vo=syn.vo, gnss=gnss)
    # the default, auto, keeps the fixed-lag smoother usable: white fixes, and it says so
    cfg.graph.gnss_bias = "auto"
    res = smooth_run(syn.run, cfg, vo=syn.vo, gnss=gnss)
    rec = res.stats["gnss_receiver"]
    assert rec["class"] == "sbas" and rec["bias_model"] == "off"  # 0.3 m per axis, no status
    assert "fixed-lag smoother carries no GNSS bias" in rec["note"]
    assert "gnss_bias_rms_h_m" not in res.stats


def test_gnss_bias_block_jacobians_match_numerical_derivatives():
    import gtsam

    from furrow.graph.gnssbias import GnssBiasBlock, gnss_bias_key
    from furrow.graph.keys import pose_key

    rng = np.random.default_rng(0)
    n = 4
    kf = np.arange(n)
    t_ns = (kf * 4e8).astype(np.int64)
    A = rng.standard_normal((n, 3, 3))
    cov = A @ np.swapaxes(A, 1, 2) + np.eye(3)
    arm = np.array([0.2, -0.1, 0.5])
    block = GnssBiasBlock(
        kf, rng.standard_normal((n, 3)), cov, arm, t_ns, np.array([1.5, 1.5, 3.0]), 180.0, "none"
    )
    v = gtsam.Values()
    for k in kf:
        v.insert(pose_key(k), gtsam.Pose3.Expmap(rng.standard_normal(6)))
        v.insert(gnss_bias_key(k), rng.standard_normal(3))
    _, (A_pose, A_bias, rhs, _, _) = block.evaluate(v, kf)

    def whitened(values, j):
        T = values.atPose3(pose_key(j)).matrix()
        r = T[:3, 3] + T[:3, :3] @ arm + values.atVector(gnss_bias_key(j)) - block.z[j]
        return block.W[j] @ r

    h = 1e-6
    for j in range(n):
        np.testing.assert_allclose(-rhs[j], whitened(v, j), atol=1e-9)
        num = np.zeros((3, 6))
        for i in range(6):
            d = np.zeros(6)
            d[i] = h
            vp = gtsam.Values(v)
            vp.update(pose_key(j), v.atPose3(pose_key(j)).retract(d))
            num[:, i] = (whitened(vp, j) - whitened(v, j)) / h
        np.testing.assert_allclose(A_pose[j], num, atol=1e-5)
        np.testing.assert_allclose(A_bias[j], block.W[j], atol=1e-12)
