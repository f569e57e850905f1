"""``furrow calibrate``: the vehicle's zero condition from reference runs on hard ground.

Travel reduction (ASABE S296) is measured against the zero-condition rolling radius r0: the
travel per radian of wheel rotation on a hard surface with no drawbar pull. A loaded
pneumatic tyre rolls 0.5-3 % below its undeformed radius, more than the whole range of slip
between the paper's terrains (0.21-0.57 %), so without r0 a travel reduction has no scale.
From one or more reference runs (straight legs and gentle turns on concrete or asphalt) this
module estimates, with a joint covariance:

- rho_left, rho_right: each side's r0 = (1 + rho) x ``vehicle.wheel_radius_m``. The mean
  rho from the straight legs against an absolute reference: RTK GNSS (the fixes' along-track
  position against the counted travel, generalised least squares with the receiver's white
  noise and a Gauss-Markov drift), or a surveyed straight distance (``distance_m``: each
  straight leg drives it). The side difference from the wheels' travel difference against
  the gyro's heading change over 1-s windows, which also gives the effective track (the
  skid-steer yaw-rate scale).
- lambda: the VO's scale, true camera translation = (1 + lambda) x the VO's: the ratio of
  VO to wheel travel on the legs (relative), made absolute by rho when the reference is.
  Without an absolute reference but with stereo, only the ratio (the file says so).
- the stereo rig's disparity offset: the VO's estimate on the reference runs (combined by
  inverse variance), after which each run's VO runs again with the offset held at it, so that
  lambda is the scale of the VO every field run uses (``CalibrationConfig.vo_settings``: the
  offset held fixed, not estimated again on each ground, where it moved with the texture).
- the drivetrain's loss current per side against wheel speed: what the motors draw on the
  hard straight legs beyond the rolling resistance of the hard surface
  (``calibration.hard_surface_fr``) and the grade and inertia, so that motion resistance can
  be given net of it (``fr_net``).

The result is a config overlay (``calibration:``, loadable with ``-c`` beside other
overlays) plus ``calibration.html``. A run that cannot serve is refused with one line saying
why: too little straight travel, no absolute reference, residuals too large, ground not hard.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.config import CalibrationConfig, CalibrationRunRecord, FurrowConfig
from furrow.errors import FurrowError

__all__ = [
    "HARD_SURFACES",
    "CalibrationError",
    "CalibrationResult",
    "calibrate",
    "write_calibration",
]

log = logging.getLogger(__name__)

HARD_SURFACES = ("concrete", "asphalt", "pavement", "paved", "tarmac", "hard")
"""Surface names accepted as the zero condition's hard ground (case-insensitive)."""
MIN_STRAIGHT_M = 20.0
"""Least straight travel of the reference runs together (m)."""
STRAIGHT_YAW_RATE_DEG_S = 2.0
MIN_LEG_M = 3.0
MIN_SPEED_M_S = 0.1
MAX_LEG_RESIDUAL_M = 0.10
"""Largest RMS of a leg's GNSS residuals about the fit: beyond it the fixes are not RTK grade
(or the wheels slipped), and the calibration would be as poor as they are."""
MAX_LEG_RATIO_SPREAD = 0.005
"""Largest spread (std) of the per-leg travel ratios: soft ground slips unevenly."""
RTK_MAX_SIGMA_M = 0.10
GNSS_DRIFT_SIGMA_M = 0.01
GNSS_DRIFT_CORR_S = 30.0
"""RTK fixed solutions wander by about 1 cm over tens of seconds (multipath): a Gauss-Markov
error beside the white noise the receiver reports (receiver datasheets: 1 cm + 1 ppm)."""
VO_RATIO_SIGMA_FLOOR = 2e-4


class CalibrationError(FurrowError):
    """A reference run cannot serve for calibration (the message says why and what to do)."""


@dataclass
class _RunData:
    name: str
    path: Path | str  # the file read, or where a run given in memory came from
    checksum: str | None
    t_s: np.ndarray  # wheel sample times, s from the run start
    count_side_m: np.ndarray  # (N, 2) cumulative omega r per side
    count_flat_m: np.ndarray  # (N,) cumulative mean travel projected on the horizontal
    yaw_rad: np.ndarray  # (N,) integrated gyro yaw at the wheel times
    pitch_rad: np.ndarray  # (N,)
    current_side_a: np.ndarray | None  # (N, 2)
    speed_side_m_s: np.ndarray  # (N, 2)
    accel_x_m_s2: np.ndarray  # (N,) low-passed forward specific force
    legs: list[tuple[int, int]]  # wheel-sample index spans of straight legs
    gyro_bias_known: bool = False
    gnss: Any = None
    t0_ns: int = 0
    vo_t_s: np.ndarray | None = None
    vo_xyz_m: np.ndarray | None = None
    vo_segment: np.ndarray | None = None  # (M,) the VO's segment per keyframe
    vo: Any = None  # the VOResult the three above come from
    stereo: Any = None  # the run's StereoSequence, for the VO's second pass
    surface: str | None = None


@dataclass
class CalibrationResult:
    """What ``furrow calibrate`` found: the overlay section, the per-leg table (one row per
    straight leg and run: reference length, each side's and the VO's travel, residuals) and
    the per-window table of the side difference and track fit."""

    calibration: CalibrationConfig
    legs: pd.DataFrame
    notes: list[str] = field(default_factory=list)

    def overlay(self) -> dict[str, Any]:
        """The config overlay: ``{"calibration": {...}}`` (JSON-able)."""
        return {"calibration": self.calibration.model_dump(mode="json")}


