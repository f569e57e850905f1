"""IMU samples integrated between and at keyframes (numpy, before the graph).

- :func:`integrate_gyro`: relative body rotation over each keyframe interval from the gyro.
- :func:`attitude_at_keyframes`: the world's up axis in the body frame at each keyframe (roll
  and pitch; yaw free), from the IMU orientation when the log has one, else from the
  accelerometer's gravity direction corrected for the motion's own acceleration, with a noise
  that grows with the dynamics.
- :func:`attitude_sigma`: the orientation's roll/pitch sigma the attitude factors use: the
  setting, or under ``auto`` the log's own (:func:`orientation_sigma_from_log`, from the
  sensor_msgs/Imu orientation_covariance), else the stated default; with a one-line note.
- :func:`decorrelated_keyframes`: the keyframes that carry an attitude factor. An AHRS's
  roll/pitch error is time-correlated (an Xsens-class filter: a few tenths of a degree over
  about 10 s; furrow.sim's 0.2 deg, 10 s), a first-order Gauss-Markov process of std sigma and
  time constant tau. Its mean over a run of T >> tau has variance 2 tau sigma^2 / T; one
  factor every 2 tau, each with the full sigma, carries exactly that information (T / 2 tau
  factors of sigma^2), and two errors 2 tau apart correlate by exp(-2) = 0.14, so counting
  them as independent is nearly right. A factor at every keyframe (8.5 Hz) would count
  85 correlated samples per 10 s as independent (sigma too small by 9x); spreading one
  measurement's information over the keyframes of a tau, as before, still overstated the
  mean's information by 2x. Between the factors the gyro (and VO) carry the attitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from furrow.graph.lie import exp_so3
from furrow.streams import ImuData

__all__ = [
    "AttitudeMeasurements",
    "AttitudeSigma",
    "attitude_at_keyframes",
    "attitude_sigma",
    "decorrelated_keyframes",
    "integrate_gyro",
    "orientation_sigma_from_log",
]

G = 9.80665


def integrate_gyro(
    t_ns: np.ndarray, gyro_body_rad_s: np.ndarray, t_kf_ns: np.ndarray
) -> np.ndarray:
    """(K-1, 3, 3) relative rotations R_body(t_k)_body(t_k+1) from the gyro (body frame).

    The rate is taken piecewise linear between samples (held constant outside them); each
    interval is cut at the IMU samples and the pieces composed in order. Vectorised over
    intervals: the Python loop runs over the largest number of pieces in one interval.
    """
    t = np.asarray(t_ns, np.int64)
    tk = np.asarray(t_kf_ns, np.int64)
    inside = t[(t > tk[0]) & (t < tk[-1])]
    tb = np.union1d(inside, tk)
    mid = 0.5 * (tb[:-1] + tb[1:]).astype(np.float64)
    dt = np.diff(tb).astype(np.float64) * 1e-9
    tf = t.astype(np.float64)
    w = np.stack([np.interp(mid, tf, gyro_body_rad_s[:, j]) for j in range(3)], axis=1)
    rv = w * dt[:, None]
    seg = np.searchsorted(tk, tb[:-1], side="right") - 1
    n_int = tk.size - 1
    counts = np.bincount(seg, minlength=n_int)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pos = np.arange(seg.size) - start[seg]
    pad = np.zeros((n_int, int(counts.max()) if counts.size else 0, 3))
    pad[seg, pos] = rv
    R = np.tile(np.eye(3), (n_int, 1, 1))
    for m in range(pad.shape[1]):
        R = R @ exp_so3(pad[:, m])
    return R


@dataclass(frozen=True)
class AttitudeMeasurements:
    """Up axis of the world in the body frame (N, 3) and its 2-D noise sigma (N,) in rad."""

    up_in_body: np.ndarray
    sigma_rad: np.ndarray
    source: str  # "orientation" or "accelerometer"

    def roll_pitch(self) -> np.ndarray:
        """(N, 2) roll, pitch in rad implied by the up axis (Eq. 14 order)."""
        u = self.up_in_body
        return np.stack([np.arctan2(u[:, 1], u[:, 2]), np.arcsin(np.clip(-u[:, 0], -1, 1))], 1)


def orientation_sigma_from_log(imu: ImuData, R_body_imu: np.ndarray) -> float | None:
    """The roll/pitch sigma (rad) of the IMU's orientation as the log reports it: its
    ``orientation_cov`` rotated into the body frame, R_body_imu C R_body_imu^T, the mean of
    the roll (x) and pitch (y) variances, median over the samples, square-rooted; None when
    the log gives no orientation or no covariance. (ROS leaves the covariance's frame open;
    an AHRS reports it about its own axes or the world's, and the mean of the two tilt
    variances is the same in both when they are equal, as the units' datasheets state.)"""
    if imu.quat_wxyz is None or imu.orientation_cov is None:
        return None
    R = np.asarray(R_body_imu, np.float64)
    c = R @ imu.orientation_cov @ R.T
    var = 0.5 * (c[:, 0, 0] + c[:, 1, 1])
    return float(np.sqrt(np.median(var)))


@dataclass(frozen=True)
class AttitudeSigma:
    """The attitude factors' roll/pitch sigma (deg), where it came from (``log``: the IMU's
    orientation_covariance; ``default``: graph.attitude_sigma_default_deg, the log giving
    none; ``set``: graph.attitude_sigma_deg), and a one-line ``note`` for metrics.json."""

    sigma_deg: float
    source: str
    note: str

    def summary(self) -> dict[str, float | str]:
        return {"sigma_deg": self.sigma_deg, "source": self.source, "note": self.note}


def attitude_sigma(
    setting: float | str, default_deg: float, imu: ImuData, R_body_imu: np.ndarray
) -> AttitudeSigma:
    """The roll/pitch sigma of the attitude factors: ``setting`` (graph.attitude_sigma_deg) when
    a number; under ``auto`` the log's (:func:`orientation_sigma_from_log`), else
    ``default_deg`` (graph.attitude_sigma_default_deg)."""
    if setting != "auto":
        sd = float(setting)
        return AttitudeSigma(sd, "set", f"attitude sigma {sd:.2f} deg (graph.attitude_sigma_deg)")
    log_rad = orientation_sigma_from_log(imu, R_body_imu)
    if log_rad is not None and log_rad > 0:
        sd = float(np.degrees(log_rad))
        return AttitudeSigma(
            sd,
            "log",
            f"attitude sigma {sd:.2f} deg roll/pitch from the IMU's orientation_covariance "
            f"(median of {len(imu)} samples; graph.attitude_sigma_deg auto)",
        )
    why = "no orientation" if imu.quat_wxyz is None else "no orientation covariance"
    return AttitudeSigma(
        float(default_deg),
        "default",
        f"attitude sigma {default_deg:.2f} deg, graph.attitude_sigma_default_deg: the IMU log "
        f"gives {why} (graph.attitude_sigma_deg auto)",
    )


def attitude_at_keyframes(
    imu: ImuData,
    R_body_imu: np.ndarray,
    t_kf_ns: np.ndarray,
    orientation_sigma_rad: float,
    accel_sigma_rad: float,
    accel_dynamics_gain: float = 1.0,
    speed_t_ns: np.ndarray | None = None,
    speed_m_s: np.ndarray | None = None,
    window_s: float = 0.1,
    use_orientation: bool = True,
) -> AttitudeMeasurements:
    """The world's up axis in the body frame at each keyframe.

    With an IMU orientation (world from IMU; its yaw is ignored): R_world_body =
    R_world_imu R_body_imu^T, up = R_world_body^T e_z, noise ``orientation_sigma_rad``.

    Else the specific force f (body frame, mean over +-``window_s``) minus the motion's own
    acceleration (forward dV/dt and centripetal V * yaw rate, from the theoretical speed when
    given) points up when the body is quasi-static. Its noise is
    sqrt(accel_sigma^2 + (gain * d / g)^2), with d the remaining dynamics: the deviation of
    |f| from g plus the standard error of the window mean (vibration).
    """
    tk = np.asarray(t_kf_ns, np.int64)
    if use_orientation and imu.quat_wxyz is not None:
        q = imu.quat_wxyz
        rot = Rotation.from_quat(np.column_stack([q[:, 1:], q[:, :1]]))  # scipy is xyzw
        ti = imu.t_ns.astype(np.float64)
        tq = np.clip(tk.astype(np.float64), ti[0], ti[-1])
        R_wi = Slerp(ti, rot)(tq).as_matrix()
        R_wb = R_wi @ R_body_imu.T
        up = np.swapaxes(R_wb, -1, -2)[:, :, 2]
        return AttitudeMeasurements(
            up, np.full(tk.size, float(orientation_sigma_rad)), "orientation"
        )

    acc_b = imu.accel_m_s2 @ R_body_imu.T
    gyr_b = imu.gyro_rad_s @ R_body_imu.T
    t = imu.t_ns
    half = int(window_s * 1e9)
    lo = np.searchsorted(t, tk - half, side="left")
    hi = np.searchsorted(t, tk + half, side="right")
    hi = np.maximum(hi, lo + 1)
    lo = np.minimum(lo, t.size - 1)
    hi = np.minimum(hi, t.size)
    cs = np.concatenate([np.zeros((1, 3)), np.cumsum(acc_b, 0)])
    cs2 = np.concatenate([np.zeros((1, 3)), np.cumsum(acc_b**2, 0)])
    n = (hi - lo)[:, None].astype(np.float64)
    f_mean = (cs[hi] - cs[lo]) / n
    f_var = np.maximum((cs2[hi] - cs2[lo]) / n - f_mean**2, 0.0)
    f_std = np.sqrt(f_var.sum(1) / n[:, 0])  # standard error of the window mean
    if speed_t_ns is not None and speed_m_s is not None:
        ts = np.asarray(speed_t_ns, np.int64).astype(np.float64)
        v = np.interp(tk.astype(np.float64), ts, speed_m_s)
        dv = np.gradient(speed_m_s, ts * 1e-9) if ts.size > 1 else np.zeros_like(speed_m_s)
        a_fwd = np.interp(tk.astype(np.float64), ts, dv)
        wz = np.interp(tk.astype(np.float64), t.astype(np.float64), gyr_b[:, 2])
        f_mean = f_mean - np.column_stack([a_fwd, v * wz, np.zeros_like(v)])
    norm = np.linalg.norm(f_mean, axis=1)
    up = f_mean / norm[:, None]
    d = np.abs(norm - G) + f_std
    sigma = np.sqrt(accel_sigma_rad**2 + (accel_dynamics_gain * d / G) ** 2)
    return AttitudeMeasurements(up, sigma, "accelerometer")


def decorrelated_keyframes(
    t_kf_ns: np.ndarray, sigma_rad: np.ndarray, correlation_s: float
) -> np.ndarray:
    """Indices of the keyframes that carry an attitude factor: one per window of
    2 x ``correlation_s`` (the module docstring says why), the one with the smallest noise
    ``sigma_rad`` in each window (the accelerometer's least disturbed; the first one for a
    constant noise); every keyframe when ``correlation_s`` is 0."""
    t = (np.asarray(t_kf_ns, np.int64) - int(t_kf_ns[0])) * 1e-9
    n = t.size
    if correlation_s <= 0 or n == 0:
        return np.arange(n)
    win = np.floor(t / (2.0 * correlation_s)).astype(np.int64)
    order = np.lexsort((np.arange(n), np.asarray(sigma_rad, np.float64), win))
    first = np.ones(n, bool)
    first[1:] = win[order][1:] != win[order][:-1]
    return np.sort(order[first])
