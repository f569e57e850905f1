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


@pytest.mark.slow
@pytest.mark.parametrize("gnss_bias", ["off", "auto"])
def test_husky_gnss_holdout_fused_beats_wheel_odometry(data_root, gnss_bias):
    """With white fixes (off) the fused track against the held-out fixes; with the default
    (auto: the receiver's class, consumer here) what needs no truth. An ATE against held-out
    fixes of the same receiver shares their slow error, so it favours the white model
    (../shared/PITFALLS.md): the bias model is not judged by it."""
    cfg = FurrowConfig()
    cfg.sensors.imu_rpy_deg = (90.0, 0.0, -90.0)  # the bag's IMU is mounted y-up
    cfg.graph.gnss_vertical_sigma_min_m = 50.0  # its GNSS altitude wanders by ~40 m
    cfg.graph.gnss_bias = gnss_bias
    run = read_run(data_root / "rosbags/husky_outdoor_ros1.bag", cfg)
    g = run.gnss
    used = np.arange(len(g)) % 2 == 0
    res = smooth_run(run, cfg, vo=None, gnss=g.subset(used))
    assert res.stats["converged"]
    assert res.stats["gnss_factors"] == used.sum()
    assert res.stats["wheel_source"] == "odometry" and res.stats["attitude_source"] == "orientation"
    # SBAS_FIX on every fix, but a reported 1.13 m horizontal sigma: a consumer receiver's
    assert res.stats["gnss_receiver"]["class"] == "consumer"
    assert res.stats["gnss_receiver"]["bias_model"] == ("off" if gnss_bias == "off" else "consumer")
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
    print(f"gnss_bias {gnss_bias}: held-out ATE fused {ate_fused:.2f} m, wheel {ate_wheel:.2f} m")
    print(f"travel reduction {res.travel_reduction:.4f} +- {res.travel_reduction_std_stat:.4f}")
    if gnss_bias == "off":
        # measured 1.32 m against 3.14 m (wheel + gyro) and 6.33 m (controller odometry)
        assert ate_fused <= 0.5 * ate_wheel
        assert ate_fused <= 0.3 * ate_odo
        # the held-out fixes are themselves ~1.24 m noisy: the fused track cannot beat that
        assert ate_fused > 0.8
    # travel reduction of the run: a few percent, with a statistical sigma well below it;
    # uncalibrated, the total sigma carries the rolling-radius prior (2 %)
    assert 0.0 < res.travel_reduction < 0.1
    assert 0.0 < res.travel_reduction_std_stat < 0.01
    assert res.travel_reduction_std >= 0.005 and not res.calibrated
    assert res.travel_reduction_std_sys == pytest.approx(0.02, rel=0.1)
    assert np.all(np.isfinite(res.slip_std))
