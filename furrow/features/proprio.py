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
classifier bench: see its docstring. The ``proprio_dist`` set (:data:`PROPRIO_DIST_FEATURES`)
holds its vibration per metre of travel instead of per second (:func:`spatial_band_energies`),
so that the same ground gives the same values at any speed; the heading relative to furrows
is not among them (no map or texture gives it on the proprio path).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import signal
from scipy.interpolate import CubicSpline

from furrow.config import FeatureConfig, FurrowConfig, PatchConfig, VehicleConfig
from furrow.errors import DataError, NoPatchError
from furrow.estimation.attitude import tilt_from_accel
from furrow.estimation.load import motion_resistance, wheel_loads
from furrow.features.sets import (
    PROPRIO_DIST_FEATURES,
    PROPRIO_EXT_FEATURES,
    PROPRIO_FEATURES,
    SPATIAL_BANDS_CYC_M,
    SPATIAL_STEP_M,
    VIBRATION_BANDS_HZ,
    VIBRATION_CHANNELS,
)
from furrow.features.table import finalize_table
from furrow.streams import Run

__all__ = [
    "PROPRIO_DIST_FEATURES",
    "PROPRIO_EXT_FEATURES",
    "PROPRIO_FEATURES",
    "VIBRATION_BANDS_HZ",
    "VIBRATION_CHANNELS",
    "PatchSpans",
    "VehicleStates",
    "grouped_stats",
    "interval_index",
    "patch_spans",
    "patch_index",
    "patch_boundaries_ns",
    "proprio_feature_table",
    "travelled_distance_m",
    "vertical_acceleration",
]

log = logging.getLogger(__name__)

GRAVITY_M_S2 = 9.80665

MIN_IMU_RATE_HZ = 10.0
"""Slowest IMU the proprioceptive features accept (the a_z low-pass is at 2 Hz)."""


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


def _bandpass(
    x: np.ndarray, fs_hz: float, band: tuple[float, float], padlen: int | None = None
) -> np.ndarray:
    lo, hi = band[0], min(band[1], 0.49 * fs_hz)
    if lo >= hi or len(x) < 32:
        return np.full_like(x, np.nan)
    sos = signal.butter(4, [lo, hi], btype="band", fs=fs_hz, output="sos")
    pad = min(len(x) - 1, 3 * 18) if padlen is None else padlen
    return signal.sosfiltfilt(sos, x, padlen=pad)


MIN_SPEED_M_S = 0.05
"""Slowest travel speed the per-metre features normalise by (below it, a sample is not used)."""


