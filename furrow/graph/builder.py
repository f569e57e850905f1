"""Build the run's factor graph: keyframes, measurements integrated between them, factors.

:func:`build_problem` turns a :class:`~furrow.streams.Run` (wheels or wheel odometry, IMU, GNSS)
plus optional VO :class:`~furrow.graph.inputs.RelativeMotions` into a :class:`GraphProblem`:
the native GTSAM factors (with the keyframe span each touches, so that a fixed-lag window can
take its share), the numpy wheel-slip measurements, an initial guess, and the wheel-only and
VO-only dead-reckoned trajectories for comparison.

Keyframes are the VO frame times; GNSS fixes are put on the nearest keyframe when one is
within ``graph.gnss_snap_ms``, else they add one; gaps (no VO, or VO dropped) are filled at
``graph.keyframe_rate_hz``. Keyframes stay inside the span of the wheel (and IMU) data.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import gtsam
import numpy as np

from furrow.config import FurrowConfig, rpy_to_matrix
from furrow.errors import DataError, EstimationError
from furrow.estimation.wheel import TheoreticalSpeed, theoretical_speed
from furrow.graph.factors import (
    WheelSlipMeasurements,
    attitude_factor,
    gnss_factor,
    robust_threshold,
    slip_random_walk_factor,
    vo_body_factor,
    vo_measurement_in_body,
    wheel_count_factors,
)
from furrow.graph.gnssbias import ReceiverClass, gnss_receiver_summary, receiver_class
from furrow.graph.imu import (
    AttitudeMeasurements,
    attitude_at_keyframes,
    attitude_sigma,
    decorrelated_keyframes,
    integrate_gyro,
)
from furrow.graph.inputs import RelativeMotions
from furrow.graph.keys import Z_COUNT, Z_DIM, Z_TRAVEL, pose_key, slip_key
from furrow.graph.lie import compose_chain, jl_so3, log_so3
from furrow.graph.voscale import VOScaleSteps
from furrow.streams import GnssData, Run

__all__ = [
    "GraphProblem",
    "build_problem",
    "gnss_covariances",
    "select_keyframes",
    "slip_walk_sigmas",
    "vo_dead_reckoning",
]

log = logging.getLogger(__name__)

FactorKind = Literal["prior", "vo", "attitude", "gnss", "slip_rw", "wheel_count"]

FORWARD_MODEL_SIGMA_M = 1e-4
"""Sigma of the wheel-slip factor's forward row: the body moves forward by (1 - S_k) a_k up to
this (slip varying inside a step, the chord of a turn that is not at a constant rate)."""
COUNT_SIGMA_FLOOR_M = 1e-5
"""Floor of the counted travel's sigmas (a 78,000 pulses/m encoder counts 13 um)."""


