"""Simulated sensors: wheel encoders and motor currents, IMU with orientation, GNSS, camera.

Rates and noise come from :class:`furrow.sim.settings.SimSettings`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from furrow.config import VehicleConfig
from furrow.sim.settings import SimSettings
from furrow.sim.vehicle import VehicleMotion, ou_along, rotation_rpy
from furrow.streams import NAVSAT_STATUS, GnssData, ImuData, StereoCalibration, WheelData

__all__ = [
    "drivetrain_loss_current",
    "GnssError",
    "gnss_error",
    "gnss_fixes",
    "imu_samples",
    "stereo_calibration",
    "wheel_samples",
]


def stereo_calibration(width: int, height: int, baseline_m: float = 0.24) -> StereoCalibration:
    """The Bumblebee XB3 (wide baseline 0.24 m, 3.8 mm lens, 3.75 um pixels: fx = 1013 px at
    1280 x 960, 66 deg horizontal field of view) scaled to ``width``; square pixels, principal
    point at the image centre (pixel-centre convention: pixel u spans [u - 0.5, u + 0.5])."""
    f = 3.8e-3 / 3.75e-6 * width / 1280.0
    return StereoCalibration(
        fx=f,
        fy=f,
        cx=(width - 1) / 2.0,
        cy=(height - 1) / 2.0,
        baseline_m=baseline_m,
        width=int(width),
        height=int(height),
    )


def imu_samples(
    motion: VehicleMotion,
    t0_ns: int,
    R_body_imu: np.ndarray,
    s: SimSettings,
    rng: np.random.Generator,
) -> ImuData:
    """IMU at the body origin, one sample per motion sample: gyro and accelerometer (gravity
    included) in the IMU frame with turn-on bias and white noise, and the orientation an
    Xsens-like filter reports (true attitude with slowly varying roll/pitch/yaw errors)."""
    n = motion.t_s.size
    dt = float(motion.t_s[1] - motion.t_s[0])
    sq = math.sqrt(s.imu_rate_hz / 2)
    gyro_sd = math.radians(s.gyro_noise_density_dps_rthz) * sq
    gyro_bias = rng.standard_normal(3) * math.radians(s.gyro_bias_std_dps)
    accel_bias = rng.standard_normal(3) * s.accel_bias_std_m_s2
    R_ib = R_body_imu.T
    gyro = motion.omega_body_rad_s @ R_ib.T + gyro_bias + rng.standard_normal((n, 3)) * gyro_sd
    accel = (
        motion.specific_force_m_s2 @ R_ib.T
        + accel_bias
        + rng.standard_normal((n, 3)) * s.accel_noise_std_m_s2
    )
    err = np.column_stack(
        [ou_along(rng, n, dt, s.orientation_corr_s) for _ in range(3)]
    ) * np.radians(
        [
            s.orientation_roll_pitch_std_deg,
            s.orientation_roll_pitch_std_deg,
            s.orientation_yaw_std_deg,
        ]
    )
    R_wi = rotation_rpy(motion.rpy_rad + err) @ R_body_imu
    t_ns = t0_ns + np.rint(motion.t_s * 1e9).astype(np.int64)
    return ImuData(t_ns, gyro, accel, matrix_to_quat_wxyz(R_wi), orientation_covariance(s, R_ib, n))


def orientation_covariance(s: SimSettings, R_imu_body: np.ndarray, n: int) -> np.ndarray | None:
    """The orientation covariance an AHRS of these settings reports, (n, 3, 3) in rad^2 about
    the IMU's axes, the same at each of the n samples: its roll, pitch and yaw error
    variances (body axes) rotated into the IMU frame; None when a std is 0 (a perfect
    orientation has no covariance to report: ROS's all-zero matrix means unknown)."""
    sd = np.radians(
        [
            s.orientation_roll_pitch_std_deg,
            s.orientation_roll_pitch_std_deg,
            s.orientation_yaw_std_deg,
        ]
    )
    if np.any(sd <= 0):
        return None
    c = R_imu_body @ np.diag(sd**2) @ R_imu_body.T
    return np.repeat(c[None], n, axis=0)


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w >= 0) of (N, 3, 3) rotation matrices."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()  # x, y, z, w
    q = np.column_stack([q[:, 3], q[:, :3]])
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def drivetrain_loss_current(omega_wheel_rad_s: np.ndarray, s: SimSettings) -> np.ndarray:
    """(N, 4) drivetrain loss current of each wheel's joint (A) at wheel rates
    ``omega_wheel_rad_s`` (N, 4; FL, RL, FR, RR; rad/s): half of its side motor's
    I_loss = tanh(omega / omega_s) (I_0 + c_v |omega|) (the no-load current and the
    speed-dependent friction of motor and gearhead, SimSettings.drivetrain_*), with the
    sign of the rotation (the motor overcomes friction that opposes it) and zero at rest.
    Zero when the losses are off."""
    w = np.asarray(omega_wheel_rad_s, float)
    if not s.drivetrain_losses_on:
        return np.zeros_like(w)
    left = np.array([True, True, False, False])
    i0 = np.where(left, *s.drivetrain_noload_current_a)
    cv = np.where(left, *s.drivetrain_viscous_a_per_rad_s)
    return 0.5 * np.tanh(w / s.drivetrain_smoothing_rad_s) * (i0 + cv * np.abs(w))