def calibrate(
    paths: Sequence[str | Path],
    config: FurrowConfig | None = None,
    distance_m: float | None = None,
    distance_sigma_m: float = 0.01,
    surface: str | None = None,
    progress: Callable[[str], None] | None = None,
    vo_results: Sequence[Any] | None = None,
) -> CalibrationResult:
    """Calibrate the zero condition from the reference runs at ``paths`` (or Run objects;
    see the module docstring). ``distance_m``: a surveyed straight distance every straight
    leg drives (the absolute reference when the runs have no RTK GNSS), known to
    ``distance_sigma_m``.
    ``surface``: the ground's name when the runs do not carry a terrain label.
    ``vo_results``: the runs' VO (furrow.estimation.vo.VOResult, one per run, None where
    there is none) when it was computed already; else VO runs on each run's stereo.

    Raises:
        CalibrationError: a run cannot serve (too short, no absolute reference, residuals too
            large, not hard ground), or none is given.
        ReaderError / DataError: a run cannot be read.
    """
    from furrow import __version__

    cfg = config or FurrowConfig()
    say = progress or (lambda msg: None)
    if not paths:
        raise CalibrationError("calibrate: no reference run given; name one or more runs")
    data = []
    from furrow.io import read_runs
    from furrow.streams import Run

    vos = list(vo_results) if vo_results is not None else [None] * len(paths)
    for p, vo in zip(paths, vos, strict=True):
        say(f"reading {getattr(p, 'name', p)}")
        runs = [p] if isinstance(p, Run) else read_runs(Path(p), cfg)
        for run in runs:  # a folder may hold several runs (imu_N / pro_N pairs)
            data.append(_prepare(run, cfg, surface, distance_m is not None, vo))
    straight = sum(_straight_m(d) for d in data)
    if straight < MIN_STRAIGHT_M:
        names = ", ".join(d.name for d in data)
        raise CalibrationError(
            f"calibrate: {names}: {straight:.1f} m of straight travel, a calibration needs >= "
            f"{MIN_STRAIGHT_M:.0f} m: drive longer straight legs on hard ground"
        )
    r = cfg.vehicle.wheel_radius_m
    legs = _leg_table(data)
    # --- mean rolling-radius scale from the absolute reference
    if distance_m is not None:
        rho_bar, var_rho, reference = _rho_from_distance(legs, distance_m, distance_sigma_m)
    elif all(d.gnss is not None for d in data):
        rho_bar, var_rho = _rho_from_gnss(data, legs)
        reference = "rtk_gnss"
    else:
        rho_bar, var_rho, reference = 0.0, cfg.vehicle.rolling_radius_sigma_frac**2, "vo_only"
    _check_leg_ratios(legs)
    # --- side difference and effective track from 1-s windows
    delta, var_delta, track, track_sd = _side_fit(data, rho_bar)
    # --- the rig's disparity offset, each VO held at it; then the VO's scale against the wheels
    offset, offset_sd, offset_w, offset_notes = _rig_disparity_offset(data, cfg, say)
    lam, var_lam, cov_lr = None, None, 0.0
    q, var_q, run_sd = _vo_ratio(data, legs)
    if q is not None:
        lam = q * (1.0 + rho_bar) - 1.0
        var_lam = var_q + (q**2) * var_rho
        cov_lr = q * var_rho
    notes = list(offset_notes)
    if reference == "vo_only":
        notes.append(
            "no absolute reference (no RTK GNSS, no --distance-m): the rolling radii keep the "
            "uncalibrated prior and only the VO/wheel ratio is calibrated"
        )
    # --- joint covariance of [rho_l, rho_r, lambda]
    C = np.zeros((3, 3))
    C[0, 0] = var_rho + var_delta / 4
    C[1, 1] = var_rho + var_delta / 4
    C[0, 1] = C[1, 0] = var_rho - var_delta / 4
    if lam is not None:
        C[2, 2] = var_lam
        C[0, 2] = C[2, 0] = C[1, 2] = C[2, 1] = cov_lr
    else:
        C[2, 2] = cfg.graph.vo_scale_prior_sigma**2
    loss0, loss1 = _drivetrain_loss(data, cfg, rho_bar)
    calib = CalibrationConfig(
        calibrated=True,
        reference=reference,
        wheel_radius_m=r,
        rolling_radius_left_m=r * (1.0 + rho_bar - delta / 2),
        rolling_radius_right_m=r * (1.0 + rho_bar + delta / 2),
        vo_scale=lam,
        vo_scale_run_sigma=run_sd if run_sd is not None else CalibrationConfig().vo_scale_run_sigma,
        covariance=C.tolist(),
        disparity_offset_px=offset,
        disparity_offset_sigma_px=offset_sd,
        disparity_offset_width_px=offset_w,
        effective_track_m=track,
        effective_track_std_m=track_sd,
        loss_current_a=loss0,
        loss_current_a_per_m_s=loss1,
        hard_surface_fr=cfg.calibration.hard_surface_fr,
        runs=[
            CalibrationRunRecord(
                name=d.name, path=str(d.path), sha256=d.checksum, straight_m=_straight_m(d)
            )
            for d in data
        ],
        furrow_version=__version__,
    )
    body = json.dumps(calib.model_dump(mode="json", exclude={"sha256"}), sort_keys=True)
    calib.sha256 = hashlib.sha256(body.encode()).hexdigest()[:16]
    legs["rho_leg"] = (
        legs["reference_m"] / legs["wheel_m"] - 1.0 if "reference_m" in legs else np.nan
    )
    log.info(
        "calibration: r0 %.5f / %.5f m (%s), lambda %s",
        calib.rolling_radius_left_m,
        calib.rolling_radius_right_m,
        reference,
        "n/a" if lam is None else f"{lam:+.5f}",
    )
    return CalibrationResult(calib, legs, notes)


