"""The attitude factors' roll/pitch sigma from the log: sensor_msgs/Imu orientation_covariance
read from a bag (valid, absent = -1, zero = unknown), the sigma chosen from it
(graph.attitude_sigma_deg auto) and the note that says where it came from."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from test_rosbag_errors import IMU, T0_NS, Msgs, write_bag

from furrow.config import FurrowConfig, config_from_dict
from furrow.errors import DataError
from furrow.graph import build_problem
from furrow.graph.imu import attitude_sigma, orientation_sigma_from_log
from furrow.graph.lie import exp_so3
from furrow.graph.synthetic import synthetic_run
from furrow.io import read_run
from furrow.streams import ImuData


def _imu_bag(tmp_path, oc0: np.ndarray, oc_rest: np.ndarray | None = None, n: int = 20):
    """A bag of n Imu messages with a level orientation and orientation_covariance oc0
    (oc_rest from the second message on, when given)."""
    m = Msgs()
    q = m.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    msgs = []
    for i in range(n):
        t = T0_NS + i * 10_000_000
        msg = m.imu(t, seq=i)
        msg.orientation = q
        oc = oc0 if i == 0 or oc_rest is None else oc_rest
        msg.orientation_covariance = np.asarray(oc, np.float64)
        msgs.append(("/imu/data", IMU, t, msg))
    path = tmp_path / f"imu{len(list(tmp_path.glob('*.bag')))}.bag"
    return read_run(write_bag(path, msgs)).imu


def _diag9(*d: float) -> np.ndarray:
    return np.diag(d).reshape(9)


def test_a_valid_orientation_covariance_is_read_and_sets_the_sigma(tmp_path):
    s = math.radians(0.3)
    imu = _imu_bag(tmp_path, _diag9(s * s, s * s, 0.01))
    assert imu.quat_wxyz is not None and imu.orientation_cov.shape == (20, 3, 3)
    np.testing.assert_allclose(imu.orientation_cov[5], np.diag([s * s, s * s, 0.01]))
    a = attitude_sigma("auto", 1.0, imu, np.eye(3))
    assert a.source == "log"
    assert a.sigma_deg == pytest.approx(0.3, rel=1e-9)
    assert "0.30 deg" in a.note and "orientation_covariance" in a.note


def test_no_orientation_minus_one_and_unknown_zero_fall_back_to_the_default(tmp_path):
    no_orient = np.zeros(9)
    no_orient[0] = -1.0
    imu = _imu_bag(tmp_path, no_orient, no_orient)
    assert imu.quat_wxyz is None and imu.orientation_cov is None
    a = attitude_sigma("auto", 1.0, imu, np.eye(3))
    assert (a.source, a.sigma_deg) == ("default", 1.0)
    assert "no orientation" in a.note

    imu = _imu_bag(tmp_path, np.zeros(9), np.zeros(9))  # ROS: all zeros = unknown
    assert imu.quat_wxyz is not None and imu.orientation_cov is None
    a = attitude_sigma("auto", 0.7, imu, np.eye(3))
    assert (a.source, a.sigma_deg) == ("default", 0.7)
    assert "no orientation covariance" in a.note


def test_a_covariance_in_only_some_samples_is_not_used(tmp_path, caplog):
    s2 = math.radians(0.2) ** 2
    imu = _imu_bag(tmp_path, np.zeros(9), _diag9(s2, s2, s2))
    assert imu.quat_wxyz is not None and imu.orientation_cov is None
    assert "orientation covariance in only 19 of 20" in caplog.text


def test_a_set_sigma_wins_over_the_log():
    s2 = math.radians(0.2) ** 2
    t = np.arange(5, dtype=np.int64) * 10_000_000
    q = np.tile([1.0, 0.0, 0.0, 0.0], (5, 1))
    imu = ImuData(
        t, np.zeros((5, 3)), np.tile([0, 0, 9.8], (5, 1)), q, np.tile(np.eye(3) * s2, (5, 1, 1))
    )
    a = attitude_sigma(0.5, 1.0, imu, np.eye(3))
    assert (a.source, a.sigma_deg) == ("set", 0.5)


def test_the_sigma_is_the_body_frames_roll_and_pitch():
    """A mount that turns the IMU's z axis onto the body's x: the IMU's z variance is the
    body's roll variance; the median over the samples."""
    n = 7
    t = np.arange(n, dtype=np.int64) * 10_000_000
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    R_body_imu = exp_so3(np.array([0.0, math.pi / 2, 0.0]))  # body x = IMU z
    c = np.diag([1e-6, 4e-6, 9e-6])  # IMU x, y, z; body roll 9e-6, pitch 4e-6
    cov = np.tile(c, (n, 1, 1))
    cov[0] *= 100.0  # one outlier: the median ignores it
    imu = ImuData(t, np.zeros((n, 3)), np.tile([0, 0, 9.8], (n, 1)), q, cov)
    got = orientation_sigma_from_log(imu, R_body_imu)
    assert got == pytest.approx(math.sqrt(0.5 * (9e-6 + 4e-6)), rel=1e-9)