def spatial_band_energies(
    x: np.ndarray,
    distance_m: np.ndarray,
    speed_m_s: np.ndarray,
    power: int,
    start_m: np.ndarray,
    end_m: np.ndarray,
    bands_cyc_m: tuple[tuple[float, float], ...] = SPATIAL_BANDS_CYC_M,
    step_m: float = SPATIAL_STEP_M,
    sample_rate_hz: float | None = None,
) -> np.ndarray:
    """(P, B) log10 mean square over each patch of ``x`` per metre of travel, over the
    patch's mean speed to the ``power``.

    ``x`` (N,) a signal sampled where the travelled distance is ``distance_m`` (non-decreasing,
    m) at the speed ``speed_m_s`` (m/s); samples slower than :data:`MIN_SPEED_M_S` are dropped.
    The rest is resampled every ``step_m`` of travel (cubic spline), band-passed to each band of
    ``bands_cyc_m`` (cycles/m, 4th-order Butterworth, zero phase) and squared; row p is the
    mean over the grid points in [``start_m[p]``, ``end_m[p]``) divided by v_p^(2 power), v_p
    the patch's mean speed. With ``power`` 2 for an acceleration (a rigid wheel at speed v
    turns the profile h(x) into v^2 h''(x): the value is that of h'', in 1/m^2 squared) and 1
    for an angular rate (rad/m), the same ground gives the same values at any speed that the
    IMU rate resolves (``step_m`` and the bands below v / (2 f_IMU)). The speed divides the
    patch's energy, not each sample, so that starting and stopping cannot blow a sample up.
    NaN for a patch with no grid point, and, given the signal's ``sample_rate_hz``, for a band
    whose upper edge the samples do not resolve at the patch's speed (v_p > f / (2 h)).
    """
    d = np.asarray(distance_m, np.float64)
    v = np.abs(np.asarray(speed_m_s, np.float64))
    xs = np.asarray(x, np.float64)
    keep = np.isfinite(xs) & (v >= MIN_SPEED_M_S)
    keep[1:] &= np.diff(d) > 0
    a, b = np.asarray(start_m, np.float64), np.asarray(end_m, np.float64)
    out = np.full((a.size, len(bands_cyc_m)), np.nan)
    if keep.sum() < 32 or a.size == 0:
        return out
    grid = np.arange(d[keep][0], d[keep][-1], step_m)
    if grid.size < 32:
        return out
    # a cubic spline: linear interpolation damps the short waves (to 0.75 in amplitude at 0.3
    # cycles per sample), and they are what tells gravel from a dirt road
    xg = CubicSpline(d[keep], xs[keep])(grid)
    g = interval_index(grid, a, b)
    v_patch = grouped_stats(np.interp(grid, d[keep], v[keep]), g, a.size)["mean"]
    scale = np.maximum(v_patch, MIN_SPEED_M_S) ** (2 * power)
    for k, band in enumerate(bands_cyc_m):
        # padded over two of the band's longest wavelengths: a shorter pad leaves a filter
        # transient at the run's ends that leaks the strong short waves into the long bands
        pad = min(xg.size - 1, int(2.0 / (band[0] * step_m)))
        e = _bandpass(xg, 1.0 / step_m, band, pad) ** 2
        out[:, k] = np.log10(np.maximum(grouped_stats(e, g, a.size)["mean"] / scale, 1e-15))
        if sample_rate_hz is not None:
            out[v_patch > sample_rate_hz / (2.0 * band[1]), k] = np.nan
    return out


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


def side_torque_current(current_a: np.ndarray) -> np.ndarray:
    """(N, 2) current driving each side: the side motor's current (2 columns) or the sum of
    the side's two wheel motors (4 columns, order FL, RL, FR, RR)."""
    if current_a.shape[1] == 2:
        return current_a
    return np.column_stack([current_a[:, 0] + current_a[:, 1], current_a[:, 2] + current_a[:, 3]])


@dataclass(frozen=True)
class PatchSpans:
    """The rows of a FeatureTable before their features: time spans (int64 ns, start
    inclusive, end exclusive), the travelled distance at each end (m), the kind (``travel``:
    a patch of ``patches.travel_m``; ``time``: a window of ``patches.window_s``) and the
    layer of each row (rows of one layer are disjoint, so each sample falls in at most one of
    them; overlapping windows go to different layers)."""

    t_start_ns: np.ndarray
    t_end_ns: np.ndarray
    distance_start_m: np.ndarray
    distance_end_m: np.ndarray
    kind: np.ndarray
    layer: np.ndarray

    def __len__(self) -> int:
        return int(self.t_start_ns.size)


def interval_index(t_ns: np.ndarray, start_ns: np.ndarray, end_ns: np.ndarray) -> np.ndarray:
    """Row of each timestamp among disjoint intervals sorted by start: k when
    start[k] <= t < end[k], else -1 (for contiguous intervals, :func:`patch_index`)."""
    t = np.asarray(t_ns)
    idx = np.searchsorted(start_ns, t, side="right") - 1
    ok = idx >= 0
    ok[ok] = t[ok] < np.asarray(end_ns)[idx[ok]]
    return np.where(ok, idx, -1)


