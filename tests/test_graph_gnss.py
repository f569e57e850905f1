"""The graph's GNSS inputs (issue 15): the receiver's covariance with an inflation and
floors, and the robust kernel against multipath jumps."""

from __future__ import annotations

import numpy as np

from furrow.config import FurrowConfig
from furrow.graph import smooth_run
from furrow.graph.builder import gnss_covariances
from furrow.graph.lie import interpolate_poses
from furrow.graph.synthetic import synthetic_run
from furrow.run import GnssData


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