def wheel_samples(
    motion: VehicleMotion,
    t0_ns: int,
    vehicle: VehicleConfig,
    s: SimSettings,
    rng: np.random.Generator,
) -> tuple[WheelData, np.ndarray]:
    """Encoder rates and motor currents at ``wheel_rate_hz``.

    Encoders count the wheel angle (pulses_per_m * r pulses per radian); each sample is the
    count difference since the previous one, latched with a small timing jitter, over the
    nominal period: rates integrate back to the counted angle. Currents are Eq. 13,
    I = T / (tau k_t), plus the drivetrain losses (:func:`drivetrain_loss_current`, at the
    true wheel rate), with white noise and the ADC step. Returns the data and the sample
    times on the motion grid (s), for the ground truth.
    """
    t = motion.t_s
    dt_w = 1.0 / s.wheel_rate_hz
    tw = np.arange(dt_w, t[-1] - 0.01, dt_w) + 0.003
    omega = motion.omega_wheel_rad_s
    angle = np.concatenate(
        [np.zeros((1, 4)), np.cumsum(0.5 * (omega[1:] + omega[:-1]) * (t[1] - t[0]), axis=0)]
    )
    per_rad = s.encoder_pulses_per_m * vehicle.wheel_radius_m
    latch = np.concatenate([[tw[0] - dt_w], tw]) + rng.normal(0, s.encoder_jitter_s, tw.size + 1)
    latch = np.clip(latch, 0.0, t[-1])
    counts = np.floor(
        np.column_stack([np.interp(latch, t, angle[:, i]) for i in range(4)]) * per_rad
    )
    rate = np.diff(counts, axis=0) / per_rad / dt_w
    rate += rng.standard_normal(rate.shape) * s.encoder_noise_rad_s
    torque = np.column_stack([np.interp(tw, t, motion.torque_nm[:, i]) for i in range(4)])
    current = torque / (vehicle.gear_ratio * vehicle.torque_constant_nm_a)
    if s.drivetrain_losses_on:
        w_true = np.column_stack([np.interp(tw, t, omega[:, i]) for i in range(4)])
        current += drivetrain_loss_current(w_true, s)
    current += rng.standard_normal(current.shape) * s.current_noise_a
    if s.current_step_a > 0:
        current = np.rint(current / s.current_step_a) * s.current_step_a
    t_ns = t0_ns + np.rint(tw * 1e9).astype(np.int64)
    return WheelData(t_ns, rate, current), tw


@dataclass(frozen=True)
class GnssError:
    """The error of each simulated fix (ENU, m; (N, 3) each) and what the receiver reports.

    ``white`` + ``drift`` (Gauss-Markov) + ``jump`` (multipath offsets) is the error;
    ``in_jump`` (N,) marks the fixes inside a jump; ``reported_std_m`` (N, 3) is the std per
    axis the receiver writes into its NavSatFix covariance.
    """

    white: np.ndarray
    drift: np.ndarray
    jump: np.ndarray
    in_jump: np.ndarray
    reported_std_m: np.ndarray

    @property
    def total(self) -> np.ndarray:
        """(N, 3) error of each fix, m."""
        return self.white + self.drift + self.jump