def test_imu_data_checks_the_covariance():
    t = np.arange(3, dtype=np.int64)
    g, a = np.zeros((3, 3)), np.tile([0, 0, 9.8], (3, 1))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    with pytest.raises(DataError, match="without an orientation"):
        ImuData(t, g, a, None, np.tile(np.eye(3), (3, 1, 1)))
    with pytest.raises(DataError, match="negative variance"):
        ImuData(t, g, a, q, np.tile(-np.eye(3), (3, 1, 1)))
    with pytest.raises(DataError, match="shape"):
        ImuData(t, g, a, q, np.eye(3))


def test_the_graph_uses_the_logs_sigma_and_says_so():
    syn = synthetic_run(20.0, seed=2, with_orientation=True)
    imu = syn.run.imu
    s = math.radians(0.25)
    cov = np.tile(np.diag([s * s, s * s, 1e-4]), (len(imu), 1, 1))
    with_cov = ImuData(imu.t_ns, imu.gyro_rad_s, imu.accel_m_s2, imu.quat_wxyz, cov)
    run = dataclasses.replace(syn.run, imu=with_cov)
    p = build_problem(run, FurrowConfig(), syn.vo)
    assert p.info["attitude_sigma"]["source"] == "log"
    assert p.info["attitude_sigma"]["sigma_deg"] == pytest.approx(0.25)
    np.testing.assert_allclose(p.attitude.sigma_rad, s)
    # without the covariance: the stated default; a number in the config: that number
    p0 = build_problem(syn.run, FurrowConfig(), syn.vo)
    assert p0.info["attitude_sigma"]["source"] == "default"
    np.testing.assert_allclose(p0.attitude.sigma_rad, math.radians(1.0))
    cfg = config_from_dict({"graph": {"attitude_sigma_deg": 0.4}})
    p1 = build_problem(run, cfg, syn.vo)
    assert p1.info["attitude_sigma"]["source"] == "set"
    np.testing.assert_allclose(p1.attitude.sigma_rad, math.radians(0.4))


def test_the_simulator_reports_its_imu_spec_and_the_bag_keeps_it(tmp_path):
    from furrow.io.bagwriter import write_run
    from furrow.sim.simulate import build_run

    sim = build_run("mixed", seed=1, duration_s=2.0, images=False)
    imu = sim.run.imu
    R = sim.config.sensors.R_body_imu()  # the simulator's own IMU mount
    rp = math.radians(sim.route.settings.orientation_roll_pitch_std_deg)
    assert orientation_sigma_from_log(imu, R) == pytest.approx(rp, rel=1e-9)
    back = read_run(write_run(sim.run, tmp_path / "run.mcap", config=sim.config), sim.config)
    np.testing.assert_allclose(back.imu.orientation_cov, imu.orientation_cov, rtol=1e-12)
    assert attitude_sigma("auto", 1.0, back.imu, R).source == "log"