# ----------------------------------------------------------------------------- preparation


def _prepare(
    source, cfg: FurrowConfig, surface: str | None, has_distance: bool, vo: Any = None
) -> _RunData:
    from furrow.estimation.wheel import theoretical_speed
    from furrow.features.proprio import side_torque_current
    from furrow.io import input_checksum, read_run
    from furrow.streams import Run

    if isinstance(source, Run):
        run = source
        if source.source is None:  # not read from a file: say where it came from instead
            path, checksum = _in_memory_origin(run), None
        else:
            path = Path(str(source.source))
            checksum = input_checksum(path) if path.exists() else None
    else:
        path = Path(source)
        run = read_run(path, cfg)
        checksum = input_checksum(path)
    name = run.name
    if run.wheels is None and run.wheel_odom is None:
        raise CalibrationError(f"calibrate: run {name!r} has no wheel encoders or odometry")
    if run.imu is None:
        raise CalibrationError(
            f"calibrate: run {name!r} has no IMU: the straight legs and the track need a gyro"
        )
    found = surface or _run_surface(run)
    if found is None:
        raise CalibrationError(
            f"calibrate: run {name!r}: the surface is not known; give --surface concrete (the "
            "zero condition is defined on hard ground)"
        )
    if not any(h in found.lower() for h in HARD_SURFACES):
        raise CalibrationError(
            f"calibrate: run {name!r} is on {found!r}, not hard ground: the zero condition "
            "needs concrete or asphalt (travel reduction is 0 there by definition)"
        )
    has_gnss = run.gnss is not None and len(run.gnss.t_ns) > 0
    if has_gnss:
        h_sig = np.sqrt(np.median(run.gnss.cov_3x3[:, 0, 0] + run.gnss.cov_3x3[:, 1, 1]) / 2)
        if h_sig > RTK_MAX_SIGMA_M:
            has_gnss = False
            log.warning("run %r: GNSS sigma %.2f m is not RTK grade; not used", name, h_sig)
    if not has_gnss and not has_distance and run.stereo is None and vo is None:
        raise CalibrationError(
            f"calibrate: run {name!r} has no absolute reference: it needs RTK GNSS, a surveyed "
            "straight distance (--distance-m), or at least a stereo camera for a relative "
            "(VO/wheel) calibration"
        )
    veh = cfg.vehicle
    speed = theoretical_speed(
        run, veh.wheel_radius_m, veh.track_m, samples=cfg.sensors.wheel_rate_samples
    )
    t_ns = speed.t_ns
    t0 = int(t_ns[0])
    t_s = (t_ns - t0) * 1e-9
    v_side = speed.sides_m_s()
    count_side = speed.side_travel_m(np.full(t_ns.size, t0, np.int64), t_ns)
    # IMU at the wheel times: yaw from the gyro, pitch from the low-passed accelerometer
    R_bi = cfg.sensors.R_body_imu()
    gyro = run.imu.gyro_rad_s @ R_bi.T
    acc = run.imu.accel_m_s2 @ R_bi.T
    ti = (run.imu.t_ns - t0) * 1e-9
    acc_lp = _lowpass(acc, ti, 1.0)
    # the gyro's bias from the standstills (a count difference on a straight leg is a radius
    # difference or a slow turn that an unknown bias hides: the two are degenerate)
    v_i = np.interp(ti, (speed.t_ns - int(speed.t_ns[0])) * 1e-9, np.abs(speed.v_m_s))
    still = v_i < 0.005
    bias_known = still.sum() * np.median(np.diff(ti)) >= 1.0
    gz = gyro[:, 2] - (float(np.mean(gyro[still, 2])) if bias_known else 0.0)
    yaw_i = np.concatenate([[0.0], np.cumsum(0.5 * (gz[1:] + gz[:-1]) * np.diff(ti))])
    yaw = np.interp(t_s, ti, yaw_i)
    pitch_i = np.arctan2(-acc_lp[:, 0], np.hypot(acc_lp[:, 1], acc_lp[:, 2]))
    pitch = np.interp(t_s, ti, pitch_i)
    mean_count = count_side.mean(axis=1)
    flat = np.concatenate([[0.0], np.cumsum(np.diff(mean_count) * np.cos(pitch[1:]))])
    cur = None
    if run.wheels is not None and run.wheels.current_a is not None:
        c = side_torque_current(run.wheels.current_a)
        tw = (run.wheels.t_ns - t0) * 1e-9
        cur = np.column_stack([np.interp(t_s, tw, c[:, k]) for k in range(2)])
    yaw_rate_lp = np.interp(t_s, ti, _lowpass(gyro[:, 2:3], ti, 0.5)[:, 0])
    legs = _straight_legs(t_s, v_side.mean(axis=1), yaw_rate_lp, mean_count)
    d = _RunData(
        name=name,
        path=path,
        checksum=checksum,
        t_s=t_s,
        count_side_m=count_side,
        count_flat_m=flat,
        yaw_rad=yaw,
        pitch_rad=pitch,
        current_side_a=cur,
        speed_side_m_s=v_side,
        accel_x_m_s2=np.interp(t_s, ti, acc_lp[:, 0]),
        legs=legs,
        gnss=run.gnss if has_gnss else None,
        t0_ns=t0,
        surface=found,
        gyro_bias_known=bool(bias_known),
    )
    d.stereo = run.stereo
    if vo is None and run.stereo is not None:
        from furrow.estimation.vo import run_vo

        vo = run_vo(run.stereo, cfg.vo)  # the config's own settings: the offset estimated
    if vo is not None:
        _attach_vo(d, vo, cfg)
    return d