def _still_spans(t_ns: np.ndarray, dist: np.ndarray, window_s: float, speed: float) -> list:
    """(t_a, t_b) spans (ns) of at least ``window_s`` where the mean travel speed over a
    centred window of ``window_s`` is below ``speed`` (standing, or turning on the spot)."""
    t = (np.asarray(t_ns, np.int64) - int(t_ns[0])) * 1e-9
    h = window_s / 2
    rate = (np.interp(t + h, t, dist) - np.interp(t - h, t, dist)) / (
        np.minimum(t + h, t[-1]) - np.maximum(t - h, t[0]) + 1e-12
    )
    still = rate < speed
    edges = np.flatnonzero(np.diff(np.r_[0, still.astype(np.int8), 0]))
    spans = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ta, tb = int(t_ns[a]), int(t_ns[b - 1])
        if (tb - ta) * 1e-9 >= window_s:
            spans.append((ta, tb))
    return spans


def patch_spans(t_ns: np.ndarray, distance_m: np.ndarray, patches: PatchConfig) -> PatchSpans:
    """Cut a run into rows by ``patches.mode`` from the cumulative travelled distance
    ``distance_m`` at ``t_ns``: ``travel``, a patch each ``travel_m`` (a last partial one is
    not a patch); ``time``, windows of ``window_s`` every ``window_s (1 - window_overlap)``
    over the whole run; ``auto``, windows over the spans where the vehicle stands or turns on
    the spot (mean travel speed over a window below ``still_speed_m_s``, for at least one
    window) and travel patches over the rest, counted afresh in each moving stretch."""
    t = np.asarray(t_ns, np.int64)
    d = np.asarray(distance_m, np.float64)
    w_ns = int(round(patches.window_s * 1e9))
    step_ns = max(1, int(round(w_ns * (1 - patches.window_overlap))))
    n_layers = int(np.ceil(w_ns / step_ns - 1e-9))
    rows: list[tuple[int, int, str, int]] = []

    def windows(ta: int, tb: int) -> None:
        starts = np.arange(ta, tb - w_ns + 1, step_ns, dtype=np.int64)
        rows.extend(
            (int(s0), int(s0) + w_ns, "time", 1 + j % n_layers) for j, s0 in enumerate(starts)
        )

    def travel(i0: int, i1: int) -> None:  # samples i0..i1 inclusive
        if i1 - i0 < 1 or d[i1] - d[i0] < patches.travel_m:
            return
        b = patch_boundaries_ns(t[i0 : i1 + 1], d[i0 : i1 + 1] - d[i0], patches.travel_m)
        rows.extend((int(b[k]), int(b[k + 1]), "travel", 0) for k in range(len(b) - 1))

    if patches.mode == "travel":
        travel(0, t.size - 1)
    elif patches.mode == "time":
        windows(int(t[0]), int(t[-1]))
    else:
        i = 0
        for ta, tb in _still_spans(t, d, patches.window_s, patches.still_speed_m_s):
            ia, ib = np.searchsorted(t, ta), np.searchsorted(t, tb)
            travel(i, int(ia))
            windows(ta, tb)
            i = int(ib)
        travel(i, t.size - 1)
    rows.sort(key=lambda r: (r[0], r[1]))
    t0 = np.array([r[0] for r in rows], np.int64)
    t1 = np.array([r[1] for r in rows], np.int64)
    tf = (t - t[0]).astype(np.float64)
    d0 = np.interp((t0 - t[0]).astype(np.float64), tf, d) if rows else np.zeros(0)
    d1 = np.interp((t1 - t[0]).astype(np.float64), tf, d) if rows else np.zeros(0)
    kind = np.array([r[2] for r in rows], dtype=object)
    if patches.mode == "travel":  # exact multiples of travel_m, as the patches are cut
        k = np.arange(len(rows))
        d0, d1 = k * patches.travel_m, (k + 1) * patches.travel_m
    return PatchSpans(t0, t1, d0, d1, kind, np.array([r[3] for r in rows], np.int64))