def gnss_error(t_s: np.ndarray, s: SimSettings, rng: np.random.Generator) -> GnssError:
    """GNSS errors at the uniform fix times ``t_s`` (s) under the profile in ``s``.

    White noise (``gnss_noise_*``) plus a first-order Gauss-Markov process per axis (std
    ``gnss_drift_m`` horizontal, ``gnss_drift_v_m`` vertical, time constant
    ``gnss_drift_corr_s``) plus multipath jumps: a Poisson process of ``gnss_jump_rate_per_h``
    starts, each a constant offset of horizontal size uniform in ``gnss_jump_min_m`` ..
    ``gnss_jump_max_m`` in a uniform direction, vertical N(0, (v_ratio size)^2), lasting
    uniform 0.5-1.5x ``gnss_jump_duration_s``. The reported std is
    ``gnss_reported_scale`` x the std of white + Gauss-Markov, times
    ``gnss_jump_reported_factor`` inside a jump.
    """
    t = np.asarray(t_s, float)
    n = t.size
    dt = float(t[1] - t[0]) if n > 1 else 1.0
    sd = np.array([s.gnss_noise_h_m, s.gnss_noise_h_m, s.gnss_noise_v_m])
    gm = np.array([s.gnss_drift_m, s.gnss_drift_m, s.gnss_drift_v_m])
    drift = np.column_stack([ou_along(rng, n, dt, s.gnss_drift_corr_s) for _ in range(3)]) * gm
    white = rng.standard_normal((n, 3)) * sd
    jump = np.zeros((n, 3))
    in_jump = np.zeros(n, bool)
    span = float(t[-1] - t[0]) + dt if n else 0.0
    k = int(rng.poisson(s.gnss_jump_rate_per_h * span / 3600.0)) if span > 0 else 0
    if k:
        start = t[0] + rng.uniform(0.0, span, k)
        dur = s.gnss_jump_duration_s * rng.uniform(0.5, 1.5, k)
        size = rng.uniform(s.gnss_jump_min_m, s.gnss_jump_max_m, k)
        az = rng.uniform(0.0, 2 * math.pi, k)
        vec = np.column_stack(
            [
                size * np.cos(az),
                size * np.sin(az),
                rng.standard_normal(k) * s.gnss_jump_v_ratio * size,
            ]
        )
        i0 = np.searchsorted(t, start)
        i1 = np.searchsorted(t, start + dur)
        steps = np.zeros((n + 1, 3))
        np.add.at(steps, i0, vec)
        np.add.at(steps, i1, -vec)
        jump = np.cumsum(steps, axis=0)[:n]
        count = np.zeros(n + 1)
        np.add.at(count, i0, 1.0)
        np.add.at(count, i1, -1.0)
        in_jump = np.cumsum(count)[:n] > 0.5
    std = np.sqrt(sd**2 + gm**2) * s.gnss_reported_scale
    reported = (
        np.broadcast_to(std, (n, 3)) * np.where(in_jump, s.gnss_jump_reported_factor, 1.0)[:, None]
    )
    return GnssError(white, drift, jump, in_jump, reported)


def gnss_fixes(
    motion: VehicleMotion,
    t0_ns: int,
    lever_arm_m: np.ndarray,
    s: SimSettings,
    rng: np.random.Generator,
) -> GnssData:
    """Fixes of the antenna (body origin + R lever arm) at ``gnss_rate_hz`` under the
    profile in ``s`` (:func:`gnss_error`), with the diagonal covariance the receiver
    reports (ENU, m^2; covariance type DIAGONAL_KNOWN) and its NavSatStatus
    (``gnss_status``; service GPS)."""
    t = motion.t_s
    dt_g = 1.0 / s.gnss_rate_hz
    tg = np.arange(0.007, t[-1], dt_g)
    pos = np.column_stack([np.interp(tg, t, motion.position_m[:, i]) for i in range(3)])
    R = np.stack(
        [
            np.stack([np.interp(tg, t, motion.R_world_body[:, i, j]) for j in range(3)], -1)
            for i in range(3)
        ],
        1,
    )
    ant = pos + R @ np.asarray(lever_arm_m, float)
    err = gnss_error(tg, s, rng)
    meas = ant + err.total
    cov = np.zeros((tg.size, 3, 3))
    cov[:, [0, 1, 2], [0, 1, 2]] = err.reported_std_m**2
    t_ns = t0_ns + np.rint(tg * 1e9).astype(np.int64)
    status = np.full(tg.size, NAVSAT_STATUS[s.gnss_status])
    service = np.full(tg.size, 1)  # GPS
    cov_type = np.full(tg.size, 2)  # DIAGONAL_KNOWN
    return GnssData(t_ns, meas, cov, tuple(s.gnss_origin_lla), status, service, cov_type)