def _attach_vo(d: _RunData, vo: Any, cfg: FurrowConfig) -> None:
    """``d``'s VO keyframe positions (body frame), times and segments from ``vo``."""
    T = vo.T_world_body(cfg.sensors.T_body_cam())
    d.vo = vo
    d.vo_t_s = (vo.t_ns - d.t0_ns) * 1e-9
    d.vo_xyz_m = T[:, :3, 3]
    seg = getattr(vo, "segment", None)
    d.vo_segment = np.zeros(len(d.vo_t_s), int) if seg is None else np.asarray(seg, int)


def _rig_disparity_offset(
    data: list[_RunData], cfg: FurrowConfig, say: Callable[[str], None]
) -> tuple[float | None, float | None, int | None, list[str]]:
    """The rig's disparity offset from the reference runs' VO: (offset px, its sigma, the
    images' width, notes). Runs whose VO estimated the offset give their final estimates,
    combined by inverse variance; each of them whose images are at hand runs its VO again
    with the offset held there (its ``d.vo`` replaced), so that lambda is measured with the
    offset the field runs hold. A VO given without images keeps its running estimate (noted).
    A VO that held a fixed offset (the config's) gives that value. None without VO."""
    with_vo = [
        d
        for d in data
        if d.vo is not None and math.isfinite(getattr(d.vo, "disparity_offset_px", math.nan))
    ]
    if not with_vo:  # no VO, or VO results that do not say their offset
        return None, None, None, []
    widths = {int(d.vo.image_width_px) for d in with_vo}
    if len(widths) > 1:
        raise CalibrationError(
            f"calibrate: the reference runs' images differ in width ({sorted(widths)} px): "
            "calibrate each camera setting from its own runs"
        )
    width = widths.pop() or None
    est = [
        d
        for d in with_vo
        if d.vo.disparity_offset_estimated and math.isfinite(d.vo.disparity_offset_sigma_px)
    ]
    if not est:
        return float(with_vo[0].vo.disparity_offset_px), None, width, []
    w = np.array([d.vo.disparity_offset_sigma_px**-2.0 for d in est])
    x = np.array([d.vo.disparity_offset_px for d in est])
    offset, sigma = float(w @ x / w.sum()), float(w.sum() ** -0.5)
    notes = []
    from furrow.estimation.vo import run_vo

    held = cfg.vo.held_at(offset)
    for d in est:
        if d.stereo is None:
            notes.append(
                f"{d.name}: its VO was given without the images, so lambda comes from a VO that "
                "estimated the disparity offset as it went, not one held at the rig's"
            )
            continue
        say(f"VO again on {d.name}, the disparity offset held at {offset:+.4f} px")
        _attach_vo(d, run_vo(d.stereo, held), cfg)
    return offset, sigma, width, notes


def _in_memory_origin(run) -> str:
    """Where a run given as an object came from, for the calibration's record and report
    (it has no file to name or checksum): the simulator's route and seed when it has them."""
    meta = run.metadata or {}
    if meta.get("simulated"):
        seed = f", seed {meta['seed']}" if "seed" in meta else ""
        return f"simulated in memory: route {meta.get('route', run.name)}{seed}"
    return "given in memory, not read from a file"


def _run_surface(run) -> str | None:
    """The run's terrain: its run-level label, else the ground truth's majority label."""
    if run.label:
        return str(run.label)
    gt = run.ground_truth
    if gt is not None and gt.labels is not None and len(gt.labels):
        vals, counts = np.unique(np.asarray(gt.labels).astype(str), return_counts=True)
        return str(vals[np.argmax(counts)])
    return None


def _lowpass(x: np.ndarray, t_s: np.ndarray, cutoff_hz: float) -> np.ndarray:
    from scipy.signal import butter, filtfilt

    fs = 1.0 / max(float(np.median(np.diff(t_s))), 1e-6)
    if x.shape[0] < 20 or cutoff_hz >= fs / 2:
        return x
    b, a = butter(2, cutoff_hz / (fs / 2))
    return filtfilt(b, a, x, axis=0)