def proprio_feature_table(
    run: Run, config: FurrowConfig | None = None, states: VehicleStates | None = None
) -> pd.DataFrame:
    """The proprioceptive FeatureTable of one run: one row per patch of
    ``config.patches.travel_m`` travelled, or per time window (``config.patches.mode``, see
    :func:`patch_spans`); see the module docstring for every column.

    Rows: ``patch_id``, ``run``, ``t_start_ns``, ``t_end_ns``, ``patch_kind`` (``travel`` or
    ``time``), ``distance_start_m``, ``distance_end_m``, ``n_imu``, ``n_wheel``, the
    features, ``valid_proprio`` (both sample counts >= ``config.patches.min_samples`` and
    every paper feature finite) and ``label`` (the run's label, else the majority
    ground-truth label over the patch, else None).

    In a time window the features that need travel are NaN: the slip; and f_r of a side
    whose mean wheel speed over the window is below ``patches.still_speed_m_s`` (a standing
    side's current says nothing about rolling resistance), and the vehicle's f_r then too.
    A window's side current counts in the direction its wheels turn (a spin on the spot
    drives one side backwards).

    Raises:
        DataError: the run has no IMU or no wheel data.
        NoPatchError: it gives no patch (travels less than one, and no time window fits).
    """
    cfg = config or FurrowConfig()
    veh, pcfg, fcfg = cfg.vehicle, cfg.patches, cfg.features
    if run.imu is None or run.wheels is None:
        raise DataError(
            f"run {run.name!r}: proprioceptive features need IMU and wheel data; it has "
            f"{', '.join(run.streams()) or 'neither'}"
        )
    imu, wheels = run.imu, run.wheels
    fs_imu = _rate_hz(imu.t_ns) if len(imu) > 1 else 0.0
    if fs_imu < MIN_IMU_RATE_HZ:
        raise DataError(
            f"run {run.name!r}: the IMU runs at {fs_imu:.1f} Hz; terrain features need "
            f">= {MIN_IMU_RATE_HZ:g} Hz (the vibration bands want 50 Hz): record it faster"
        )
    R_body_imu = cfg.sensors.R_body_imu()
    accel = imu.accel_m_s2 @ R_body_imu.T
    gyro = imu.gyro_rad_s @ R_body_imu.T

    # travelled distance and the patches / windows
    if states is not None and states.position_xyz_m is not None:
        step = np.linalg.norm(np.diff(states.position_xyz_m, axis=0), axis=1)
        dist_t, dist = states.t_ns, np.concatenate([[0.0], np.cumsum(step)])
    else:
        speed = wheels.side_omega_rad_s().mean(axis=1) * veh.wheel_radius_m
        dist_t, dist = wheels.t_ns, travelled_distance_m(wheels.t_ns, speed)
    spans = patch_spans(dist_t, dist, pcfg)
    if len(spans) == 0:
        hint = (
            "use a longer run or a smaller patches.travel_m"
            + (", or patches.mode: auto for time windows" if pcfg.mode == "travel" else "")
            if pcfg.mode != "time"
            else f"it is shorter than one window ({pcfg.window_s} s)"
        )
        raise NoPatchError(
            f"run {run.name!r}: travels {dist[-1]:.2f} m, less than one patch "
            f"({pcfg.travel_m} m); {hint}"
        )
    n_p = len(spans)

    # attitude: the estimated tilt when given, else the low-passed accelerometer
    accel_lp = _lowpass(accel, fs_imu, fcfg.tilt_lowpass_hz)
    if states is not None and states.roll_pitch_rad is not None:
        tilt_imu = _interp(imu.t_ns, states.t_ns, states.roll_pitch_rad)
    else:
        tilt_imu = tilt_from_accel(accel_lp)
    tilt_wheel = _interp(wheels.t_ns, imu.t_ns, tilt_imu)

    # per-sample signals, filtered once over the whole run
    az = vertical_acceleration(accel, tilt_imu)
    az_lp = _lowpass(az, fs_imu, fcfg.az_lowpass_hz)
    channels = {"az": az, "ax": accel[:, 0], "ay": accel[:, 1]}
    channels.update({f"g{a}": gyro[:, k] for k, a in enumerate("xyz")})
    bands = {
        f"{ch}_band{k}_log": _bandpass(channels[ch], fs_imu, band) ** 2
        for ch in VIBRATION_CHANNELS
        for k, band in enumerate(VIBRATION_BANDS_HZ)
    }
    dbands = _distance_bands(channels, imu.t_ns, dist_t, dist, spans)
    loss = drivetrain_loss_current(run, cfg)
    series = {
        kind: _motion_resistance_series(run, veh, fcfg, tilt_wheel, accel_lp, kind == "time", loss)
        for kind in sorted(set(spans.kind))
    }
    side_speed = np.abs(wheels.side_omega_rad_s()) * veh.wheel_radius_m
    # samples where the vehicle stands: left out of a travel patch's statistics
    still_w = still_i = None
    if fcfg.standing_excluded:
        still_w = side_speed.mean(axis=1) < pcfg.still_speed_m_s
        still_i = _interp(imu.t_ns, wheels.t_ns, still_w.astype(np.float64)) > 0.5

    feats: dict[str, np.ndarray] = {}
    n_imu = np.zeros(n_p, np.int64)
    n_wheel = np.zeros(n_p, np.int64)
    for kind, layer in sorted(set(zip(spans.kind, spans.layer, strict=True))):
        rows = np.flatnonzero((spans.kind == kind) & (spans.layer == layer))
        a, b = spans.t_start_ns[rows], spans.t_end_ns[rows]
        gi, gw = interval_index(imu.t_ns, a, b), interval_index(wheels.t_ns, a, b)
        m = rows.size
        # the samples of the statistics: in a travel patch, those where the vehicle moves
        gi_s, gw_s = gi, gw
        if kind != "time" and still_w is not None:
            gi_s, gw_s = _moving_only(gi, still_i, m), _moving_only(gw, still_w, m)
        part = _aggregate_motion_resistance(series[kind], gw_s, m)
        # turning: the mean body yaw rate (gyro z) over the row (deg/s)
        part["turn_rate_deg_s"] = np.degrees(grouped_stats(gyro[:, 2], gi, m)["mean"])
        if kind == "time":
            moving = (
                np.column_stack([grouped_stats(side_speed[:, k], gw, m)["mean"] for k in range(2)])
                >= pcfg.still_speed_m_s
            )
            _mask_standing_sides(part, moving)
            slip = _slip_features(imu.t_ns, states, gi, m, False)
            part.update({k: np.full(m, np.nan) for k in slip})  # slip needs travel
        else:
            part.update(_slip_features(imu.t_ns, states, gi, m, fcfg.joint_patch_slip_sigma))
        st = grouped_stats(az_lp, gi_s, m)
        part["az_rms_m_s2"], part["az_std_m_s2"] = st["rms"], st["std"]
        for name, energy in bands.items():
            part[name] = np.log10(np.maximum(grouped_stats(energy, gi_s, m)["mean"], 1e-15))
        for name, v in part.items():
            feats.setdefault(name, np.full(n_p, np.nan))[rows] = v
        n_imu[rows] = np.bincount(gi[gi >= 0], minlength=m)
        n_wheel[rows] = np.bincount(gw[gw >= 0], minlength=m)

    feats.update(dbands)
    table = pd.DataFrame(
        {
            "patch_id": np.arange(n_p),
            "run": run.name,
            "t_start_ns": spans.t_start_ns,
            "t_end_ns": spans.t_end_ns,
            "patch_kind": spans.kind,
            "distance_start_m": spans.distance_start_m,
            "distance_end_m": spans.distance_end_m,
            "n_imu": n_imu,
            "n_wheel": n_wheel,
            **feats,
        }
    )
    enough = (n_imu >= pcfg.min_samples) & (n_wheel >= pcfg.min_samples)
    table["valid_proprio"] = enough
    # a time window is not a turning patch: spinning on the spot is what it is cut for, and
    # leaving it out of proprio training would leave such runs nothing under mode auto
    table["turning"] = (np.abs(feats["turn_rate_deg_s"]) > pcfg.turning_rate_deg_s) & (
        spans.kind != "time"
    )
    table["label"] = span_labels(run, spans)
    log.debug("run %r: %d proprio patches, %d flagged", run.name, n_p, int((~enough).sum()))
    return finalize_table(table)


