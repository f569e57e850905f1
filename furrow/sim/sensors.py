"""Simulated sensors: wheel encoders and motor currents, IMU with orientation, GNSS, camera.

Rates and noise come from :class:`furrow.sim.settings.SimSettings`.
"""

from __future__ import annotations

import math

import numpy as np

from furrow.config import VehicleConfig
from furrow.run import GnssData, ImuData, StereoCalibration, WheelData
from furrow.sim.settings import SimSettings
from furrow.sim.vehicle import VehicleMotion, ou_along, rotation_rpy

__all__ = [
    "drivetrain_loss_current",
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
    return ImuData(t_ns, gyro, accel, matrix_to_quat_wxyz(R_wi))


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


def gnss_fixes(
    motion: VehicleMotion,
    t0_ns: int,
    lever_arm_m: np.ndarray,
    s: SimSettings,
    rng: np.random.Generator,
) -> GnssData:
    """RTK-like fixes of the antenna (body origin + R lever arm) at ``gnss_rate_hz``: white
    noise plus a slow Ornstein-Uhlenbeck drift, with the matching diagonal covariance."""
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
    sd = np.array([s.gnss_noise_h_m, s.gnss_noise_h_m, s.gnss_noise_v_m])
    drift = np.column_stack([ou_along(rng, tg.size, dt_g, s.gnss_drift_corr_s) for _ in range(3)])
    meas = ant + rng.standard_normal(ant.shape) * sd + drift * s.gnss_drift_m
    var = sd**2 + s.gnss_drift_m**2
    cov = np.broadcast_to(np.diag(var), (tg.size, 3, 3)).copy()
    t_ns = t0_ns + np.rint(tg * 1e9).astype(np.int64)
    return GnssData(t_ns, meas, cov, tuple(s.gnss_origin_lla))
