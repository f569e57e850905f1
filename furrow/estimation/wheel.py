"""Wheel front end: theoretical speed omega*r, its integral between keyframes, yaw rate.

The theoretical speed is the paper's V_t = omega * r (Eq. 22) with r the undeformed tyre
radius, averaged over all wheels (the vehicle-level extension of Eq. 22 for straight motion).
For logs without encoder rates but with the controller's odometry twist (nav_msgs/Odometry,
e.g. the Husky bag), its forward speed stands in for omega * r.

Everything here is vectorised numpy; no GTSAM.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from furrow.errors import DataError
from furrow.streams import Run, WheelData, WheelOdometry

__all__ = [
    "TheoreticalSpeed",
    "interval_integrals",
    "side_speeds_m_s",
    "theoretical_speed",
    "theoretical_speed_m_s",
    "yaw_rate_from_wheels_rad_s",
]


@dataclass(frozen=True)
class TheoreticalSpeed:
    """Theoretical forward speed V_t = omega * r of the vehicle, sampled at ``t_ns``.

    ``source`` is ``"encoders"`` (mean wheel rate times the radius) or ``"odometry"``
    (the controller's forward speed). ``yaw_rate_rad_s`` is the yaw rate the wheels imply
    (skid-steer kinematics or the controller's twist); it is poor on skid-steer vehicles and
    only used when the log has no gyro. ``samples`` says how the integrals read the samples
    (:func:`interval_integrals`).
    """

    t_ns: np.ndarray
    v_m_s: np.ndarray
    yaw_rate_rad_s: np.ndarray
    source: str
    samples: Literal["interval_mean", "instant"] = "interval_mean"
    v_side_m_s: np.ndarray | None = None
    """(N, 2) theoretical speed of the left and right sides (omega r); None: both are V_t."""

    def travel_m(self, t0_ns: np.ndarray, t1_ns: np.ndarray) -> np.ndarray:
        """Integral of V_t over each interval [t0, t1] in m (keyframe wheel travel)."""
        return interval_integrals(self.t_ns, self.v_m_s, t0_ns, t1_ns, self.samples)

    def sides_m_s(self) -> np.ndarray:
        """(N, 2) the left and right sides' omega r (the odometry twist has no sides: both
        are its forward speed)."""
        if self.v_side_m_s is not None:
            return self.v_side_m_s
        return np.repeat(self.v_m_s[:, None], 2, 1)

    def side_travel_m(self, t0_ns: np.ndarray, t1_ns: np.ndarray) -> np.ndarray:
        """(M, 2) integral of the left and right sides' omega r over each interval in m."""
        return interval_integrals(self.t_ns, self.sides_m_s(), t0_ns, t1_ns, self.samples)

    def yaw_change_rad(self, t0_ns: np.ndarray, t1_ns: np.ndarray) -> np.ndarray:
        """Integral of the wheel yaw rate over each interval in rad."""
        return interval_integrals(self.t_ns, self.yaw_rate_rad_s, t0_ns, t1_ns, self.samples)

    def at(self, t_ns: np.ndarray) -> np.ndarray:
        """V_t linearly interpolated at ``t_ns`` (held constant outside the samples), m/s."""
        return np.interp(np.asarray(t_ns, np.float64), self.t_ns.astype(np.float64), self.v_m_s)


def theoretical_speed_m_s(wheels: WheelData, radius_m: float) -> np.ndarray:
    """(N,) theoretical vehicle speed: the mean over all wheels of omega * r, in m/s."""
    return wheels.mean_omega_rad_s() * float(radius_m)


def side_speeds_m_s(wheels: WheelData, radius_m: float) -> np.ndarray:
    """(N, 2) theoretical speed of the left and right sides, omega * r in m/s."""
    return wheels.side_omega_rad_s() * float(radius_m)


def yaw_rate_from_wheels_rad_s(wheels: WheelData, radius_m: float, track_m: float) -> np.ndarray:
    """(N,) kinematic yaw rate (v_right - v_left) / B in rad/s.

    For a skid-steer vehicle this overestimates the true yaw rate (the tyres skid sideways in a
    turn); furrow uses it only for logs without a gyro, with a loose noise.
    """
    v = side_speeds_m_s(wheels, radius_m)
    return (v[:, 1] - v[:, 0]) / float(track_m)


def theoretical_speed(
    run: Run,
    radius_m: float,
    track_m: float,
    prefer: str = "encoders",
    samples: Literal["interval_mean", "instant"] = "interval_mean",
) -> TheoreticalSpeed:
    """The run's theoretical speed: encoders when the log has them, else the odometry twist.

    ``prefer`` = ``"encoders"`` or ``"odometry"`` chooses when the log has both;
    ``samples`` is ``sensors.wheel_rate_samples`` (see :func:`interval_integrals`).

    Raises:
        DataError: the run has neither wheel encoders nor wheel odometry.
    """
    wheels: WheelData | None = run.wheels
    odom: WheelOdometry | None = run.wheel_odom
    if wheels is not None and (odom is None or prefer == "encoders"):
        return TheoreticalSpeed(
            t_ns=wheels.t_ns,
            v_m_s=theoretical_speed_m_s(wheels, radius_m),
            yaw_rate_rad_s=yaw_rate_from_wheels_rad_s(wheels, radius_m, track_m),
            source="encoders",
            samples=samples,
            v_side_m_s=side_speeds_m_s(wheels, radius_m),
        )
    if odom is not None:
        return TheoreticalSpeed(
            t_ns=odom.t_ns,
            v_m_s=np.asarray(odom.v_forward_m_s, np.float64),
            yaw_rate_rad_s=np.asarray(odom.yaw_rate_rad_s, np.float64),
            source="odometry",
            samples=samples,
        )
    raise DataError(
        f"run {run.name!r}: no wheel encoders (wheels) and no wheel odometry (wheel_odom); "
        "the graph needs one of them (check sensors.topics.wheels / wheel_odom)"
    )


def interval_integrals(
    t_ns: np.ndarray,
    values: np.ndarray,
    t0_ns: np.ndarray,
    t1_ns: np.ndarray,
    samples: Literal["interval_mean", "instant"] = "instant",
) -> np.ndarray:
    """Integral of a sampled signal over each interval [t0_ns[i], t1_ns[i]] (unit * s).

    ``samples="instant"``: each sample is the signal at its stamp; the signal is taken as
    piecewise linear between samples (trapezoid rule), exact for piecewise-linear signals.
    ``samples="interval_mean"``: each sample is the signal's mean over the period that ends at
    its stamp (a rate from count differences, as wheel encoders and ROS wheel controllers
    report it), so the signal is held at y[i] over (t[i-1], t[i]]; the integral between two
    stamps is then exact (the counted angle). Reading such samples as instants delays the
    integral by half a sample period: under acceleration the wheel travel of a keyframe step
    comes out short by dt/2 times the change of speed, which reads as slip.

    The first sample's value extends before it and the last one's after it. ``values`` may be
    (N,) or (N, D); the result is (M,) or (M, D). Cost O(N + M).
    """
    t = np.asarray(t_ns, np.int64)
    y = np.asarray(values, np.float64)
    a = np.asarray(t0_ns, np.int64)
    b = np.asarray(t1_ns, np.int64)
    if y.shape[0] != t.size:
        raise DataError(f"interval_integrals: {y.shape[0]} values for {t.size} timestamps")
    if samples not in ("instant", "interval_mean"):
        raise DataError(f"interval_integrals: samples={samples!r} (instant or interval_mean)")
    ts = (t - t[0]).astype(np.float64) * 1e-9
    y2 = y.reshape(t.size, -1)
    cum = np.zeros_like(y2)
    held = samples == "interval_mean"
    if t.size > 1:
        seg = y2[1:] if held else 0.5 * (y2[1:] + y2[:-1])
        cum[1:] = np.cumsum(seg * np.diff(ts)[:, None], axis=0)

    def cumulative(q_ns: np.ndarray) -> np.ndarray:
        q = (q_ns - t[0]).astype(np.float64) * 1e-9
        if ts.size == 1:
            return q[:, None] * y2[0]
        i = np.clip(np.searchsorted(ts, q, side="right") - 1, 0, ts.size - 2)
        tau = (q - ts[i])[:, None]
        if held:
            out = cum[i] + y2[i + 1] * tau
        else:
            slope = (y2[i + 1] - y2[i]) / (ts[i + 1] - ts[i])[:, None]
            out = cum[i] + y2[i] * tau + 0.5 * slope * tau**2
        # constant extrapolation outside the samples
        before = q < 0.0
        out[before] = q[before, None] * y2[0]
        after = q > ts[-1]
        out[after] = cum[-1] + (q[after, None] - ts[-1]) * y2[-1]
        return out

    res = cumulative(b) - cumulative(a)
    return res.reshape((a.size,) + y.shape[1:])