def _moving_only(group: np.ndarray, still: np.ndarray, n_p: int) -> np.ndarray:
    """``group`` (each sample's patch or -1) with the ``still`` samples set to -1, except in
    a patch that would keep fewer than 2 samples (it keeps them all)."""
    out = np.where(still, -1, group)
    kept = np.bincount(out[out >= 0], minlength=n_p)
    thin = np.flatnonzero(kept < 2)
    if thin.size:
        back = np.isin(group, thin)
        out[back] = group[back]
    return out


def _distance_bands(
    channels: dict[str, np.ndarray],
    t_imu_ns: np.ndarray,
    dist_t_ns: np.ndarray,
    dist_m: np.ndarray,
    spans: PatchSpans,
) -> dict[str, np.ndarray]:
    """The ``{ch}_dband{k}_log`` columns (:data:`PROPRIO_DIST_FEATURES`) of the travel rows of
    ``spans`` from the IMU ``channels``; NaN in time windows."""
    d = _interp(t_imu_ns, dist_t_ns, np.asarray(dist_m, np.float64))
    t_s = (t_imu_ns - t_imu_ns[0]) * 1e-9
    fs = _rate_hz(t_imu_ns)
    v = _lowpass(np.gradient(d, t_s), fs, 1.0)  # the speed, smooth against sampling jitter
    rows = np.flatnonzero(spans.kind == "travel")
    n = len(spans)
    out = {
        f"{ch}_dband{k}_log": np.full(n, np.nan)
        for ch in VIBRATION_CHANNELS
        for k in range(len(SPATIAL_BANDS_CYC_M))
    }
    if rows.size == 0:
        return out
    a, b = spans.distance_start_m[rows], spans.distance_end_m[rows]
    order = np.argsort(a, kind="stable")
    for ch in VIBRATION_CHANNELS:
        power = 1 if ch.startswith("g") else 2
        e = spatial_band_energies(channels[ch], d, v, power, a[order], b[order], sample_rate_hz=fs)
        for k in range(e.shape[1]):
            out[f"{ch}_dband{k}_log"][rows[order]] = e[:, k]
    return out


