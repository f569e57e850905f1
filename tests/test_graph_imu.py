"""IMU integration for the graph: gyro relative rotations, roll/pitch at keyframes."""

from __future__ import annotations

import numpy as np
import pytest

from furrow.config import FurrowConfig
from furrow.graph import build_problem, smooth_run
from furrow.graph.imu import attitude_at_keyframes, decorrelated_keyframes, integrate_gyro
from furrow.graph.lie import exp_so3, log_so3, rpy_from_matrix
from furrow.graph.synthetic import synthetic_run
from furrow.streams import ImuData


def test_integrate_gyro_constant_rate_and_piecewise():
    t = (np.arange(0, 201) * 5e6).astype(np.int64)  # 200 Hz for 1 s
    w = np.tile([0.1, -0.2, 0.3], (t.size, 1))
    tk = np.array([0, 123_456_789, 1_000_000_000], np.int64)
    R = integrate_gyro(t, w, tk)
    dt = np.diff(tk) * 1e-9
    np.testing.assert_allclose(R, exp_so3(w[:2] * dt[:, None]), atol=1e-12)
    # a rate ramp about z: the yaw change is the integral of the rate (trapezoid-exact)
    wz = np.column_stack([np.zeros(t.size), np.zeros(t.size), np.linspace(0, 1, t.size)])
    R2 = integrate_gyro(t, wz, np.array([0, 1_000_000_000], np.int64))
    assert log_so3(R2)[0, 2] == pytest.approx(0.5, abs=1e-9)


def test_attitude_from_orientation_and_from_accelerometer():
    syn = synthetic_run(60.0, seed=3, with_orientation=True)
    cfg = FurrowConfig()
    truth = rpy_from_matrix(syn.T_world_body[:, :3, :3])[:, :2]
    imu = syn.run.imu
    att = attitude_at_keyframes(imu, cfg.sensors.R_body_imu(), syn.t_ns, 0.01, 0.02)
    assert att.source == "orientation"
    assert np.sqrt(np.mean((att.roll_pitch() - truth) ** 2)) < 0.01
    no_q = ImuData(imu.t_ns, imu.gyro_rad_s, imu.accel_m_s2)
    wheels = syn.run.wheels
    v = wheels.mean_omega_rad_s() * cfg.vehicle.wheel_radius_m
    acc = attitude_at_keyframes(
        no_q, cfg.sensors.R_body_imu(), syn.t_ns, 0.01, 0.02, 1.0, wheels.t_ns, v
    )
    assert acc.source == "accelerometer"
    moving = syn.t_ns > 4e9
    err = np.abs(acc.roll_pitch() - truth)[moving]
    assert np.sqrt(np.mean(err**2)) < 0.02
    # the noise model covers the error (it grows with the dynamics)
    assert np.mean(np.all(err <= 3 * acc.sigma_rad[moving, None], axis=1)) > 0.9
    assert np.all(acc.sigma_rad >= 0.02)


def test_graph_without_imu_orientation_and_without_gyro():
    syn = synthetic_run(60.0, seed=8, with_orientation=False)
    cfg = FurrowConfig()
    res = smooth_run(syn.run, cfg, syn.vo)
    assert res.stats["attitude_source"] == "accelerometer"
    truth = rpy_from_matrix(syn.T_world_body[:, :3, :3])
    assert np.sqrt(np.mean((res.rpy_rad[:, :2] - truth[:, :2]) ** 2)) < 0.01
    # no IMU at all: yaw from the wheels, the graph still solves with VO
    from furrow.streams import Run

    run = Run("no-imu", wheels=syn.run.wheels, ground_truth=syn.run.ground_truth)
    p = build_problem(run, cfg, syn.vo)
    assert p.info["rotation_source"].startswith("wheel yaw") and p.attitude is None
    res2 = smooth_run(run, cfg, syn.vo)
    assert np.sqrt(np.mean((res2.slip - syn.slip_true) ** 2)) < 0.03


def test_robust_slip_random_walk_option_runs():
    syn = synthetic_run(60.0, seed=9, terrain="high_slip")
    cfg = FurrowConfig()
    cfg.graph.slip_random_walk_kernel = "cauchy"
    cfg.graph.slip_random_walk_sigma_per_sqrt_m = 0.005
    res = smooth_run(syn.run, cfg, syn.vo)
    assert np.sqrt(np.mean((res.slip - syn.slip_true) ** 2)) < 0.03
    assert np.all(np.isfinite(res.slip_std))


def test_attitude_factors_one_per_two_correlation_times():
    t = (np.arange(0, 850) * (1e9 / 8.5)).astype(np.int64)  # 100 s of keyframes at 8.5 Hz
    sigma = np.full(t.size, 0.01)
    sigma[200] = 0.005  # the least disturbed keyframe of its window wins
    k = decorrelated_keyframes(t, sigma, 10.0)
    # one per 20 s window: errors 2 tau apart correlate by exp(-2) = 0.14
    assert k.size == 5 and 200 in k and k[0] == 0
    assert np.all(np.diff(t[k]) * 1e-9 > 10.0)
    np.testing.assert_array_equal(decorrelated_keyframes(t, sigma, 0.0), np.arange(t.size))
    # in the graph: one attitude factor per window
    syn = synthetic_run(60.0, seed=3, with_orientation=True)
    cfg = FurrowConfig()
    cfg.graph.attitude_correlation_s = 5.0
    p = build_problem(syn.run, cfg)
    assert int(np.sum(p.kinds == "attitude")) == 6