@dataclass
class GraphProblem:
    """Everything the smoothers need, for N keyframes.

    ``factors[i]`` is a native GTSAM factor of kind ``kinds[i]`` touching keyframes
    ``span[i, 0]..span[i, 1]``. ``wheel`` holds the wheel-slip intervals (solved in numpy).
    ``initial_poses`` (N, 4, 4) / ``initial_z`` (N, 6) (Z_k, :mod:`furrow.graph.keys`) start
    the optimiser.
    ``wheel_only`` (N, 4, 4) dead-reckons wheel travel (slip 0) and the gyro; ``vo_only``
    chains the VO steps (:func:`vo_dead_reckoning`), or None without VO. ``vo_scale``: the VO
    steps for the batch smoother's scale estimate (``graph.vo_scale``), or None.
    ``constants_mean`` (3,) / ``constants_cov`` (3, 3): the prior of the latent constants
    [rho_left, rho_right, lambda] (rolling-radius scales, VO scale; the calibration's, or the
    wide uncalibrated one). The VO steps are already scaled by 1 + lambda's prior mean, so
    the graph's lambda (``VO_SCALE_KEY``) is the departure from it. With ``latent_radius`` the
    count factors act on ``RADIUS_KEY`` (batch), else they hold rho at its prior mean
    (fixed-lag). ``estimate_vo_scale``: lambda is optimised (GNSS observes it); else it is,
    like rho, a consider parameter of the covariances only.
    """

    t_ns: np.ndarray
    factors: list[gtsam.NonlinearFactor]
    kinds: np.ndarray
    span: np.ndarray
    wheel: WheelSlipMeasurements
    initial_poses: np.ndarray
    initial_z: np.ndarray
    wheel_only: np.ndarray
    vo_only: np.ndarray | None
    attitude: AttitudeMeasurements | None
    gnss_index: np.ndarray
    gnss_position_enu_m: np.ndarray
    vo_index: np.ndarray
    slip_walk_travel_m: np.ndarray
    bias_walk_sigma: np.ndarray
    vo_scale: VOScaleSteps | None = None
    vo_steps: VOScaleSteps | None = None
    """The VO steps for the batch smoother's numpy VO block (the VO's tilt drift, and its scale
    when ``vo_scale`` is set: the same steps), whatever ``graph.vo_scale``; None without VO."""
    initial_vo_scale: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)
    constants_mean: np.ndarray = field(default_factory=lambda: np.zeros(3))
    constants_cov: np.ndarray = field(default_factory=lambda: np.diag([4e-4, 4e-4, 1e-4]))
    latent_radius: bool = False
    calibrated: bool = False
    estimate_vo_scale: bool = False
    fixed_count_factors: list | None = field(default=None, repr=False)
    """The wheel-count factors with rho held at its prior mean, made once by
    :meth:`with_fixed_radius` and shared by the copies made after it."""
    gnss_cov_3x3: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    gnss_lever_arm_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gnss_receiver: ReceiverClass | None = None
    """The class of the receiver of the fixes in the graph (:func:`receiver_class`, from
    their status and reported covariance), which ``graph.gnss_bias: auto`` takes; None
    without fixes."""

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def graph(
        self, lo: int = 0, hi: int | None = None, exclude: tuple[str, ...] = ()
    ) -> gtsam.NonlinearFactorGraph:
        """Native factors wholly inside keyframes [lo, hi) (all by default), minus ``exclude``
        kinds."""
        hi = len(self) if hi is None else hi
        sel = (self.span[:, 0] >= lo) & (self.span[:, 1] < hi)
        for k in exclude:
            sel &= self.kinds != k
        g = gtsam.NonlinearFactorGraph()
        for i in np.flatnonzero(sel):
            g.add(self.factors[i])
        return g

    def values(
        self,
        poses: np.ndarray | None = None,
        z: np.ndarray | None = None,
        lo: int = 0,
        hi: int | None = None,
    ) -> gtsam.Values:
        """Values for keyframes [lo, hi) from ``poses`` (N, 4, 4) / ``z`` (N, 6) (the initial
        guess by default; full-length arrays)."""
        hi = len(self) if hi is None else hi
        P = self.initial_poses if poses is None else poses
        Z = self.initial_z if z is None else z
        v = gtsam.Values()
        for k in range(lo, hi):
            v.insert(pose_key(k), gtsam.Pose3(P[k]))
            v.insert(slip_key(k), np.array(Z[k], np.float64))
        return v

    def with_slip_walk(self, slip_sigma: np.ndarray, kernel: str = "none") -> GraphProblem:
        """A copy whose slip random-walk factors have the per-step ``slip_sigma`` (N - 1,);
        the gyro-bias walk is kept. The other factors are shared, not copied."""
        n = len(self)
        slip_sigma = np.asarray(slip_sigma, np.float64)
        if slip_sigma.shape != (n - 1,) or not np.all(np.isfinite(slip_sigma) & (slip_sigma > 0)):
            raise EstimationError(
                f"graph: {slip_sigma.shape} slip random-walk sigmas for {n} keyframes "
                "(need N - 1 finite positive values)"
            )
        walk = [
            (f, k, k + 1)
            for k in range(n - 1)
            for f in slip_random_walk_factor(
                k, k + 1, float(slip_sigma[k]), float(self.bias_walk_sigma[k]), kernel
            )
        ]
        return self._replacing("slip_rw", walk)

    def _replacing(self, kind: str, new: list[tuple], **changes: Any) -> GraphProblem:
        """A copy whose factors of ``kind`` are ``new`` ((factor, first, last keyframe) each);
        the other factors are shared, not copied."""
        keep = self.kinds != kind
        factors = [f for f, k in zip(self.factors, keep, strict=True) if k]
        spans = self.span[keep]
        kinds = self.kinds[keep]
        if new:
            factors += [f for f, _, _ in new]
            spans = np.concatenate([spans, np.array([(a, b) for _, a, b in new], np.int64)])
            kinds = np.concatenate([kinds, np.full(len(new), kind)])
        return replace(
            self,
            factors=factors,
            kinds=np.array(kinds),
            span=spans.reshape(-1, 2),
            info={**self.info},
            **changes,
        )

    def warm_started(
        self, poses: np.ndarray, z: np.ndarray, vo_scale: float | None = None
    ) -> GraphProblem:
        """A copy whose initial guess is ``poses`` (N, 4, 4), ``z`` (N, 6) and, when given,
        the VO scale's departure from its prior mean ``vo_scale``."""
        return replace(
            self,
            initial_poses=np.array(poses),
            initial_z=np.array(z),
            initial_vo_scale=self.initial_vo_scale if vo_scale is None else float(vo_scale),
        )

    def with_fixed_radius(self) -> GraphProblem:
        """A copy whose wheel-count factors hold the rolling-radius scales at their prior
        mean instead of acting on ``RADIUS_KEY`` (the optimisation, the fixed-lag smoother)."""
        if not self.latent_radius:
            return self
        if self.fixed_count_factors is None:
            self.fixed_count_factors = wheel_count_factors(
                self.wheel, self.initial_z, self.constants_mean[:2], False
            )
        spans = zip(self.fixed_count_factors, self.wheel.i0, self.wheel.i1, strict=True)
        new = [(f, int(a), int(b)) for f, a, b in spans]
        out = self._replacing("wheel_count", new, latent_radius=False)
        out.info["radius_estimated"] = False
        return out

    def wheel_mask(self, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """Wheel intervals wholly inside keyframes [lo, hi)."""
        hi = len(self) if hi is None else hi
        return (self.wheel.i0 >= lo) & (self.wheel.i1 < hi)


def slip_walk_sigmas(q_per_sqrt_m: np.ndarray | float, travel_m: np.ndarray) -> np.ndarray:
    """Per-step sigma of the slip's random walk: q sqrt(travel), the travel floored at 0.1 mm
    so that a standing vehicle's slip is still tied to its neighbours'."""
    return np.asarray(q_per_sqrt_m, np.float64) * np.sqrt(np.maximum(np.abs(travel_m), 1e-4))


def gnss_covariances(cov_3x3: np.ndarray, gc: Any) -> np.ndarray:
    """(N, 3, 3) ENU covariances (m^2) the graph gives the fixes: the NavSatFix covariance
    times ``graph.gnss_covariance_inflation``, then the horizontal sigma per axis floored at
    ``graph.gnss_horizontal_sigma_min_m`` (a floor on the eigenvalues of the 2 x 2 block) and
    the vertical at ``graph.gnss_vertical_sigma_min_m`` (decoupled from the horizontal when
    floored: the floor says the altitude is not trusted)."""
    c = np.asarray(cov_3x3, np.float64) * gc.gnss_covariance_inflation
    if not c.size:
        return c
    if gc.gnss_horizontal_sigma_min_m > 0:
        w, v = np.linalg.eigh(0.5 * (c[:, :2, :2] + np.swapaxes(c[:, :2, :2], 1, 2)))
        w = np.maximum(w, gc.gnss_horizontal_sigma_min_m**2)
        c = c.copy()
        c[:, :2, :2] = np.einsum("nij,nj,nkj->nik", v, w, v)
    if gc.gnss_vertical_sigma_min_m > 0:
        c = c.copy()
        c[:, 2, :2] = 0.0
        c[:, :2, 2] = 0.0
        c[:, 2, 2] = np.maximum(c[:, 2, 2], gc.gnss_vertical_sigma_min_m**2)
    return c


def select_keyframes(
    t_lo_ns: int,
    t_hi_ns: int,
    vo_times_ns: np.ndarray,
    gnss_times_ns: np.ndarray,
    rate_hz: float,
    snap_ns: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Keyframe times (int64 ns) and, per GNSS fix, the index of its keyframe.

    VO times first; each fix goes to the nearest one within ``snap_ns`` or becomes a keyframe;
    then every gap longer than 1.5 / rate is filled evenly at about ``rate_hz``.
    """
    base = np.unique(np.asarray(vo_times_ns, np.int64))
    base = base[(base >= t_lo_ns) & (base <= t_hi_ns)]
    g = np.asarray(gnss_times_ns, np.int64)
    if g.size and base.size:
        j = (
            np.clip(np.searchsorted(base, g), 1, base.size - 1)
            if base.size > 1
            else np.zeros(g.size, np.int64)
        )
        cand = np.stack([base[np.maximum(j - 1, 0)], base[j]], 1)
        near = cand[np.arange(g.size), np.argmin(np.abs(cand - g[:, None]), 1)]
        snapped = np.where(np.abs(near - g) <= snap_ns, near, g)
    else:
        snapped = g
    base = np.unique(np.concatenate([base, snapped]))
    dt_max = 1.5e9 / rate_hz
    step = int(round(1e9 / rate_hz))
    if base.size == 0:
        base = np.array([t_lo_ns, t_hi_ns], np.int64)
    fill = [
        base[0] - step * np.arange(1, (base[0] - t_lo_ns) // step + 1),  # before the first
        base[-1] + step * np.arange(1, (t_hi_ns - base[-1]) // step + 1),  # after the last
    ]
    gaps = np.diff(base)
    for i in np.flatnonzero(gaps > dt_max):
        m = int(math.ceil(gaps[i] * rate_hz / 1e9))
        fill.append(base[i] + (np.arange(1, m) * gaps[i]) // m)
    t = np.unique(np.concatenate([base, *fill]))
    gi = np.searchsorted(t, snapped)
    return t.astype(np.int64), gi.astype(np.int64)


def _span_of(run: Run, speed: TheoreticalSpeed) -> tuple[int, int]:
    lo, hi = int(speed.t_ns[0]), int(speed.t_ns[-1])
    if run.imu is not None:
        lo, hi = max(lo, int(run.imu.t_ns[0])), min(hi, int(run.imu.t_ns[-1]))
    if hi <= lo:
        raise DataError(
            f"run {run.name!r}: the wheel and IMU streams do not overlap in time; "
            "check that they come from the same log and clock"
        )
    return lo, hi


def _rot_z(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros((yaw.size, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _steps(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    S = np.tile(np.eye(4), (R.shape[0], 1, 1))
    S[:, :3, :3] = R
    S[:, :3, 3] = t
    return S


def _align_2d(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """4x4 transform (yaw about z, translation) taking ``src`` xy onto ``dst`` (least squares,
    z by the mean offset), or None when the points do not spread."""
    if src.shape[0] < 2:
        return None
    a = src[:, :2] - src[:, :2].mean(0)
    b = dst[:, :2] - dst[:, :2].mean(0)
    if np.linalg.norm(a, axis=1).max() < 1.0:
        return None
    yaw = math.atan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))
    T = np.eye(4)
    T[:3, :3] = _rot_z(np.array([yaw]))[0]
    T[:3, 3] = dst.mean(0) - T[:3, :3] @ src.mean(0)
    return T


def vo_dead_reckoning(
    vo: RelativeMotions, T_body_cam: np.ndarray, t_ns: np.ndarray, T_start: np.ndarray
) -> np.ndarray:
    """(N, 4, 4) body poses at ``t_ns`` from chaining the valid VO steps alone.

    The chain runs over the VO frame times, starting at ``T_start``; where no valid step joins
    two consecutive VO times (a failed or dropped step), the last valid step's twist is
    repeated, scaled to the gap's duration (constant velocity). Times outside the VO span
    are clamped to its ends; in between, poses are interpolated.
    """
    from furrow.graph.lie import interpolate_poses

    nodes = vo.times_ns()
    T_bc = gtsam.Pose3(T_body_cam)
    T_cb = T_bc.inverse()
    step_of = {}
    for i in np.flatnonzero(vo.valid):
        step_of[(int(vo.t0_ns[i]), int(vo.t1_ns[i]))] = i
    steps = np.tile(np.eye(4), (max(nodes.size - 1, 0), 1, 1))
    twist, twist_dt = np.zeros(6), 1.0
    for j in range(nodes.size - 1):
        a, b = int(nodes[j]), int(nodes[j + 1])
        i = step_of.get((a, b))
        if i is not None:
            Tb = T_bc.compose(gtsam.Pose3(vo.T_rel[i])).compose(T_cb)
            steps[j] = Tb.matrix()
            twist, twist_dt = gtsam.Pose3.Logmap(Tb), (b - a) * 1e-9
        else:
            steps[j] = gtsam.Pose3.Expmap(twist * ((b - a) * 1e-9 / twist_dt)).matrix()
    chain = compose_chain(T_start, steps)
    return interpolate_poses(nodes, chain, t_ns)


def build_problem(
    run: Run,
    config: FurrowConfig | None = None,
    vo: RelativeMotions | None = None,
    gnss: GnssData | None | Literal["run"] = "run",
) -> GraphProblem:
    """Build the factor graph of ``run``.

    ``vo``: VO steps (camera frame) or None. ``gnss``: ``"run"`` uses ``run.gnss`` (when
    ``graph.use_gnss``), None uses none, or a GnssData (e.g. a subset of the fixes).

    Raises:
        DataError: no wheel data, streams that do not overlap.
        EstimationError: fewer than 2 keyframes in the span of the wheel (and IMU) data.
    """
    cfg = config or FurrowConfig()
    gc = cfg.graph
    veh = cfg.vehicle
    speed = theoretical_speed(
        run, veh.wheel_radius_m, veh.track_m, samples=cfg.sensors.wheel_rate_samples
    )
    t_lo, t_hi = _span_of(run, speed)
    if gnss == "run":
        gnss = run.gnss if gc.use_gnss else None
    vo_used = vo if (vo is not None and gc.use_vo and len(vo) > 0) else None
    vo_times = vo_used.times_ns() if vo_used is not None else np.zeros(0, np.int64)
    receiver = None
    if gnss is not None:
        gin = (gnss.t_ns >= t_lo) & (gnss.t_ns <= t_hi)
        g_t, g_p, g_c = gnss.t_ns[gin], gnss.position_enu_m[gin], gnss.cov_3x3[gin]
        if gin.any():  # the class from the fixes as reported, before inflation and floors
            receiver = receiver_class(gnss.subset(gin))
    else:
        g_t, g_p, g_c = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3, 3))
    t_kf, g_idx = select_keyframes(
        t_lo, t_hi, vo_times, g_t, gc.keyframe_rate_hz, int(gc.gnss_snap_ms * 1e6)
    )
    n = t_kf.size
    if n < 2:
        raise EstimationError(f"run {run.name!r}: fewer than 2 keyframes in the wheel data span")
    t0, t1 = t_kf[:-1], t_kf[1:]
    dt = (t1 - t0) * 1e-9

    # --- wheel travel and gyro rotation per interval
    travel = speed.travel_m(t0, t1)
    R_body_imu = cfg.sensors.R_body_imu()
    sig = np.empty((n - 1, 6))
    if run.imu is not None:
        gyro_b = run.imu.gyro_rad_s @ R_body_imu.T
        R_gyro = integrate_gyro(run.imu.t_ns, gyro_b, t_kf)
        s_rot = gc.gyro_noise_rad_s_sqrt_hz * np.sqrt(dt)
        sig[:, :3] = np.maximum(s_rot, 1e-6)[:, None]
        rot_source = "gyro"
    else:
        dyaw = speed.yaw_change_rad(t0, t1)
        R_gyro = _rot_z(dyaw)
        sig[:, :2] = 1.0
        sig[:, 2] = gc.wheel_yaw_sigma_frac * np.abs(dyaw) + 1e-3
        rot_source = f"wheel yaw ({speed.source})"
    aw = np.abs(travel)
    # the forward displacement is (1 - S) a up to the model's own error; the wheels' errors
    # are in the step travel a (accumulating) and the counted travel c (latch jitter)
    sig[:, 3] = FORWARD_MODEL_SIGMA_M
    sig[:, 4:] = (gc.wheel_sigma_floor_m + gc.nonholonomic_sigma_frac * aw)[:, None]
    count = np.concatenate([[0.0], np.cumsum(travel)])
    side_travel = speed.side_travel_m(t0, t1)
    count_side = np.vstack([np.zeros((1, 2)), np.cumsum(side_travel, axis=0)])
    c_mean, c_cov = cfg.calibration.constants_prior(veh, gc.vo_scale_prior_sigma)
    latent_radius = gc.smoother == "batch"
    # the travel in zero-condition metres at the prior's radii (the start, or the fixed value)
    travel_r0 = 0.5 * side_travel @ (1.0 + c_mean[:2])
    rate = aw / np.maximum(dt, 1e-6)  # wheel speed per interval; at a keyframe, its neighbours'
    speed_kf = np.concatenate([rate[:1], 0.5 * (rate[:-1] + rate[1:]), rate[-1:]])
    count_sig = np.maximum(speed_kf * gc.wheel_count_jitter_s, COUNT_SIGMA_FLOOR_M)
    travel_sig = np.maximum(gc.wheel_travel_sigma_frac * aw, COUNT_SIGMA_FLOOR_M)
    idx = np.arange(n - 1)
    wheel = WheelSlipMeasurements(
        idx, idx + 1, travel, R_gyro, dt, sig, count[1:], count_sig[1:], travel_sig, count_side[1:]
    )

    factors: list[gtsam.NonlinearFactor] = []
    kinds: list[str] = []
    spans: list[tuple[int, int]] = []

    def add(f: gtsam.NonlinearFactor, kind: str, a: int, b: int) -> None:
        factors.append(f)
        kinds.append(kind)
        spans.append((a, b))

    # --- attitude
    att = att_sigma = None
    if run.imu is not None:
        att_sigma = attitude_sigma(
            gc.attitude_sigma_deg, gc.attitude_sigma_default_deg, run.imu, R_body_imu
        )
        att = attitude_at_keyframes(
            run.imu,
            R_body_imu,
            t_kf,
            math.radians(att_sigma.sigma_deg),
            math.radians(gc.accel_tilt_sigma_deg),
            gc.accel_dynamics_gain,
            speed.t_ns,
            speed.v_m_s,
        )
        # IMU tilt errors are correlated over attitude_correlation_s: one factor per two
        # correlation times, nearly independent (furrow.graph.imu.decorrelated_keyframes)
        for k in decorrelated_keyframes(t_kf, att.sigma_rad, gc.attitude_correlation_s):
            add(attitude_factor(int(k), att.up_in_body[k], att.sigma_rad[k]), "attitude", k, k)

    # --- VO
    T_bc = cfg.sensors.T_body_cam()
    vo_idx = np.zeros((0, 2), np.int64)
    vo_steps_body: dict[int, np.ndarray] = {}
    scale_steps: list[tuple[int, int, np.ndarray, np.ndarray, Any]] = []
    if vo_used is not None:
        ok = vo_used.valid & (vo_used.t0_ns >= t_lo) & (vo_used.t1_ns <= t_hi)
        a = np.searchsorted(t_kf, vo_used.t0_ns)
        b = np.searchsorted(t_kf, vo_used.t1_ns)
        a_c, b_c = np.minimum(a, n - 1), np.minimum(b, n - 1)
        ok &= (t_kf[a_c] == vo_used.t0_ns) & (t_kf[b_c] == vo_used.t1_ns)
        rows = []
        # the camera's translation at the calibrated VO scale (lambda's prior mean); the
        # graph's lambda is then the departure from it
        vo_gain = 1.0 + float(c_mean[2])
        for i in np.flatnonzero(ok):
            ka, kb = int(a[i]), int(b[i])
            T_rel = vo_used.T_rel[i].copy()
            T_rel[:3, 3] *= vo_gain
            Tb_pose, cov_b = vo_measurement_in_body(
                T_rel, vo_used.cov_6x6[i] * gc.vo_covariance_scale, T_bc
            )
            f_vo = vo_body_factor(ka, kb, Tb_pose, cov_b, gc.robust_kernel, gc.robust_quantile)
            Tb = Tb_pose.matrix()  # the step in the body frame
            u = T_bc[:3, :3] @ T_rel[:3, 3]
            scale_steps.append((ka, kb, Tb, u, cov_b))
            add(f_vo, "vo", ka, kb)
            rows.append((ka, kb))
            if kb == ka + 1:
                vo_steps_body[ka] = Tb
        vo_idx = np.array(rows, np.int64).reshape(-1, 2)

    # --- GNSS
    lever = np.asarray(cfg.sensors.gnss_lever_arm_m, np.float64)
    g_c = gnss_covariances(g_c, gc)
    for j in range(g_t.size):
        k = int(g_idx[j])
        add(
            gnss_factor(k, g_p[j], g_c[j], lever, gc.robust_kernel, gc.robust_quantile),
            "gnss",
            k,
            k,
        )

    # --- slip random walk, priors
    d_mid = np.empty(max(n - 1, 1))
    d_mid[: n - 2] = 0.5 * (aw[:-1] + aw[1:])
    d_mid[n - 2] = aw[-1]
    slip_walk = slip_walk_sigmas(gc.slip_random_walk_sigma_per_sqrt_m, d_mid[: n - 1])
    bias_walk = gc.gyro_bias_rw_rad_s_sqrt_s * np.sqrt(dt)
    for k in range(n - 1):
        for f in slip_random_walk_factor(
            k, k + 1, float(slip_walk[k]), float(bias_walk[k]), gc.slip_random_walk_kernel
        ):
            add(f, "slip_rw", k, k + 1)

    have_gnss = g_t.size > 0
    vo_scale = vo_steps = None
    estimate_vo_scale = gc.vo_scale == "always" or (gc.vo_scale == "with_gnss" and have_gnss)
    if scale_steps:
        i0, i1, Tb, u, cov = zip(*scale_steps, strict=True)
        vo_steps = VOScaleSteps(
            np.array(i0),
            np.array(i1),
            np.stack(Tb),
            np.stack(u),
            np.stack(cov),
            gc.robust_kernel,
            robust_threshold(6, gc.robust_quantile) if gc.robust_kernel != "none" else 0.0,
        )
        if gc.vo_scale != "off":
            vo_scale = vo_steps
    R0 = np.eye(3)
    if att is not None:
        rp = att.roll_pitch()[0]
        R0 = rpy_to_matrix(rp[0], rp[1], 0.0)
    T_start = np.eye(4)
    T_start[:3, :3] = R0

    # --- dead reckoning: wheel-only, VO-only, initial guess
    chord = jl_so3(log_so3(R_gyro)) @ np.array([1.0, 0.0, 0.0])
    wheel_steps = _steps(R_gyro, travel_r0[:, None] * chord)
    wheel_only = compose_chain(T_start, wheel_steps)
    init_steps = wheel_steps.copy()
    vo_only = None
    if vo_steps_body:
        ks = np.array(sorted(vo_steps_body), np.int64)
        init_steps[ks] = np.stack([vo_steps_body[int(k)] for k in ks])
    if vo_used is not None and np.any(vo_used.valid):
        vo_only = vo_dead_reckoning(vo_used, T_bc, t_kf, T_start)
    init = compose_chain(T_start, init_steps)

    if have_gnss:
        A = _align_2d(init[g_idx, :3, 3], g_p)
        if A is not None:
            init = A @ init
            wheel_only = A @ wheel_only
            if vo_only is not None:
                vo_only = A @ vo_only
        else:
            shift = g_p[0] - init[g_idx[0], :3, 3]
            for P in (init, wheel_only, *(() if vo_only is None else (vo_only,))):
                P[:, :3, 3] += shift
    T_prior = init[0]
    # roll and pitch: the attitude factors measure them (the first keyframe's among them), so
    # the prior only keeps the first pose's tilt regular (0.1 rad), without counting the first
    # attitude measurement twice
    s_att = 0.1
    s_yaw = math.pi if have_gnss else math.radians(gc.first_yaw_sigma_deg)
    s_pos = 100.0 if have_gnss else gc.first_pose_sigma_m
    prior_sig = np.array([s_att, s_att, s_yaw, s_pos, s_pos, s_pos])
    add(
        gtsam.PriorFactorPose3(
            pose_key(0), gtsam.Pose3(T_prior), gtsam.noiseModel.Diagonal.Sigmas(prior_sig)
        ),
        "prior",
        0,
        0,
    )
    # the first Z: slip about 0, the gyro bias, the count starting at 0 (as measured)
    z_sig = np.array(
        [gc.slip_prior_sigma, *([gc.gyro_bias_prior_rad_s] * 3), float(count_sig[0]), 1.0]
    )
    z0 = np.zeros(Z_DIM)
    z0[Z_TRAVEL] = travel_r0[0]
    add(
        gtsam.PriorFactorVector(slip_key(0), z0, gtsam.noiseModel.Diagonal.Sigmas(z_sig)),
        "prior",
        0,
        0,
    )
    init_z = np.zeros((n, Z_DIM))
    init_z[:, Z_COUNT] = np.concatenate([[0.0], np.cumsum(travel_r0)])
    init_z[:-1, Z_TRAVEL] = travel_r0
    init_z[-1, Z_TRAVEL] = travel_r0[-1]
    for k, f in enumerate(wheel_count_factors(wheel, init_z, c_mean[:2], latent_radius)):
        add(f, "wheel_count", k, k + 1)

    info = {
        "keyframes": int(n),
        "wheel_source": speed.source,
        "rotation_source": rot_source,
        "attitude_source": None if att is None else att.source,
        # the orientation's sigma and where it came from (only with an orientation)
        "attitude_sigma": (
            att_sigma.summary() if att is not None and att.source == "orientation" else None
        ),
        "vo_factors": int(vo_idx.shape[0]),
        "vo_scale_estimated": vo_scale is not None and estimate_vo_scale,
        "radius_estimated": latent_radius,
        "calibrated": bool(cfg.calibration.calibrated),
        "gnss_factors": int(g_t.size),
        "wheel_travel_m": float(np.sum(travel)),
        "duration_s": float((t_kf[-1] - t_kf[0]) * 1e-9),
    }
    if receiver is not None:
        info["gnss_receiver"] = gnss_receiver_summary(
            receiver,
            gc.gnss_bias,
            gc.resolved_gnss_bias(receiver.name),
            gc.gnss_bias_process(receiver.name),
        )
    log.info(
        "graph: %d keyframes, %d VO, %d GNSS, wheels from %s, rotation from %s",
        n,
        info["vo_factors"],
        info["gnss_factors"],
        speed.source,
        rot_source,
    )
    return GraphProblem(
        t_ns=t_kf,
        factors=factors,
        kinds=np.array(kinds),
        span=np.array(spans, np.int64).reshape(-1, 2),
        wheel=wheel,
        initial_poses=init,
        initial_z=init_z,
        wheel_only=wheel_only,
        vo_only=vo_only,
        attitude=att,
        gnss_index=g_idx,
        gnss_position_enu_m=g_p,
        gnss_cov_3x3=g_c,
        gnss_lever_arm_m=lever,
        gnss_receiver=receiver,
        vo_index=vo_idx,
        slip_walk_travel_m=d_mid[: n - 1].copy(),
        bias_walk_sigma=bias_walk,
        vo_scale=vo_scale,
        vo_steps=vo_steps,
        estimate_vo_scale=bool(estimate_vo_scale and vo_scale is not None),
        info=info,
        constants_mean=c_mean,
        constants_cov=c_cov,
        latent_radius=latent_radius,
        calibrated=bool(cfg.calibration.calibrated),
    )