_FR_VEHICLE = ("fr", "fr_std", "fr_uncomp", "fr_paper", "fr_extended", "fr_net")


def _mask_standing_sides(part: dict[str, np.ndarray], moving: np.ndarray) -> None:
    """NaN the f_r of each window side that stands (``moving`` (m, 2)), and the vehicle's f_r
    where either side stands."""
    for k, side in enumerate(("left", "right")):
        for name in (f"fr_{side}", f"fr_{side}_uncomp"):
            if name in part:
                part[name] = np.where(moving[:, k], part[name], np.nan)
    both = moving.all(axis=1)
    for name in _FR_VEHICLE:
        if name in part:
            part[name] = np.where(both, part[name], np.nan)


def _motion_resistance_series(
    run: Run,
    veh: VehicleConfig,
    fcfg: FeatureConfig,
    tilt_wheel: np.ndarray,
    accel_lp: np.ndarray,
    directional: bool = False,
    loss_a: np.ndarray | None = None,
) -> dict[str, np.ndarray] | None:
    """Per wheel sample: f_r (Eq. 13) of the whole vehicle and per side with the three
    compensations, and the side currents; None without currents. ``directional``: each
    side's current is taken in the direction that side's wheels turn (time windows).
    ``loss_a`` (N, 2), the drivetrain's loss current per side (:func:`drivetrain_loss_current`),
    adds ``fr_net``: the configured compensation's f_r with the loss taken off first."""
    wheels = run.wheels
    if wheels.current_a is None:
        log.warning("run %r: no motor currents, motion resistance is NaN", run.name)
        return None
    cur_side = side_torque_current(wheels.current_a)
    sign = np.where(wheels.side_omega_rad_s() < 0, -1.0, 1.0) if directional else 1.0
    cur_side = cur_side * sign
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
        out["fr_uncomp" if name == "none" else f"fr_{name}"] = fr
    cur, load = variants[fcfg.load_compensation]
    out["fr"] = motion_resistance(cur.sum(1), load.sum(1), veh)
    if loss_a is not None:
        out["fr_net"] = motion_resistance((cur - loss_a * sign).sum(1), load.sum(1), veh)
    fr_side = motion_resistance(cur, load, veh)
    fr_side_uncomp = motion_resistance(cur_side, uncomp_side, veh)
    for k, side in enumerate(("left", "right")):
        out[f"fr_{side}"] = fr_side[:, k]
        out[f"fr_{side}_uncomp"] = fr_side_uncomp[:, k]
        out[f"current_{side}_a"] = cur_side[:, k]
    out["current_total_a"] = cur_side.sum(1)
    return out


