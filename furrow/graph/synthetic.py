"""Synthetic runs with known slip for the graph's tests and benchmarks.

A vehicle drives a smooth path (speed, yaw, pitch and roll as smooth functions of time) over
terrain whose slip is piecewise constant along the travelled distance. The true forward speed is
V = (1 - S) V_t (paper Eq. 22), so the wheels turn at omega = V_t / r. Sensors are sampled from
the analytic motion and corrupted with white noise (and a gyro bias): wheel encoders, an IMU
(gyro, accelerometer with gravity, optionally orientation), VO steps of the left camera through
T_body_cam with a covariance that matches the noise drawn, optionally GNSS fixes.

This is not furrow's simulator (furrow.sim renders stereo images); it makes graph inputs
directly, fast enough for an hour of driving.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from furrow.config import FurrowConfig
from furrow.graph.inputs import RelativeMotions
from furrow.graph.lie import exp_so3, interpolate_poses
from furrow.streams import GnssData, GroundTruth, ImuData, Run, WheelData

__all__ = ["SyntheticRun", "synthetic_run", "terrain_slip_profile"]

G = 9.80665


@dataclass
class SyntheticRun:
    """A synthetic run: the Run, its VO steps, and the truth at the VO keyframes.

    ``slip_true`` (N,) is the true travel reduction over each keyframe interval
    [t_k, t_k+1] (1 - true distance / wheel travel; the last repeats the one before).
    ``segments`` lists (start_m, end_m, slip) of the terrain along the distance travelled.
    """

    run: Run
    vo: RelativeMotions
    t_ns: np.ndarray
    T_world_body: np.ndarray
    slip_true: np.ndarray
    distance_m: np.ndarray
    segments: list[tuple[float, float, float]] = field(default_factory=list)


_CONSTANT_SLIP = {"constant": 0.05, "firm": 0.003}
"""The one-terrain profiles' slip."""


def terrain_slip_profile(
    length_m: float, rng: np.random.Generator, kind: str = "mixed"
) -> list[tuple[float, float, float]]:
    """Terrain segments (start_m, end_m, slip) covering [0, length_m].

    ``mixed``: 4-15 m segments drawn from dirt (0.02), grass (0.06), gravel (0.10), ploughed
    (0.16); ``high_slip``: alternating 10 m segments of 0.05 and 0.30; ``constant``: 0.05;
    ``firm``: 0.003 (concrete or a dry track, where the VO's noise is as large as the slip).
    """
    if kind in _CONSTANT_SLIP:
        return [(0.0, float(length_m), _CONSTANT_SLIP[kind])]
    segs = []
    s = 0.0
    i = 0
    while s < length_m:
        if kind == "high_slip":
            n, val = 10.0, (0.05 if i % 2 == 0 else 0.30)
        else:
            n = float(rng.uniform(4.0, 15.0))
            val = float(rng.choice([0.02, 0.06, 0.10, 0.16]))
        segs.append((s, min(s + n, float(length_m)), val))
        s += n
        i += 1
    return segs


def _slip_at(dist: np.ndarray, segs: list[tuple[float, float, float]]) -> np.ndarray:
    edges = np.array([a for a, _, _ in segs] + [segs[-1][1]])
    vals = np.array([v for _, _, v in segs])
    i = np.clip(np.searchsorted(edges, dist, side="right") - 1, 0, len(segs) - 1)
    return vals[i]