def _straight_legs(
    t_s: np.ndarray, speed: np.ndarray, yaw_rate: np.ndarray, count: np.ndarray
) -> list[tuple[int, int]]:
    """Index spans where the vehicle drives straight (|yaw rate| < 2 deg/s, speed > 0.1
    m/s) for at least ``MIN_LEG_M``, trimmed by 0.5 s at each end."""
    ok = (np.abs(yaw_rate) < math.radians(STRAIGHT_YAW_RATE_DEG_S)) & (speed > MIN_SPEED_M_S)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        a2 = int(np.searchsorted(t_s, t_s[a] + 0.5))
        b2 = int(np.searchsorted(t_s, t_s[b - 1] - 0.5))
        if b2 > a2 and count[b2] - count[a2] >= MIN_LEG_M:
            out.append((a2, b2))
    return out


def _straight_m(d: _RunData) -> float:
    c = d.count_side_m.mean(axis=1)
    return float(sum(c[b] - c[a] for a, b in d.legs))


def _leg_table(data: list[_RunData]) -> pd.DataFrame:
    rows = []
    for d in data:
        for j, (a, b) in enumerate(d.legs):
            cl, cr = d.count_side_m[b] - d.count_side_m[a]
            rows.append(
                {
                    "run": d.name,
                    "leg": j,
                    "t_start_s": float(d.t_s[a]),
                    "t_end_s": float(d.t_s[b]),
                    "wheel_left_m": float(cl),
                    "wheel_right_m": float(cr),
                    "wheel_m": float(0.5 * (cl + cr)),
                    "wheel_flat_m": float(d.count_flat_m[b] - d.count_flat_m[a]),
                    "heading_change_deg": float(np.degrees(d.yaw_rad[b] - d.yaw_rad[a])),
                }
            )
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- estimators


def _rho_from_distance(
    legs: pd.DataFrame, distance_m: float, sigma_m: float
) -> tuple[float, float, str]:
    """Mean rho from surveyed legs: each leg is ``distance_m`` long (GLS over the legs)."""
    if not distance_m > 0:
        raise CalibrationError(f"calibrate: --distance-m {distance_m}: give a positive length")
    w = legs["wheel_flat_m"].to_numpy()
    far = np.abs(w - distance_m) > 0.1 * distance_m
    if np.any(far):
        raise CalibrationError(
            f"calibrate: straight legs of {', '.join(f'{x:.1f}' for x in w[far])} m of wheel "
            f"travel do not match the surveyed {distance_m:.2f} m: drive exactly the surveyed "
            "line on every straight leg"
        )
    ratio = distance_m / w - 1.0
    rho = float(np.mean(ratio))
    var = (sigma_m / distance_m) ** 2 / len(w)
    legs["reference_m"] = distance_m
    legs["residual_m"] = (ratio - rho) * w
    return rho, float(var), "distance"


def _rho_from_gnss(data: list[_RunData], legs: pd.DataFrame) -> tuple[float, float]:
    """Mean rho from the RTK fixes on the straight legs: per leg, the fixes' along-track
    horizontal position s_i = a_leg + (1 + rho) c_i with c_i the horizontal counted travel;
    generalised least squares with the receiver's white noise and a Gauss-Markov drift
    (``GNSS_DRIFT_SIGMA_M`` over ``GNSS_DRIFT_CORR_S``), the legs of a run sharing the drift."""
    rows_A, rows_y, blocks = [], [], []
    n_leg_total = sum(len(d.legs) for d in data)
    leg_col = 0
    leg_info = []
    for d in data:
        g = d.gnss
        tg = (g.t_ns - d.t0_ns) * 1e-9
        ys, As, ts, ws = [], [], [], []
        for j, (a, b) in enumerate(d.legs):
            m = (tg >= d.t_s[a]) & (tg <= d.t_s[b])
            if m.sum() < 5:
                continue
            p = g.position_enu_m[m, :2]
            c = np.interp(tg[m], d.t_s, d.count_flat_m)
            u = p[-1] - p[0]
            u = u / max(np.linalg.norm(u), 1e-9)
            s = (p - p[0]) @ u
            A = np.zeros((m.sum(), 1 + n_leg_total))
            A[:, 0] = c - c[0]
            A[:, 1 + leg_col] = 1.0
            As.append(A)
            ys.append(s - (c - c[0]))
            ts.append(tg[m])
            ws.append(np.median(g.cov_3x3[m, 0, 0] + g.cov_3x3[m, 1, 1]) / 2)
            # the leg's own slope, for the table: its reference length over the whole leg
            slope = float(np.polyfit(c - c[0], s, 1)[0])
            flat = float(d.count_flat_m[b] - d.count_flat_m[a])
            leg_info.append((d.name, j, leg_col, slope * flat))
            leg_col += 1
        if not As:
            continue
        t_all = np.concatenate(ts)
        white = np.concatenate([np.full(len(t), w_) for t, w_ in zip(ts, ws, strict=True)])
        dt = np.abs(t_all[:, None] - t_all[None, :])
        blocks.append(np.diag(white) + GNSS_DRIFT_SIGMA_M**2 * np.exp(-dt / GNSS_DRIFT_CORR_S))
        rows_A.append(np.vstack(As))
        rows_y.append(np.concatenate(ys))
    if not rows_A:
        raise CalibrationError(
            "calibrate: no RTK fix falls on a straight leg: the GNSS must log during the legs"
        )
    from scipy.linalg import block_diag, cho_factor, cho_solve

    A = np.vstack(rows_A)[:, : 1 + leg_col]
    y = np.concatenate(rows_y)
    C = block_diag(*blocks)
    cf = cho_factor(C)
    N = A.T @ cho_solve(cf, A)
    x = np.linalg.solve(N, A.T @ cho_solve(cf, y))
    cov = np.linalg.inv(N)
    res = y - A @ x
    # per-leg residual RMS: fixes not RTK grade, or a wheel slipping
    ref = np.full(len(legs), np.nan)
    rms = np.full(len(legs), np.nan)
    key = {(r.run, r.leg): i for i, r in enumerate(legs.itertuples())}
    for name, j, col, length in leg_info:
        sel = A[:, 1 + col] == 1.0
        r_ = res[sel]
        i = key[(name, j)]
        ref[i] = length
        rms[i] = float(np.sqrt(np.mean(r_**2)))
    legs["reference_m"] = ref
    legs["residual_m"] = rms
    worst = np.nanmax(rms)
    if worst > MAX_LEG_RESIDUAL_M:
        raise CalibrationError(
            f"calibrate: GNSS residuals on the straight legs reach {worst:.2f} m RMS (limit "
            f"{MAX_LEG_RESIDUAL_M:.2f} m): the fixes are not RTK grade or a wheel slipped; use "
            "an RTK fix or --distance-m on a surveyed line"
        )
    return float(x[0]), float(cov[0, 0])