def _aggregate_motion_resistance(
    series: dict[str, np.ndarray] | None, gw: np.ndarray, n_p: int
) -> dict[str, np.ndarray]:
    """Per-patch means of the f_r series (and the std of the vehicle f_r and of the total
    current) over the wheel samples grouped by ``gw``; NaN without currents."""
    names = ["fr", "fr_std", "fr_uncomp", "fr_paper", "fr_extended", "current_std_a"]
    names += [f"{c}_{s}{u}" for s in ("left", "right") for c, u in (("fr", ""), ("fr", "_uncomp"))]
    names += ["current_left_a", "current_right_a"]
    if series is None:
        return {c: np.full(n_p, np.nan) for c in names}
    out: dict[str, np.ndarray] = {}
    for name in ("fr_uncomp", "fr_paper", "fr_extended"):
        out[name] = grouped_stats(series[name], gw, n_p)["mean"]
    st = grouped_stats(series["fr"], gw, n_p)
    out["fr"], out["fr_std"] = st["mean"], st["std"]
    for side in ("left", "right"):
        for name in (f"fr_{side}", f"fr_{side}_uncomp", f"current_{side}_a"):
            out[name] = grouped_stats(series[name], gw, n_p)["mean"]
    out["current_std_a"] = grouped_stats(series["current_total_a"], gw, n_p)["std"]
    if "fr_net" in series:
        out["fr_net"] = grouped_stats(series["fr_net"], gw, n_p)["mean"]
    return out


def drivetrain_loss_current(run: Run, cfg: FurrowConfig) -> np.ndarray | None:
    """(N, 2) the calibrated drivetrain loss current per side at the wheel samples (A),
    tanh(v / 2 cm/s) (I0 + k |v|) with v = omega r0, signed with the rotation; None without a
    calibration's loss current or motor currents."""
    cal, veh = cfg.calibration, cfg.vehicle
    wheels = run.wheels
    if not cal.calibrated or cal.loss_current_a is None or wheels.current_a is None:
        return None
    i0 = np.asarray(cal.loss_current_a, np.float64)
    k = np.asarray(cal.loss_current_a_per_m_s or [0.0, 0.0], np.float64)
    r0 = np.array(
        [
            cal.rolling_radius_left_m or veh.wheel_radius_m,
            cal.rolling_radius_right_m or veh.wheel_radius_m,
        ]
    )
    v = wheels.side_omega_rad_s() * r0
    return np.tanh(v / 0.02) * (i0 + k * np.abs(v))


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


def span_labels(run: Run, spans: PatchSpans) -> np.ndarray:
    """:func:`patch_labels` for the rows of :func:`patch_spans` (layer by layer)."""
    out = np.full(len(spans), None, dtype=object)
    if run.label is not None:
        out[:] = run.label
        return out
    gt = run.ground_truth
    if gt is None or gt.labels is None:
        return out
    for layer in np.unique(spans.layer):
        rows = np.flatnonzero(spans.layer == layer)
        g = interval_index(gt.t_ns, spans.t_start_ns[rows], spans.t_end_ns[rows])
        df = pd.DataFrame({"g": g, "label": gt.labels})
        df = df[df["g"] >= 0]
        if len(df):
            major = df.groupby("g")["label"].agg(lambda s: s.value_counts().index[0])
            out[rows[major.index.to_numpy()]] = major.to_numpy()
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
