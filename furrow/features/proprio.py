"""Proprioceptive features of ground patches (paper Section 5.2).

The path is cut into patches every ``PatchConfig.travel_m`` (0.70 m) travelled: from the
optimised positions when :class:`VehicleStates` carries them, else from the wheel speeds
(mean side rate times r). A patch gets the IMU and wheel samples recorded while the vehicle
was on it, and these features (units in the names):

The paper's vector (:data:`PROPRIO_FEATURES`) ``[fr, slip_mean, az_rms_m_s2, az_std_m_s2]``:

- ``fr``: patch mean of the coefficient of motion resistance f_r = tau k_t I / (r F_z)
  (Eq. 13) of the whole vehicle: the sum of the side torques over r times the sum of the
  loads. ``FeatureConfig.load_compensation`` picks F_z and the torque: ``"none"`` uses
  F_z = W/4 per wheel (the paper's uncompensated Fig. 9 curve); ``"paper"`` the quasi-static
  loads of Eqs. 18-21 at the vehicle's roll and pitch (from :class:`VehicleStates` when given,
  the graph's smoothed tilt, else from the low-passed accelerometer); ``"extended"`` (the
  default) the same loads, and it also removes the grade and inertial terms from the
  traction: f_r = (tau k_t sum I / r - m f_x) / sum F_z, with f_x the low-passed longitudinal
  specific force (m (a_x - g sin theta) is the force that grade and acceleration take from the
  traction, so this removes both with one accelerometer reading). Why extended is the
  default: on sloping ground the motor current carries the grade force, and the paper's form
  leaves it in f_r. Its four loads sum to W cos(phi) cos(theta), within 0.2 % of W at a few
  degrees of tilt, so on the vehicle's f_r it only divides the uncompensated value by that
  (the load transfer between the wheels cancels in the sum, and within a side for pitch).
  ``bench/load_compensation.py`` (simulated ``olive-grove`` run: unploughed soil, 3.5 deg
  RMS ground slope, 1.7-2.4 deg pitch std, seeds 1-3) gives a std of the patch f_r of
  0.029-0.043 uncompensated, the same with the paper's compensation (cut -0.2 to 0.0 %), and
  0.006-0.009 extended (cut 69-83 %, near the soil's own 0.004-0.007); the paper's Fig. 9
  flattening needs the grade term, which the extended form removes. Its price is the
  accelerometer's longitudinal bias b, which enters f_r as -b / g (0.02 m/s^2 is 0.002, 3 %
  of an unploughed f_r; seed 3 of that bench is 2.5 % high for it). On the Vulpi runs the
  paper's three features classify at 76.4 % (5-fold) with the paper's compensation and 80.3
  % with the extended one (74.9 % vs 77.8 % without the a_z low-pass),
  ``bench/classify_vulpi.py``: it cuts the within-class std of f_r by 10-32 % (unploughed
  0.067 -> 0.046). All three variants are kept as columns, ``fr_uncomp``, ``fr_paper``,
  ``fr_extended``.
- ``slip_mean``: mean of the latent slip S = 1 - V / (omega r) over the patch (Eq. 22), only
  when :class:`VehicleStates` carries slip (the column is absent otherwise; the Vulpi logs
  have no slip, so the paper's vector shrinks to three values there).
- ``az_rms_m_s2``, ``az_std_m_s2``: RMS and standard deviation over the patch of the vertical
  body acceleration with gravity removed through the attitude, a_z = (R(phi, theta) f)_z - g,
  low-passed at ``FeatureConfig.az_lowpass_hz`` (2 Hz, zero phase). The raw 50 Hz signal of
  the Vulpi IMU has a std of 0.5-0.8 m/s^2, ten times the paper's 0.026-0.084 m/s^2 (its Fig.
  12), and is dominated by 8-15 Hz drivetrain vibration that ranks the terrains the other way
  round (dirt road highest, ploughed lowest); low-passed at 2 Hz it has the paper's size and
  order (patch std, class means: concrete 0.032, dirt road 0.043, unploughed 0.053, ploughed
  0.100 m/s^2; the paper: dirt road 0.026, unploughed 0.053, ploughed 0.084). The cut-off was
  chosen with an eye on the classifier bench too (the 5-fold figure moves by about 1.5 points
  between 1.5 and 5 Hz, and drops 5 points at 1 Hz), so treat the paper-set figure as tuned.

Beside them, always: ``fr_uncomp`` (F_z = W/4), ``fr_paper``, ``fr_extended``,
``fr_left``/``fr_right`` and their uncompensated twins (per side: the side's motor torque over
the sum of that side's two wheel loads; a side's pitch terms cancel, so per side only roll
moves the load), ``slip_std`` (the slip's spread within the patch), ``slip_sigma`` (with
``features.joint_patch_slip_sigma``: the graph's sigma of the patch's mean slip from the
joint posterior, when the batch smoother kept it) and ``slip_sigma_mean`` (the mean of the
keyframe sigmas over the patch: an upper bound of ``slip_sigma``), sample counts and
``valid_proprio``. IMU samples are rotated into the body frame with
``SensorConfig.imu_rpy_deg`` first.

Travel reduction (ASABE S296, against the zero-condition rolling radius r0 of a calibration,
DESIGN.md): ``travel_reduction`` (= ``slip_mean``), ``travel_reduction_std`` (its total
sigma: ``slip_sigma`` when the joint posterior gave it, else ``slip_sigma_mean``),
``travel_reduction_std_sys`` (the share of the rolling radii's and VO scale's uncertainty,
common to every run calibrated the same way), ``travel_reduction_std_stat`` (the rest), and
``slip_eq22`` (the paper's Eq. 22 against the undeformed radius). With a calibration's
drivetrain loss current (``calibration.loss_current_a``), ``fr_net`` is f_r with the loss
current taken off the motor current first (the paper's ``fr`` keeps it).

The ``proprio_ext`` set (:data:`PROPRIO_EXT_FEATURES`) adds what earned its place in the
classifier bench: see its docstring.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import signal

from furrow.config import FeatureConfig, FurrowConfig, VehicleConfig
from furrow.errors import DataError
from furrow.estimation.attitude import tilt_from_accel
from furrow.estimation.load import motion_resistance, wheel_loads
from furrow.features.sets import (
    PROPRIO_EXT_FEATURES,
    PROPRIO_FEATURES,
    VIBRATION_BANDS_HZ,
    VIBRATION_CHANNELS,
)
from furrow.features.table import finalize_table
from furrow.run import Run

__all__ = [
    "PROPRIO_EXT_FEATURES",
    "PROPRIO_FEATURES",
    "VIBRATION_BANDS_HZ",
    "VIBRATION_CHANNELS",
    "VehicleStates",
    "grouped_stats",
    "patch_index",
    "patch_boundaries_ns",
    "proprio_feature_table",
    "travelled_distance_m",
    "vertical_acceleration",
]

log = logging.getLogger(__name__)

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class VehicleStates:
    """Estimated states on their own timestamps (e.g. the factor graph's keyframes), all
    optional but ``t_ns``: positions (world, m) for cutting patches by travelled path,
    roll/pitch (rad, Eq. 14) for the load model and gravity removal, slip (fraction) and
    its standard deviation for the slip features."""

    t_ns: np.ndarray
    position_xyz_m: np.ndarray | None = None
    roll_pitch_rad: np.ndarray | None = None
    slip: np.ndarray | None = None
    slip_sigma: np.ndarray | None = None
    slip_sum_std: Any = None  # (keyframe indices, weights) list -> sigma of each sum, or None
    slip_sigma_sys: np.ndarray | None = None
    slip_sum_sys_std: Any = None  # the same for the systematic part
    slip_eq22: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise DataError("states: t_ns must be >= 2 strictly increasing int64 timestamps")
        for name, width in (
            ("position_xyz_m", 3),
            ("roll_pitch_rad", 2),
            ("slip", None),
            ("slip_sigma", None),
            ("slip_sigma_sys", None),
            ("slip_eq22", None),
        ):
            a = getattr(self, name)
            if a is None:
                continue
            a = np.asarray(a, dtype=np.float64)
            want = (t.size,) if width is None else (t.size, width)
            if a.shape != want:
                raise DataError(f"states: {name} has shape {a.shape}, expected {want}")
            object.__setattr__(self, name, a)

    @classmethod
    def from_smoothed(cls, smoothed: Any) -> VehicleStates:
        """The states of a :class:`furrow.graph.result.SmoothedRun` (or anything with its
        ``t_ns``, ``position_xyz_m``, ``rpy_rad``, ``slip`` and ``slip_std``): positions, roll
        and pitch, the latent slip and its marginal standard deviation per keyframe."""
        return cls(
            t_ns=np.asarray(smoothed.t_ns, dtype=np.int64),
            position_xyz_m=np.asarray(smoothed.position_xyz_m, dtype=np.float64),
            roll_pitch_rad=np.asarray(smoothed.rpy_rad, dtype=np.float64)[:, :2],
            slip=np.asarray(smoothed.slip, dtype=np.float64),
            slip_sigma=np.asarray(smoothed.slip_std, dtype=np.float64),
            slip_sum_std=getattr(smoothed, "slip_weighted_sum_std", None),
            slip_sigma_sys=_opt(getattr(smoothed, "slip_std_sys", None)),
            slip_sum_sys_std=getattr(smoothed, "slip_weighted_sum_sys_std", None),
            slip_eq22=_opt(getattr(smoothed, "slip_eq22", None)),
        )


def _opt(a: Any) -> np.ndarray | None:
    return None if a is None else np.asarray(a, dtype=np.float64)


def travelled_distance_m(t_ns: np.ndarray, speed_m_s: np.ndarray) -> np.ndarray:
    """Cumulative distance (m) from speed samples, trapezoid rule on |speed| (reversing
    counts as travel: the wheels roll over new ground either way). Starts at 0."""
    t = (np.asarray(t_ns, dtype=np.int64) - int(t_ns[0])) * 1e-9
    v = np.abs(np.asarray(speed_m_s, dtype=np.float64))
    return np.concatenate([[0.0], np.cumsum(np.diff(t) * 0.5 * (v[1:] + v[:-1]))])


def patch_boundaries_ns(t_ns: np.ndarray, distance_m: np.ndarray, travel_m: float) -> np.ndarray:
    """Times (int64 ns) at which the cumulative ``distance_m`` crosses 0, travel_m, 2 travel_m,
    ...: K + 1 boundaries of the K complete patches (a last partial patch is not a patch)."""
    d = np.asarray(distance_m, dtype=np.float64)
    k = int(np.floor(d[-1] / travel_m + 1e-9))
    marks = np.arange(k + 1) * travel_m
    # first sample reaching each mark, interpolated between it and the one before
    j = np.clip(np.searchsorted(d, marks, side="left"), 1, d.size - 1)
    d0, d1 = d[j - 1], d[j]
    t = np.asarray(t_ns, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(d1 > d0, (marks - d0) / (d1 - d0), 1.0)
    b = np.round(t[j - 1] + np.clip(frac, 0.0, 1.0) * (t[j] - t[j - 1])).astype(np.int64)
    b[0] = int(t_ns[0])
    return b


def patch_index(t_ns: np.ndarray, boundaries_ns: np.ndarray) -> np.ndarray:
    """Patch of each timestamp: k when boundaries[k] <= t < boundaries[k+1], else -1."""
    idx = np.searchsorted(boundaries_ns, np.asarray(t_ns), side="right") - 1
    idx[idx >= len(boundaries_ns) - 1] = -1
    return idx


def grouped_stats(values: np.ndarray, group: np.ndarray, n_groups: int) -> dict[str, np.ndarray]:
    """Per-group ``n``, ``mean``, ``std`` (population) and ``rms`` of 1-D ``values``
    (groups < 0 ignored; NaN for empty groups), with ``np.bincount`` (two passes)."""
    x = np.asarray(values, dtype=np.float64)
    g = np.asarray(group, dtype=np.int64)
    keep = g >= 0
    x, g = x[keep], g[keep]
    n = np.bincount(g, minlength=n_groups).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(g, x, n_groups) / n
        var = np.bincount(g, (x - mean[g]) ** 2, n_groups) / n
        ms = np.bincount(g, x * x, n_groups) / n
    return {"n": n, "mean": mean, "std": np.sqrt(var), "rms": np.sqrt(ms)}


def _lowpass(x: np.ndarray, fs_hz: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass along axis 0 (offline: filtfilt)."""
    if cutoff_hz <= 0 or cutoff_hz >= fs_hz / 2 or len(x) < 16:
        return x
    sos = signal.butter(2, cutoff_hz, btype="low", fs=fs_hz, output="sos")
    return signal.sosfiltfilt(sos, x, axis=0, padlen=min(len(x) - 1, 3 * 6))


def _bandpass(x: np.ndarray, fs_hz: float, band: tuple[float, float]) -> np.ndarray:
    lo, hi = band[0], min(band[1], 0.49 * fs_hz)
    if lo >= hi or len(x) < 32:
        return np.full_like(x, np.nan)
    sos = signal.butter(4, [lo, hi], btype="band", fs=fs_hz, output="sos")
    return signal.sosfiltfilt(sos, x, padlen=min(len(x) - 1, 3 * 18))


def _rate_hz(t_ns: np.ndarray) -> float:
    return 1e9 / float(np.median(np.diff(t_ns)))


def vertical_acceleration(accel_m_s2: np.ndarray, roll_pitch_rad: np.ndarray) -> np.ndarray:
    """World-vertical body acceleration a_z = (R f)_z - g in m/s^2 (N,): the specific force
    ``f`` (body frame, gravity on +z when level) rotated by R = Ry(theta) Rx(phi) (Eq. 14
    without yaw, which does not change the vertical) minus g = 9.80665 m/s^2."""
    f = np.asarray(accel_m_s2, dtype=np.float64)
    phi, theta = roll_pitch_rad[:, 0], roll_pitch_rad[:, 1]
    fz_world = (
        -np.sin(theta) * f[:, 0]
        + np.cos(theta) * np.sin(phi) * f[:, 1]
        + np.cos(theta) * np.cos(phi) * f[:, 2]
    )
    return fz_world - GRAVITY_M_S2


def _interp(t_to: np.ndarray, t_from: np.ndarray, y: np.ndarray) -> np.ndarray:
    t0 = t_from[0]
    tt, tf = (t_to - t0).astype(np.float64), (t_from - t0).astype(np.float64)
    if y.ndim == 1:
        return np.interp(tt, tf, y)
    return np.column_stack([np.interp(tt, tf, y[:, k]) for k in range(y.shape[1])])


def _side_torque_current(current_a: np.ndarray) -> np.ndarray:
    """(N, 2) current driving each side: the side motor's current (2 columns) or the sum of
    the side's two wheel motors (4 columns, order FL, RL, FR, RR)."""
    if current_a.shape[1] == 2:
        return current_a
    return np.column_stack([current_a[:, 0] + current_a[:, 1], current_a[:, 2] + current_a[:, 3]])


def proprio_feature_table(
    run: Run, config: FurrowConfig | None = None, states: VehicleStates | None = None
) -> pd.DataFrame:
    """The proprioceptive FeatureTable of one run: one row per patch of
    ``config.patches.travel_m`` travelled (see the module docstring for every column).

    Rows: ``patch_id``, ``run``, ``t_start_ns``, ``t_end_ns``, ``distance_start_m``,
    ``distance_end_m``, ``n_imu``, ``n_wheel``, the features, ``valid_proprio`` (both sample
    counts >= ``config.patches.min_samples`` and every paper feature finite) and ``label`` (the
    run's label, else the majority ground-truth label over the patch, else None).

    Raises:
        DataError: the run has no IMU or no wheel data, or travels less than one patch.
    """
    cfg = config or FurrowConfig()
    veh, pcfg, fcfg = cfg.vehicle, cfg.patches, cfg.features
    if run.imu is None or run.wheels is None:
        raise DataError(
            f"run {run.name!r}: proprioceptive features need IMU and wheel data; it has "
            f"{', '.join(run.streams()) or 'neither'}"
        )
    imu, wheels = run.imu, run.wheels
    fs_imu = _rate_hz(imu.t_ns)
    R_body_imu = cfg.sensors.R_body_imu()
    accel = imu.accel_m_s2 @ R_body_imu.T
    gyro = imu.gyro_rad_s @ R_body_imu.T

    # travelled distance and patch boundaries
    if states is not None and states.position_xyz_m is not None:
        step = np.linalg.norm(np.diff(states.position_xyz_m, axis=0), axis=1)
        dist_t, dist = states.t_ns, np.concatenate([[0.0], np.cumsum(step)])
    else:
        speed = wheels.side_omega_rad_s().mean(axis=1) * veh.wheel_radius_m
        dist_t, dist = wheels.t_ns, travelled_distance_m(wheels.t_ns, speed)
    if dist[-1] < pcfg.travel_m:
        raise DataError(
            f"run {run.name!r}: travels {dist[-1]:.2f} m, less than one patch "
            f"({pcfg.travel_m} m); use a longer run or a smaller patches.travel_m"
        )
    bounds = patch_boundaries_ns(dist_t, dist, pcfg.travel_m)
    n_p = len(bounds) - 1
    gi = patch_index(imu.t_ns, bounds)
    gw = patch_index(wheels.t_ns, bounds)

    # attitude: the estimated tilt when given, else the low-passed accelerometer
    accel_lp = _lowpass(accel, fs_imu, fcfg.tilt_lowpass_hz)
    if states is not None and states.roll_pitch_rad is not None:
        tilt_imu = _interp(imu.t_ns, states.t_ns, states.roll_pitch_rad)
    else:
        tilt_imu = tilt_from_accel(accel_lp)
    tilt_wheel = _interp(wheels.t_ns, imu.t_ns, tilt_imu)

    feats: dict[str, np.ndarray] = {}
    feats.update(_motion_resistance_features(run, veh, fcfg, tilt_wheel, accel_lp, gw, n_p))
    feats.update(_fr_net_features(run, cfg, tilt_wheel, accel_lp, gw, n_p))
    feats.update(_slip_features(imu.t_ns, states, gi, n_p, fcfg.joint_patch_slip_sigma))

    # vibration: vertical acceleration with gravity removed through the attitude
    az = vertical_acceleration(accel, tilt_imu)
    st = grouped_stats(_lowpass(az, fs_imu, fcfg.az_lowpass_hz), gi, n_p)
    feats["az_rms_m_s2"], feats["az_std_m_s2"] = st["rms"], st["std"]
    channels = {"az": az, "ax": accel[:, 0], "ay": accel[:, 1]}
    channels.update({f"g{a}": gyro[:, k] for k, a in enumerate("xyz")})
    for ch in VIBRATION_CHANNELS:
        for k, band in enumerate(VIBRATION_BANDS_HZ):
            energy = grouped_stats(_bandpass(channels[ch], fs_imu, band) ** 2, gi, n_p)["mean"]
            feats[f"{ch}_band{k}_log"] = np.log10(np.maximum(energy, 1e-15))

    # turning: the mean body yaw rate (gyro z) over the patch (deg/s)
    yaw_rate = grouped_stats(gyro[:, 2], gi, n_p)["mean"]
    feats["turn_rate_deg_s"] = np.degrees(yaw_rate)
    n_imu = np.bincount(gi[gi >= 0], minlength=n_p)
    n_wheel = np.bincount(gw[gw >= 0], minlength=n_p)
    table = pd.DataFrame(
        {
            "patch_id": np.arange(n_p),
            "run": run.name,
            "t_start_ns": bounds[:-1],
            "t_end_ns": bounds[1:],
            "distance_start_m": np.arange(n_p) * pcfg.travel_m,
            "distance_end_m": np.arange(1, n_p + 1) * pcfg.travel_m,
            "n_imu": n_imu,
            "n_wheel": n_wheel,
            **feats,
        }
    )
    enough = (n_imu >= pcfg.min_samples) & (n_wheel >= pcfg.min_samples)
    table["valid_proprio"] = enough
    table["turning"] = np.abs(feats["turn_rate_deg_s"]) > pcfg.turning_rate_deg_s
    table["label"] = patch_labels(run, bounds)
    log.debug("run %r: %d proprio patches, %d flagged", run.name, n_p, int((~enough).sum()))
    return finalize_table(table)


def _motion_resistance_features(
    run: Run,
    veh: VehicleConfig,
    fcfg: FeatureConfig,
    tilt_wheel: np.ndarray,
    accel_lp: np.ndarray,
    gw: np.ndarray,
    n_p: int,
) -> dict[str, np.ndarray]:
    """Per-patch f_r (Eq. 13) for the whole vehicle and per side, three compensations."""
    wheels = run.wheels
    names = ["fr", "fr_std", "fr_uncomp", "fr_paper", "fr_extended", "current_std_a"]
    names += [f"{c}_{s}{u}" for s in ("left", "right") for c, u in (("fr", ""), ("fr", "_uncomp"))]
    names += ["current_left_a", "current_right_a"]
    if wheels.current_a is None:
        log.warning("run %r: no motor currents, motion resistance is NaN", run.name)
        return {c: np.full(n_p, np.nan) for c in names}
    cur_side = _side_torque_current(wheels.current_a)
    loads = wheel_loads(tilt_wheel[:, 0], tilt_wheel[:, 1], veh)
    load_side = np.column_stack([loads[:, 0] + loads[:, 1], loads[:, 2] + loads[:, 3]])
    uncomp_side = np.full_like(load_side, veh.weight_n / 2)
    # grade + inertial force m f_x, shared by the two sides, in motor amps
    per_amp = veh.gear_ratio * veh.torque_constant_nm_a / veh.wheel_radius_m
    fx = _interp(wheels.t_ns, run.imu.t_ns, accel_lp[:, 0])
    cur_ext = cur_side - (veh.mass_kg * fx / 2 / per_amp)[:, None]
    variants = {
        "none": (cur_side, uncomp_side),
        "paper": (cur_side, load_side),
        "extended": (cur_ext, load_side),
    }
    out: dict[str, np.ndarray] = {}
    for name, (cur, load) in variants.items():
        fr = motion_resistance(cur.sum(1), load.sum(1), veh)
        out["fr_uncomp" if name == "none" else f"fr_{name}"] = grouped_stats(fr, gw, n_p)["mean"]
    cur, load = variants[fcfg.load_compensation]
    st = grouped_stats(motion_resistance(cur.sum(1), load.sum(1), veh), gw, n_p)
    out["fr"], out["fr_std"] = st["mean"], st["std"]
    fr_side = motion_resistance(cur, load, veh)
    fr_side_uncomp = motion_resistance(cur_side, uncomp_side, veh)
    for k, side in enumerate(("left", "right")):
        out[f"fr_{side}"] = grouped_stats(fr_side[:, k], gw, n_p)["mean"]
        out[f"fr_{side}_uncomp"] = grouped_stats(fr_side_uncomp[:, k], gw, n_p)["mean"]
        out[f"current_{side}_a"] = grouped_stats(cur_side[:, k], gw, n_p)["mean"]
    out["current_std_a"] = grouped_stats(cur_side.sum(1), gw, n_p)["std"]
    return out


def _fr_net_features(
    run: Run,
    cfg: FurrowConfig,
    tilt_wheel: np.ndarray,
    accel_lp: np.ndarray,
    gw: np.ndarray,
    n_p: int,
) -> dict[str, np.ndarray]:
    """``fr_net``: Eq. 13's f_r from the motor current less the calibrated drivetrain loss
    current I0 + k |v| per side (v = omega r0, the sign of the rotation), with the configured
    load compensation; empty without a calibration's loss current or motor currents."""
    cal, veh = cfg.calibration, cfg.vehicle
    wheels = run.wheels
    if not cal.calibrated or cal.loss_current_a is None or wheels.current_a is None:
        return {}
    i0 = np.asarray(cal.loss_current_a, np.float64)
    k = np.asarray(cal.loss_current_a_per_m_s or [0.0, 0.0], np.float64)
    r0 = np.array(
        [
            cal.rolling_radius_left_m or veh.wheel_radius_m,
            cal.rolling_radius_right_m or veh.wheel_radius_m,
        ]
    )
    v = wheels.side_omega_rad_s() * r0
    loss = np.tanh(v / 0.02) * (i0 + k * np.abs(v))
    cur = _side_torque_current(wheels.current_a) - loss
    loads = wheel_loads(tilt_wheel[:, 0], tilt_wheel[:, 1], veh)
    load = loads.sum(axis=1)
    if cfg.features.load_compensation == "none":
        load = np.full(load.shape, veh.weight_n)
    if cfg.features.load_compensation == "extended":
        per_amp = veh.gear_ratio * veh.torque_constant_nm_a / veh.wheel_radius_m
        fx = _interp(wheels.t_ns, run.imu.t_ns, accel_lp[:, 0])
        cur = cur - (veh.mass_kg * fx / 2 / per_amp)[:, None]
    fr = motion_resistance(cur.sum(axis=1), load, veh)
    return {"fr_net": grouped_stats(fr, gw, n_p)["mean"]}


def _slip_features(
    imu_t_ns: np.ndarray,
    states: VehicleStates | None,
    gi: np.ndarray,
    n_p: int,
    joint_sigma: bool = False,
) -> dict[str, np.ndarray]:
    """Patch mean and std of the estimated slip (Eq. 22), time-weighted on the IMU clock."""
    if states is None or states.slip is None:
        return {}
    st = grouped_stats(_interp(imu_t_ns, states.t_ns, states.slip), gi, n_p)
    out = {"slip_mean": st["mean"], "slip_std": st["std"]}
    if states.slip_sigma is not None:
        sig = _interp(imu_t_ns, states.t_ns, states.slip_sigma)
        out["slip_sigma_mean"] = grouped_stats(sig, gi, n_p)["mean"]
    weights = None
    if joint_sigma and states.slip_sum_std is not None:
        weights = patch_mean_weights(imu_t_ns, states.t_ns, gi, n_p)
        s = states.slip_sum_std(weights)
        if s is not None:
            out["slip_sigma"] = np.asarray(s, np.float64)
    out.update(travel_reduction_columns(imu_t_ns, states, gi, n_p, out, weights))
    return out


def travel_reduction_columns(
    t_ns: np.ndarray,
    states: VehicleStates,
    gi: np.ndarray,
    n_p: int,
    slip: dict[str, np.ndarray],
    weights: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> dict[str, np.ndarray]:
    """The per-patch travel-reduction columns (module docstring) from the patch's slip
    columns ``slip`` (``slip_mean``, ``slip_sigma`` or ``slip_sigma_mean``), the keyframe
    states and the samples' patch index ``gi`` at ``t_ns``; the systematic part from the
    joint posterior when ``weights`` (patch mean weights) and the states carry it, else the
    patch mean of the keyframes' systematic sigmas (they are nearly constant)."""
    out: dict[str, np.ndarray] = {"travel_reduction": slip["slip_mean"]}
    total = slip.get("slip_sigma", slip.get("slip_sigma_mean"))
    if total is None:
        return out
    out["travel_reduction_std"] = total
    sys = None
    if weights is not None and states.slip_sum_sys_std is not None:
        sys = states.slip_sum_sys_std(weights)
    if sys is None and states.slip_sigma_sys is not None:
        sys = grouped_stats(_interp(t_ns, states.t_ns, states.slip_sigma_sys), gi, n_p)["mean"]
    if sys is not None:
        sys = np.minimum(np.asarray(sys, np.float64), total)
        out["travel_reduction_std_sys"] = sys
        out["travel_reduction_std_stat"] = np.sqrt(np.maximum(total**2 - sys**2, 0.0))
    if states.slip_eq22 is not None:
        out["slip_eq22"] = grouped_stats(_interp(t_ns, states.t_ns, states.slip_eq22), gi, n_p)[
            "mean"
        ]
    return out


def patch_mean_weights(
    t_ns: np.ndarray, t_kf_ns: np.ndarray, gi: np.ndarray, n_p: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per patch, the keyframes and weights w_k with patch mean = sum_k w_k x_k, where the
    patch mean is the mean over the samples at ``t_ns`` in the patch (``gi``, -1 outside) of
    x linearly interpolated between keyframes (held beyond the ends), as slip_mean is."""
    t0 = t_kf_ns[0]
    q = (np.asarray(t_ns) - t0).astype(np.float64)
    tk = (np.asarray(t_kf_ns) - t0).astype(np.float64)
    n = tk.size
    j = np.clip(np.searchsorted(tk, q, side="right") - 1, 0, max(n - 2, 0))
    tau = np.clip((q - tk[j]) / np.maximum(tk[np.minimum(j + 1, n - 1)] - tk[j], 1e-9), 0, 1)
    inside = gi >= 0
    g = np.concatenate([gi[inside], gi[inside]])
    k = np.concatenate([j[inside], np.minimum(j[inside] + 1, n - 1)])
    w = np.concatenate([1.0 - tau[inside], tau[inside]])
    key = g.astype(np.int64) * n + k
    uk, inv = np.unique(key, return_inverse=True)
    sums = np.bincount(inv, weights=w)
    counts = np.bincount(gi[inside], minlength=n_p).astype(np.float64)
    pg, pk = uk // n, uk % n
    out: list[tuple[np.ndarray, np.ndarray]] = []
    starts = np.searchsorted(pg, np.arange(n_p + 1))
    for p in range(n_p):
        a, b = starts[p], starts[p + 1]
        out.append((pk[a:b], sums[a:b] / counts[p] if counts[p] > 0 else sums[a:b]))
    return out


def patch_labels(run: Run, bounds: np.ndarray) -> np.ndarray:
    """The run's label, else the majority ground-truth label per patch, else None."""
    n_p = len(bounds) - 1
    if run.label is not None:
        return np.full(n_p, run.label, dtype=object)
    gt = run.ground_truth
    if gt is None or gt.labels is None:
        return np.full(n_p, None, dtype=object)
    g = patch_index(gt.t_ns, bounds)
    out = np.full(n_p, None, dtype=object)
    df = pd.DataFrame({"g": g, "label": gt.labels})
    df = df[df["g"] >= 0]
    if len(df):
        major = df.groupby("g")["label"].agg(lambda s: s.value_counts().index[0])
        out[major.index.to_numpy()] = major.to_numpy()
    return out