def _check_leg_ratios(legs: pd.DataFrame) -> None:
    if "reference_m" not in legs or legs["reference_m"].isna().all() or len(legs) < 3:
        return
    ratio = legs["reference_m"] / legs["wheel_flat_m"]
    spread = float(np.nanstd(ratio))
    if spread > MAX_LEG_RATIO_SPREAD:
        raise CalibrationError(
            f"calibrate: the straight legs' travel per revolution differs by {100 * spread:.2f} % "
            f"between legs (limit {100 * MAX_LEG_RATIO_SPREAD:.1f} %): the ground is not hard "
            "or the reference is poor; calibrate on concrete or asphalt"
        )


def _side_fit(
    data: list[_RunData], rho_bar: float
) -> tuple[float, float, float | None, float | None]:
    """delta = rho_right - rho_left and the effective track from 1-s windows while moving:
    (1 + rho_bar) (C_R - C_L) = -delta (C_R + C_L) / 2 + B_eff dpsi - B_eff b dt, least
    squares, the gyro's bias b known from the standstills (else a third unknown, nearly
    degenerate with delta at constant speed: the sigma says so). Without turns the track is
    None."""
    Y, X = [], []
    for d in data:
        t = d.t_s
        edges = np.arange(t[0], t[-1], 1.0)
        idx = np.searchsorted(t, edges)
        idx = np.unique(np.clip(idx, 0, t.size - 1))
        if idx.size < 3:
            continue
        dc = np.diff(d.count_side_m[idx], axis=0)
        dpsi = np.diff(d.yaw_rad[idx])
        dt = np.diff(t[idx])
        moving = dc.mean(axis=1) > MIN_SPEED_M_S * dt
        if np.allclose(d.count_side_m[:, 0], d.count_side_m[:, 1]):
            return 0.0, 0.005**2, None, None  # no sides (odometry twist): keep the prior
        Y.append((1.0 + rho_bar) * (dc[moving, 1] - dc[moving, 0]))
        # with the bias known from the standstills it is no unknown (the third column zero)
        bias_col = np.zeros(int(moving.sum())) if d.gyro_bias_known else -dt[moving]
        X.append(np.column_stack([-dc[moving].mean(axis=1), dpsi[moving], bias_col]))
    if not Y:
        return 0.0, 0.005**2, None, None
    y, A = np.concatenate(Y), np.vstack(X)
    turning = np.abs(A[:, 1]) > math.radians(3.0)
    keep = [0, 1, 2]
    if not np.any(A[:, 2]):
        keep.remove(2)
    if turning.sum() < 5:
        keep.remove(1)
    has_track = 1 in keep
    A = A[:, keep]
    # weighted least squares with one noise level for straight and one for turning windows
    # (in a turn the wheels' and the gyro's timing differ a little): two passes
    w = np.ones(len(y))
    for _ in range(2):
        coef = np.linalg.lstsq(A * np.sqrt(w)[:, None], y * np.sqrt(w), rcond=None)[0]
        res = y - A @ coef
        for grp in (turning, ~turning):
            if grp.sum() > A.shape[1]:
                w[grp] = 1.0 / max(float(np.mean(res[grp] ** 2)), 1e-18)
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    delta, var_delta = float(coef[0]), float(cov[0, 0])
    if has_track:
        return delta, var_delta, float(coef[1]), float(math.sqrt(cov[1, 1]))
    return delta, var_delta, None, None


