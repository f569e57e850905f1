"""Wheel front end: theoretical speed omega*r, interval integrals, wheel yaw rate."""

from __future__ import annotations

import numpy as np
import pytest

from furrow.errors import DataError
from furrow.estimation.wheel import (
    interval_integrals,
    side_speeds_m_s,
    theoretical_speed,
    theoretical_speed_m_s,
    yaw_rate_from_wheels_rad_s,
)
from furrow.streams import ImuData, Run, WheelData, WheelOdometry


def _ns(t_s):
    return (np.asarray(t_s) * 1e9).round().astype(np.int64)


def test_theoretical_speed_is_mean_omega_times_radius():
    om = np.array([[2.0, 2.0, 4.0, 4.0], [1.0, 3.0, 1.0, 3.0]])
    w = WheelData(_ns([0.0, 0.1]), om)
    np.testing.assert_allclose(theoretical_speed_m_s(w, 0.165), [3.0 * 0.165, 2.0 * 0.165])
    np.testing.assert_allclose(side_speeds_m_s(w, 0.165)[0], [2.0 * 0.165, 4.0 * 0.165])
    # per-side logs (N, 2): left, right
    w2 = WheelData(_ns([0.0, 0.1]), np.array([[2.0, 4.0], [1.0, 1.0]]))
    np.testing.assert_allclose(theoretical_speed_m_s(w2, 0.2), [0.6, 0.2])
    np.testing.assert_allclose(yaw_rate_from_wheels_rad_s(w2, 0.2, 0.5), [0.8, 0.0])


def test_interval_integrals_exact_for_piecewise_linear_signals():
    t = np.linspace(0.0, 10.0, 101)
    v = 0.5 + 0.1 * t  # linear: integral is exact with the trapezoid rule
    a = _ns([0.0, 1.234, 5.0, 9.99])
    b = _ns([1.0, 3.5, 5.0, 10.0])
    got = interval_integrals(_ns(t), v, a, b)

    def prim(x):
        return 0.5 * x + 0.05 * x**2

    want = prim(b / 1e9) - prim(a / 1e9)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    # constant extrapolation outside the samples, multi-column signals
    got2 = interval_integrals(_ns(t), np.column_stack([v, 2 * v]), _ns([-1.0]), _ns([0.0]))
    np.testing.assert_allclose(got2, [[0.5, 1.0]])
    with pytest.raises(DataError, match="values for"):
        interval_integrals(_ns(t), v[:-1], a, b)


def test_theoretical_speed_source_encoders_or_odometry():
    t = _ns(np.arange(0.0, 2.0, 0.1))
    om = np.full((t.size, 4), 3.0)
    imu = ImuData(t, np.zeros((t.size, 3)), np.tile([0, 0, 9.8], (t.size, 1)))
    odom = WheelOdometry(t, np.full(t.size, 0.4), np.full(t.size, 0.1))
    run = Run("r", wheels=WheelData(t, om), wheel_odom=odom, imu=imu)
    s = theoretical_speed(run, 0.165, 0.54)
    assert s.source == "encoders"
    np.testing.assert_allclose(s.v_m_s, 0.495)
    s2 = theoretical_speed(run, 0.165, 0.54, prefer="odometry")
    assert s2.source == "odometry"
    np.testing.assert_allclose(s2.travel_m(_ns([0.0]), _ns([1.0])), [0.4])
    np.testing.assert_allclose(s2.yaw_change_rad(_ns([0.0]), _ns([1.0])), [0.1])
    only_odom = Run("o", wheel_odom=odom)
    assert theoretical_speed(only_odom, 0.165, 0.54).source == "odometry"
    with pytest.raises(DataError, match="no wheel encoders"):
        theoretical_speed(Run("i", imu=imu), 0.165, 0.54)


def test_interval_mean_samples_integrate_to_the_counted_angle_under_acceleration():
    # an encoder that reports count differences over its 20 Hz period, stamped at the end
    # (furrow.sim's model and the usual firmware/ROS controller convention), while the
    # vehicle accelerates from rest at 0.5 m/s^2
    dt = 0.05
    stamps = np.arange(1, 41) * dt

    def travel(t):
        return 0.25 * np.asarray(t) ** 2  # x = a t^2 / 2

    rates = np.diff(travel(np.concatenate([[0.0], stamps]))) / dt
    a, b = _ns([0.05, 0.5, 1.0]), _ns([0.5, 1.0, 2.0])
    want = travel(b / 1e9) - travel(a / 1e9)
    held = interval_integrals(_ns(stamps), rates, a, b, samples="interval_mean")
    np.testing.assert_allclose(held, want, rtol=1e-12)
    # read as instants, each step is short by dt / 2 times its change of speed (0.0125 m
    # over [0.5, 1.0] s: 5 % of a 0.19 m step, which the graph would read as 5 % slip)
    inst = interval_integrals(_ns(stamps), rates, a, b, samples="instant")
    np.testing.assert_allclose(want - inst, 0.5 * dt * 0.5 * (b - a) / 1e9, rtol=1e-9)
    # between stamps the held integral is linear in time
    mid = interval_integrals(_ns(stamps), rates, _ns([0.5]), _ns([0.525]), "interval_mean")
    np.testing.assert_allclose(mid, [rates[10] * 0.025])
    with pytest.raises(DataError, match="samples="):
        interval_integrals(_ns(stamps), rates, a, b, samples="centre")


def test_theoretical_speed_reads_samples_as_configured():
    t = _ns(np.arange(1, 21) * 0.1)
    om = np.repeat(np.arange(1.0, 21.0)[:, None], 4, axis=1)
    run = Run("r", wheels=WheelData(t, om))
    held = theoretical_speed(run, 0.2, 0.5)
    assert held.samples == "interval_mean"
    # over (0.1, 0.2] s the held rate is the second sample's, 2 rad/s * 0.2 m
    np.testing.assert_allclose(held.travel_m(_ns([0.1]), _ns([0.2])), [0.04])
    inst = theoretical_speed(run, 0.2, 0.5, samples="instant")
    np.testing.assert_allclose(inst.travel_m(_ns([0.1]), _ns([0.2])), [0.03])
