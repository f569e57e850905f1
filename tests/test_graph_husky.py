"""The graph on the real Husky bag: every other GNSS fix in the graph, the rest held out."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from furrow.config import FurrowConfig
from furrow.graph import smooth_run
from furrow.graph.lie import interpolate_poses
from furrow.graph.metrics import holdout_position_ate
from furrow.io import read_run
from furrow.streams import GnssData


@pytest.mark.slow
def test_husky_gnss_holdout_fused_beats_wheel_odometry(data_root):
    cfg = FurrowConfig()
    cfg.sensors.imu_rpy_deg = (90.0, 0.0, -90.0)  # the bag's IMU is mounted y-up
    cfg.graph.gnss_vertical_sigma_min_m = 50.0  # its GNSS altitude wanders by ~40 m
    run = read_run(data_root / "rosbags/husky_outdoor_ros1.bag", cfg)
    g = run.gnss
    used = np.arange(len(g)) % 2 == 0
    g_in = GnssData(g.t_ns[used], g.position_enu_m[used], g.cov_3x3[used], g.origin_lla)
    res = smooth_run(run, cfg, vo=None, gnss=g_in)
    assert res.stats["converged"]
    assert res.stats["gnss_factors"] == used.sum()
    assert res.stats["wheel_source"] == "odometry" and res.stats["attitude_source"] == "orientation"
    t_out, p_out = g.t_ns[~used], g.position_enu_m[~used]
    ate_fused = holdout_position_ate(res.t_ns, res.T_world_body, t_out, p_out, dims=2)
    ate_wheel = holdout_position_ate(res.t_ns, res.wheel_only, t_out, p_out, dims=2)
    odo = run.wheel_odom
    T_odo = np.tile(np.eye(4), (len(odo), 1, 1))
    T_odo[:, :3, 3] = odo.position_xyz_m
    T_odo[:, :3, :3] = Rotation.from_quat(odo.quat_wxyz, scalar_first=True).as_matrix()
    ate_odo = holdout_position_ate(
        res.t_ns, interpolate_poses(odo.t_ns, T_odo, res.t_ns), t_out, p_out, dims=2
    )
    # measured 1.32 m against 3.14 m (wheel + gyro) and 6.33 m (controller odometry)
    assert ate_fused <= 0.5 * ate_wheel
    assert ate_fused <= 0.3 * ate_odo
    # the held-out fixes are themselves ~1.24 m noisy: the fused track cannot beat that much
    assert ate_fused > 0.8
    # travel reduction of the run: a few percent, with a statistical sigma well below it;
    # uncalibrated, the total sigma carries the rolling-radius prior (2 %)
    assert 0.0 < res.travel_reduction < 0.1
    assert 0.0 < res.travel_reduction_std_stat < 0.01
    assert res.travel_reduction_std >= 0.005 and not res.calibrated
    assert res.travel_reduction_std_sys == pytest.approx(0.02, rel=0.1)
    assert np.all(np.isfinite(res.slip_std))