def _vo_ratio(
    data: list[_RunData], legs: pd.DataFrame
) -> tuple[float | None, float | None, float | None]:
    """q = (1 + lambda) / (1 + rho_bar): the counted travel over the VO's on the straight
    legs (length-weighted), its variance (leg scatter over sqrt(n), floored) and the spread
    of the per-run ratios (the VO scale's run-to-run spread) when there are several runs.

    Each leg counts only where the VO measured it (:func:`_vo_spans`): a VO that lost the
    images starts a new segment at the last pose, with no motion for the frames it lost, and
    the wheels' travel over them would make the VO look short (by 1.6 % on furrow.sim's
    reference seed 6, three losses of 1.2 s)."""
    rows = []
    for d in data:
        if d.vo_t_s is None or d.vo_xyz_m is None or len(d.vo_t_s) < 2:
            continue
        count = d.count_side_m.mean(axis=1)
        for j, (a, b) in enumerate(d.legs):
            ta, tb = d.t_s[a], d.t_s[b]
            if ta < d.vo_t_s[0] or tb > d.vo_t_s[-1]:
                continue
            L = c = 0.0
            for t, xyz in _vo_spans(d, ta, tb):
                # the VO's path length over the span (its steps, not the chord: undulation)
                L += float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
                c += float(np.diff(np.interp([t[0], t[-1]], d.t_s, count))[0])
            if L > 0.0:
                rows.append((d.name, j, L, c))
    if not rows:
        return None, None, None
    for name, j, L, _ in rows:
        legs.loc[(legs["run"] == name) & (legs["leg"] == j), "vo_m"] = L
    L = np.array([r[2] for r in rows])
    c = np.array([r[3] for r in rows])
    q = float(c.sum() / L.sum())
    per = c / L
    if len(per) > 1:
        se = float(np.sqrt(np.sum(L * (per - q) ** 2) / L.sum() / (len(per) - 1)))
    else:
        se = VO_RATIO_SIGMA_FLOOR
    var_q = max(se, VO_RATIO_SIGMA_FLOOR) ** 2
    runs = sorted({r[0] for r in rows})
    run_sd = None
    if len(runs) > 2:
        qr = [c[[r[0] == n for r in rows]].sum() / L[[r[0] == n for r in rows]].sum() for n in runs]
        run_sd = float(np.std(qr, ddof=1))
    return q, var_q, run_sd


def _vo_spans(d: _RunData, ta: float, tb: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The parts of [ta, tb] (s) inside one VO segment each: their times (the ends and the
    VO keyframes between) and the VO's positions at them (interpolated at the ends)."""
    seg = d.vo_segment
    out = []
    for s in np.unique(seg):
        i = np.flatnonzero(seg == s)
        lo, hi = max(ta, d.vo_t_s[i[0]]), min(tb, d.vo_t_s[i[-1]])
        if hi <= lo:
            continue
        ts, xs = d.vo_t_s[i], d.vo_xyz_m[i]
        inner = (ts > lo) & (ts < hi)
        t = np.concatenate([[lo], ts[inner], [hi]])
        xyz = np.column_stack([np.interp(t, ts, xs[:, k]) for k in range(3)])
        out.append((t, xyz))
    return out


def _drivetrain_loss(
    data: list[_RunData], cfg: FurrowConfig, rho_bar: float
) -> tuple[list[float] | None, list[float] | None]:
    """Loss current per side I = I0 + k v (v = omega r0) while driving straight: the measured
    side current less the hard surface's rolling resistance and the grade and inertia, in
    motor amps (Eq. 13: I = T / (tau k_t))."""
    veh = cfg.vehicle
    per_amp = veh.gear_ratio * veh.torque_constant_nm_a / veh.wheel_radius_m  # N per A
    V, I = [], []
    for d in data:
        if d.current_side_a is None:
            continue
        # straight driving, the speed-ups and slow-downs included (they spread the speeds)
        yaw_rate = np.gradient(d.yaw_rad, d.t_s)
        moving = (np.abs(yaw_rate) < math.radians(STRAIGHT_YAW_RATE_DEG_S)) & (
            d.speed_side_m_s.mean(axis=1) > 0.05
        )
        v = d.speed_side_m_s[moving] * (1.0 + rho_bar)
        weight_side = veh.weight_n / 2 * np.cos(d.pitch_rad[moving])
        f_rr = cfg.calibration.hard_surface_fr * weight_side
        f_x = veh.mass_kg * d.accel_x_m_s2[moving] / 2  # grade + inertia, per side
        V.append(v)
        I.append(d.current_side_a[moving] - ((f_rr + f_x) / per_amp)[:, None])
    if not V:
        return None, None
    v, i = np.vstack(V), np.vstack(I)
    i0, k = [], []
    for s in range(2):
        A = np.column_stack([np.ones(len(v)), v[:, s]])
        coef, *_ = np.linalg.lstsq(A, i[:, s], rcond=None)
        i0.append(float(coef[0]))
        k.append(float(coef[1]))
    return i0, k


# ----------------------------------------------------------------------------- outputs


def write_calibration(result: CalibrationResult, out_yaml: str | Path) -> dict[str, Path]:
    """Write the overlay YAML at ``out_yaml`` and ``calibration.html`` beside it (each
    atomically). Returns their paths.

    Raises:
        WriterError: the folder is missing or not writable, or ``out_yaml`` is a folder.
    """
    import yaml

    from furrow.errors import WriterError
    from furrow.io.atomic import atomic_write_text

    out = Path(out_yaml)
    if out.is_dir():
        raise WriterError(f"{out}: is a folder; give the calibration file's name, e.g. calib.yaml")
    if not out.parent.is_dir():
        raise WriterError(f"{out.parent}: no such folder; create it first")
    head = (
        "# furrow calibration overlay: load with `-c` beside other configs.\n"
        f"# reference: {result.calibration.reference}; runs: "
        f"{', '.join(r.name for r in result.calibration.runs)}\n"
    )
    text = head + yaml.safe_dump(result.overlay(), sort_keys=False)
    files = {"calibration": atomic_write_text(out, text)}
    files["html"] = _write_html(result, out.with_name("calibration.html"))
    return files


def _write_html(result: CalibrationResult, path: Path) -> Path:
    from furrow.mapping import write_report

    c = result.calibration
    C = np.asarray(c.covariance)
    sd = np.sqrt(np.diag(C))
    corr = C[0, 1] / max(sd[0] * sd[1], 1e-300)
    r = c.wheel_radius_m
    summary = {
        "reference": c.reference,
        "rolling radius left (m)": f"{c.rolling_radius_left_m:.5f} +- {r * sd[0]:.5f}",
        "rolling radius right (m)": f"{c.rolling_radius_right_m:.5f} +- {r * sd[1]:.5f}",
        "left/right correlation": f"{corr:.3f}",
        "undeformed radius (m)": f"{c.wheel_radius_m:.4f}",
        "r0 / r - 1 left, right (%)": (
            f"{100 * (c.rolling_radius_left_m / c.wheel_radius_m - 1):+.3f}, "
            f"{100 * (c.rolling_radius_right_m / c.wheel_radius_m - 1):+.3f}"
        ),
        "VO scale lambda (%)": "not calibrated (no stereo)"
        if c.vo_scale is None
        else f"{100 * c.vo_scale:+.3f} +- {100 * sd[2]:.3f}",
        "stereo disparity offset (px)": "not calibrated (no stereo)"
        if c.disparity_offset_px is None
        else f"{c.disparity_offset_px:+.4f} at {c.disparity_offset_width_px} px width, held "
        "fixed in the field runs' VO",
        "effective track (m)": "no turns"
        if c.effective_track_m is None
        else f"{c.effective_track_m:.3f} +- {c.effective_track_std_m:.3f}",
        "loss current at 0 m/s left, right (A)": "no currents"
        if c.loss_current_a is None
        else ", ".join(f"{x:.2f}" for x in c.loss_current_a),
        "loss current per m/s left, right (A s/m)": "no currents"
        if c.loss_current_a_per_m_s is None
        else ", ".join(f"{x:.2f}" for x in c.loss_current_a_per_m_s),
        "checksum": c.sha256,
    }
    figures = {"Straight legs: each side's wheel travel against the reference": _leg_plot(result)}
    return write_report(
        path,
        title="furrow calibration",
        subtitle=", ".join(f"{r.name} ({r.sha256 or r.path})" for r in c.runs),
        summary=summary,
        figures=figures,
        tables={"Straight legs": _legs_shown(result.legs)},
        notes=result.notes,
    )


LEG_HEADINGS = {
    "run": "run",
    "leg": "leg",
    "t_start_s": "start (s)",
    "t_end_s": "end (s)",
    "wheel_left_m": "wheel left (m)",
    "wheel_right_m": "wheel right (m)",
    "wheel_m": "wheel mean (m)",
    "wheel_flat_m": "wheel horizontal (m)",
    "heading_change_deg": "heading change (deg)",
    "reference_m": "reference (m)",
    "residual_m": "residual (m)",
    "rho_leg": "reference / wheel - 1 (%)",
    "vo_m": "VO path (m)",
}
"""The legs table's columns as calibration.html heads them: short words with units, which
the browser can wrap, so that the table fits the page."""


def _legs_shown(legs: pd.DataFrame) -> pd.DataFrame:
    """The legs table for calibration.html: headed by :data:`LEG_HEADINGS`, rho in %, the run
    column only when there are several runs (the page's header names a single one)."""
    shown = legs.copy()
    if "rho_leg" in shown:
        shown["rho_leg"] = 100.0 * shown["rho_leg"]
    if shown["run"].nunique() <= 1:
        shown = shown.drop(columns=["run"])
    return shown.round(4).rename(columns=LEG_HEADINGS)


def _leg_plot(result: CalibrationResult) -> bytes:
    import io

    import matplotlib.pyplot as plt

    fig = _leg_figure(result)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def _leg_figure(result: CalibrationResult):
    """Each straight leg's wheel travel per side against the reference (%), with the
    undeformed radius and with the calibrated r0; the legs (table rows) on an integer axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    legs = result.legs
    c = result.calibration
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6), dpi=110)
    x = np.arange(len(legs))
    if "reference_m" in legs and legs["reference_m"].notna().any():
        ref = legs["reference_m"].to_numpy(float)
    else:
        ref = legs["wheel_m"].to_numpy(float)
    r = c.wheel_radius_m
    for side, col, r0 in (
        ("left", "C0", c.rolling_radius_left_m),
        ("right", "C3", c.rolling_radius_right_m),
    ):
        w = legs[f"wheel_{side}_m"].to_numpy(float)
        ax[0].plot(x, 100 * (w / ref - 1), "o", color=col, label=f"{side}, radius r")
        ax[1].plot(x, 100 * (w * r0 / r / ref - 1), "o", color=col, label=f"{side}, r0")
    ax[0].set_title("wheel travel / reference - 1, undeformed radius")
    ax[1].set_title("the same with the calibrated r0 (residuals)")
    for a in ax:
        a.axhline(0, color="k", lw=0.6)
        a.set_xlabel("straight leg")
        a.set_ylabel("%")
        a.xaxis.set_major_locator(MaxNLocator(integer=True))  # legs are whole numbers
        a.legend(fontsize=8)
    fig.tight_layout()
    return fig