def synthetic_run(
    duration_s: float = 120.0,
    seed: int = 0,
    terrain: str = "mixed",
    config: FurrowConfig | None = None,
    keyframe_hz: float = 8.5,
    imu_hz: float = 100.0,
    wheel_hz: float = 50.0,
    speed_m_s: float = 0.6,
    vo_rot_sigma_rad: float = 3e-4,
    vo_trans_sigma_frac: float = 0.01,
    vo_trans_sigma_floor_m: float = 1e-3,
    wheel_omega_sigma_rad_s: float = 0.02,
    gyro_noise_rad_s_sqrt_hz: float = 0.005,
    gyro_bias_rad_s: float = 0.002,
    accel_sigma_m_s2: float = 0.05,
    with_orientation: bool = True,
    orientation_sigma_rad: float = 0.005,
    gnss_hz: float | None = None,
    gnss_sigma_m: float = 0.5,
) -> SyntheticRun:
    """Make a synthetic run of ``duration_s`` seconds (see the module docstring).

    VO noise per step: rotation ``vo_rot_sigma_rad`` per axis, translation
    ``vo_trans_sigma_floor_m + vo_trans_sigma_frac * step length`` per axis; the covariance
    reported with each step is exactly that. Everything is vectorised: an hour takes seconds.
    """
    cfg = config or FurrowConfig()
    rng = np.random.default_rng(seed)
    r = cfg.vehicle.wheel_radius_m
    hz = 200.0
    n = int(duration_s * hz) + 1
    ts = np.arange(n) / hz
    # smooth motion: speed, Euler angles (and their rates) as sums of slow sinusoids
    f = rng.uniform(0.005, 0.03, 3)
    ph = rng.uniform(0, 2 * np.pi, 6)
    v = speed_m_s * (1.0 + 0.25 * np.sin(2 * np.pi * 0.01 * ts + ph[0]))
    v = v * np.clip(ts / 3.0, 0, 1)  # start from rest
    vdot = np.gradient(v, ts)
    yaw_rate = 0.15 * np.sin(2 * np.pi * f[0] * ts + ph[1]) + 0.05 * np.sin(
        2 * np.pi * 0.11 * ts + ph[2]
    )
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) / hz)])
    pitch = 0.06 * np.sin(2 * np.pi * f[1] * ts + ph[3])
    roll = 0.04 * np.sin(2 * np.pi * f[2] * ts + ph[4])
    pitch_rate = 0.06 * 2 * np.pi * f[1] * np.cos(2 * np.pi * f[1] * ts + ph[3])
    roll_rate = 0.04 * 2 * np.pi * f[2] * np.cos(2 * np.pi * f[2] * ts + ph[4])
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    w_body = np.stack(
        [
            roll_rate - yaw_rate * sp,
            pitch_rate * cr + yaw_rate * cp * sr,
            -pitch_rate * sr + yaw_rate * cp * cr,
        ],
        1,
    )
    R = _rpy_stack(roll, pitch, yaw)
    vel_w = R[:, :, 0] * v[:, None]
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (vel_w[1:] + vel_w[:-1]) / hz, 0)])
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / hz)])
    segs = terrain_slip_profile(float(dist[-1]) + 1.0, rng, terrain)
    slip = _slip_at(dist, segs)
    v_t = v / (1.0 - slip)
    t_ns = (ts * 1e9).round().astype(np.int64)

    # wheels: four wheels, sides differ by the yaw rate (skid-steer kinematics), mean = V_t
    tw = np.arange(0.0, duration_s, 1.0 / wheel_hz)
    tw_ns = (tw * 1e9).round().astype(np.int64)
    vt_w = np.interp(tw, ts, v_t)
    yr_w = np.interp(tw, ts, yaw_rate)
    half = 0.5 * cfg.vehicle.track_m * yr_w
    om = np.stack([vt_w - half, vt_w - half, vt_w + half, vt_w + half], 1) / r
    om = om + rng.normal(0.0, wheel_omega_sigma_rad_s, om.shape)
    wheels = WheelData(tw_ns, om)

    # IMU (body = IMU frame here; R_body_imu from the config is applied to the samples)
    ti = np.arange(0.0, duration_s, 1.0 / imu_hz)
    ti_ns = (ti * 1e9).round().astype(np.int64)
    wi = np.stack([np.interp(ti, ts, w_body[:, j]) for j in range(3)], 1)
    Ri = _rpy_stack(np.interp(ti, ts, roll), np.interp(ti, ts, pitch), np.interp(ti, ts, yaw))
    vi = np.interp(ti, ts, v)
    vdi = np.interp(ti, ts, vdot)
    acc_b = np.cross(wi, vi[:, None] * np.array([1.0, 0.0, 0.0])) + vdi[:, None] * np.array(
        [1.0, 0.0, 0.0]
    )
    f_b = acc_b + G * Ri[:, 2, :]  # R^T (0, 0, g): third row of R
    bias = rng.normal(0.0, gyro_bias_rad_s, 3)
    R_bi = cfg.sensors.R_body_imu()
    gyro_sigma = gyro_noise_rad_s_sqrt_hz * np.sqrt(imu_hz)
    gyro = (wi + bias + rng.normal(0.0, gyro_sigma, wi.shape)) @ R_bi  # body -> imu
    accel = (f_b + rng.normal(0.0, accel_sigma_m_s2, f_b.shape)) @ R_bi
    quat = None
    if with_orientation:
        Rwi = Ri @ exp_so3(rng.normal(0.0, orientation_sigma_rad, (ti.size, 3))) @ R_bi
        from scipy.spatial.transform import Rotation

        quat = Rotation.from_matrix(Rwi).as_quat(scalar_first=True)
    imu = ImuData(ti_ns, gyro, accel, quat)

    # keyframes and truth
    tk = np.arange(0.0, duration_s - 1e-9, 1.0 / keyframe_hz)
    tk_ns = (tk * 1e9).round().astype(np.int64)
    T_full = np.tile(np.eye(4), (n, 1, 1))
    T_full[:, :3, :3] = R
    T_full[:, :3, 3] = pos
    Tk = interpolate_poses(t_ns, T_full, tk_ns)
    dk = np.interp(tk, ts, dist)
    cum_vt = np.concatenate([[0.0], np.cumsum(0.5 * (v_t[1:] + v_t[:-1]) / hz)])
    wk = np.interp(tk, ts, cum_vt)
    with np.errstate(invalid="ignore", divide="ignore"):
        s_int = 1.0 - np.diff(dk) / np.diff(wk)
    s_int = np.where(np.diff(wk) > 1e-9, s_int, _slip_at(dk[:-1], segs))
    slip_true = np.concatenate([s_int, s_int[-1:]])

    # VO: left-camera steps through T_body_cam with matching noise
    T_bc = cfg.sensors.T_body_cam()
    T_cb = np.linalg.inv(T_bc)
    T_rel_true = T_cb @ np.linalg.inv(Tk[:-1]) @ Tk[1:] @ T_bc
    m = T_rel_true.shape[0]
    step = np.linalg.norm(T_rel_true[:, :3, 3], axis=1)
    s_t = vo_trans_sigma_floor_m + vo_trans_sigma_frac * step
    sig = np.column_stack([np.full((m, 3), vo_rot_sigma_rad), np.repeat(s_t[:, None], 3, 1)])
    xi = rng.normal(size=(m, 6)) * sig
    E = np.tile(np.eye(4), (m, 1, 1))
    E[:, :3, :3] = exp_so3(xi[:, :3])
    E[:, :3, 3] = xi[:, 3:]  # first-order SE(3) exp, consistent with the covariance
    T_meas = T_rel_true @ E
    cov = np.zeros((m, 6, 6))
    cov[:, np.arange(6), np.arange(6)] = sig**2
    vo = RelativeMotions(tk_ns[:-1], tk_ns[1:], T_meas, cov, np.ones(m, bool))

    gnss = None
    if gnss_hz:
        tg = np.arange(0.5, duration_s - 0.5, 1.0 / gnss_hz)
        tg_ns = (tg * 1e9).round().astype(np.int64)
        Tg = interpolate_poses(t_ns, T_full, tg_ns)
        arm = np.asarray(cfg.sensors.gnss_lever_arm_m)
        pg = Tg[:, :3, 3] + Tg[:, :3, :3] @ arm + rng.normal(0.0, gnss_sigma_m, (tg.size, 3))
        gnss = GnssData(tg_ns, pg, np.tile(np.eye(3) * gnss_sigma_m**2, (tg.size, 1, 1)), (0, 0, 0))

    from scipy.spatial.transform import Rotation

    truth = GroundTruth(
        tk_ns,
        Tk[:, :3, 3],
        Rotation.from_matrix(Tk[:, :3, :3]).as_quat(scalar_first=True),
        slip=slip_true,
    )
    run = Run(
        name=f"synthetic-{terrain}-{seed}",
        wheels=wheels,
        imu=imu,
        gnss=gnss,
        ground_truth=truth,
        metadata={"synthetic": True},
    )
    return SyntheticRun(run, vo, tk_ns, Tk, slip_true, dk, segs)


def _rpy_stack(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll), vectorised."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )
