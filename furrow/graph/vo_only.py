"""The graph of a log with stereo but no wheel data: VO steps and a constant-velocity prior.

Without wheel travel there is no slip to estimate, so the graph holds the poses X_k only:

- the VO relative poses as robust ``BetweenFactorPose3`` through T_body_cam, with their
  covariances (the same factors as the full graph, :mod:`furrow.graph.builder`);
- a prior on the first pose (the world frame is the first body frame, level up to 0.1 rad:
  nothing in the log tells the tilt);
- a constant-velocity motion prior on every three consecutive keyframes, white-noise
  acceleration:

      e_k = u_k+1 / dt_k+1 - u_k / dt_k,   u_k = [Log(R_k^T R_k+1), R_k^T (p_k+1 - p_k)]

  (u_k / dt_k is step k's mean body twist; a constant twist makes every step alike), with
  sigma q sqrt((dt_k + dt_k+1) / 2) per axis, q = ``graph.motion_prior_accel_m_s2_sqrt_hz``
  (translation) and ``graph.motion_prior_angular_accel_rad_s2_sqrt_hz`` (rotation). With the
  defaults (2 m/s^2/sqrt(Hz), 1 rad/s^2/sqrt(Hz)) two 10 Hz steps may differ by 6 cm and
  0.03 rad, several times a stereo VO step's own sigma (mm to cm, 1e-3 rad), so the prior
  does not fight the VO; it carries the trajectory across a failed VO step (constant
  velocity) and keeps the system regular there.

The motion prior has no native GTSAM factor; like the wheel-slip factor it is evaluated for
all keyframes at once in numpy (:class:`MotionPriorBlock`) and appended to the natively
linearised graph in the smoothers' Python-driven Gauss-Newton (../shared/PITFALLS.md).
"""

from __future__ import annotations

import logging
import math
import time

import gtsam
import numpy as np

from furrow.config import FurrowConfig
from furrow.errors import DataError, EstimationError
from furrow.graph.factors import (
    extract_poses,
    relative_motion,
    relative_motion_jacobians,
    vo_body_factor,
    vo_measurement_in_body,
)
from furrow.graph.inputs import RelativeMotions
from furrow.graph.keys import pose_key
from furrow.graph.lie import log_so3
from furrow.graph.result import SmoothedRun, forward_speed_m_s
from furrow.streams import Run

__all__ = ["MotionPriorBlock", "NO_WHEELS_REASON", "smooth_vo_only"]

log = logging.getLogger(__name__)

NO_WHEELS_REASON = "no wheel encoders or wheel odometry: no wheel travel, so no slip"
"""Why a VO-only SmoothedRun's slip and travel-reduction fields are NaN (``stats``)."""


class MotionPriorBlock:
    """The constant-velocity prior on keyframes 0..N-1 (module docstring), in numpy.

    ``dt_s`` (N - 1,) the keyframe intervals; ``q`` (6,) the white-noise acceleration per axis
    [rot x3, trans x3]. The same interface as the wheel-slip block (``evaluate`` /
    ``push_linear``) for :func:`furrow.graph.smoothers.gauss_newton`.
    """

    def __init__(self, dt_s: np.ndarray, q: np.ndarray) -> None:
        self.dt = np.asarray(dt_s, np.float64)
        n = self.dt.size + 1
        mid = 0.5 * (self.dt[:-1] + self.dt[1:])
        self.sigma = np.asarray(q, np.float64)[None, :] * np.sqrt(mid)[:, None]  # (N - 2, 6)
        self._keys = [pose_key(k) for k in range(n)]
        self._unit = gtsam.noiseModel.Unit.Create(6)

    def __len__(self) -> int:
        return max(self.dt.size - 1, 0)

    def residuals(self, poses: np.ndarray, jacobians: bool = True) -> tuple[np.ndarray, ...]:
        """Whitened residuals (N - 2, 6) at ``poses`` (N, 4, 4) and, with ``jacobians``, the
        whitened (N - 2, 6, 6) blocks on X_k, X_k+1, X_k+2 (GTSAM's Pose3 tangent)."""
        R_rel, t_rel = relative_motion(poses[:-1], poses[1:])
        phi = log_so3(R_rel)
        v = np.concatenate([phi, t_rel], axis=1) / self.dt[:, None]
        r = (v[1:] - v[:-1]) / self.sigma
        if not jacobians:
            return (r,)
        H0, H1 = relative_motion_jacobians(R_rel, t_rel, phi)
        H0 = H0 / self.dt[:, None, None]
        H1 = H1 / self.dt[:, None, None]
        w = 1.0 / self.sigma[:, :, None]
        return r, -w * H0[:-1], w * (H0[1:] - H1[:-1]), w * H1[1:]

    def evaluate(
        self, values: gtsam.Values, kf: np.ndarray
    ) -> tuple[float, tuple[np.ndarray, ...] | None]:
        """0.5 * sum of squared whitened residuals at ``values`` (all N keyframes) and the
        linearisation to hand to :meth:`push_linear`."""
        if len(self) == 0:
            return 0.0, None
        out = self.residuals(extract_poses(values))
        return 0.5 * float(np.sum(out[0] ** 2)), out

    def push_linear(self, gfg: gtsam.GaussianFactorGraph, lin: tuple[np.ndarray, ...]) -> None:
        """Append one JacobianFactor per keyframe triple (whitened A, b = -r) to ``gfg``."""
        r, A, B, C = lin
        keys, unit, jf = self._keys, self._unit, gtsam.JacobianFactor
        for k in range(r.shape[0]):
            gfg.push_back(jf(keys[k], A[k], keys[k + 1], B[k], keys[k + 2], C[k], -r[k], unit))


def smooth_vo_only(
    run: Run, config: FurrowConfig | None, vo: RelativeMotions | None
) -> SmoothedRun:
    """Smooth a run that has VO but no wheel data (module docstring): poses, forward speed and
    pose covariances; the slip and travel-reduction fields are NaN (``stats["slip_note"]``
    says why), ``wheel_only`` is None and ``vo_only`` the VO steps chained.

    Keyframes are the VO frame times (gaps filled at ``graph.keyframe_rate_hz``). GNSS and IMU
    are not used in this graph (``stats["unused_streams"]`` names them).

    Raises:
        DataError: no wheel data and no valid VO step (names the settings to check).
        EstimationError: fewer than 3 keyframes, or the system is singular.
    """
    from furrow.graph.builder import select_keyframes, vo_dead_reckoning
    from furrow.graph.smoothers import _selected_inverse, gauss_newton, solver_stats, start_at

    cfg = config or FurrowConfig()
    gc = cfg.graph
    if vo is None or len(vo) == 0 or not gc.use_vo or not np.any(vo.valid):
        why = "graph.use_vo is off" if not gc.use_vo else "and no valid VO step"
        if gc.use_vo and run.stereo is None:
            why = "and no stereo images for VO"
        raise DataError(
            f"run {run.name!r}: no wheel encoders (wheels), no wheel odometry (wheel_odom) "
            f"{why}; the graph needs one of them (check sensors.topics.wheels / wheel_odom, "
            "or left_image / right_image and graph.use_vo)"
        )
    t_vo = vo.times_ns()
    t_kf, _ = select_keyframes(
        int(t_vo[0]), int(t_vo[-1]), t_vo, np.zeros(0, np.int64), gc.keyframe_rate_hz, 0
    )
    n = t_kf.size
    if n < 3:
        raise EstimationError(
            f"run {run.name!r}: {n} VO keyframes; a VO-only graph needs at least 3"
        )
    dt = np.diff(t_kf) * 1e-9
    T_bc = cfg.sensors.T_body_cam()
    c_mean, _ = cfg.calibration.constants_prior(cfg.vehicle, gc.vo_scale_prior_sigma)
    vo_gain = 1.0 + float(c_mean[2])  # the calibrated VO scale, as in the full graph

    graph = gtsam.NonlinearFactorGraph()
    a = np.searchsorted(t_kf, vo.t0_ns)
    b = np.searchsorted(t_kf, vo.t1_ns)
    ok = vo.valid & (a < n) & (b < n)
    ok &= (t_kf[np.minimum(a, n - 1)] == vo.t0_ns) & (t_kf[np.minimum(b, n - 1)] == vo.t1_ns)
    for i in np.flatnonzero(ok):
        T_rel = vo.T_rel[i].copy()
        T_rel[:3, 3] *= vo_gain
        Tb, cov_b = vo_measurement_in_body(T_rel, vo.cov_6x6[i] * gc.vo_covariance_scale, T_bc)
        graph.add(
            vo_body_factor(int(a[i]), int(b[i]), Tb, cov_b, gc.robust_kernel, gc.robust_quantile)
        )
    n_vo = int(ok.sum())
    prior_sig = np.array(
        [0.1, 0.1, math.radians(gc.first_yaw_sigma_deg), *([gc.first_pose_sigma_m] * 3)]
    )
    graph.add(
        gtsam.PriorFactorPose3(
            pose_key(0), gtsam.Pose3(np.eye(4)), gtsam.noiseModel.Diagonal.Sigmas(prior_sig)
        )
    )
    q = np.array(
        [gc.motion_prior_angular_accel_rad_s2_sqrt_hz] * 3
        + [gc.motion_prior_accel_m_s2_sqrt_hz] * 3
    )
    block = MotionPriorBlock(dt, q)

    vo_chain = vo_dead_reckoning(vo, T_bc, t_kf, np.eye(4))
    values = gtsam.Values()
    for k in range(n):
        values.insert(pose_key(k), gtsam.Pose3(vo_chain[k]))
    order = gtsam.Ordering()
    for k in range(n):
        order.push_back(pose_key(k))
    kf = np.arange(n)
    values, st = gauss_newton(
        graph, block, values, kf, gc.max_iterations, gc.relative_tolerance, order
    )
    poses = extract_poses(values)

    t0 = time.perf_counter()
    cov = None
    if gc.covariances == "slip+pose":
        gfg = graph.linearize(values)
        lin = block.evaluate(values, kf)[1]
        if lin is not None:
            block.push_linear(gfg, lin)
        try:
            sig = _selected_inverse(gfg.eliminateSequential(order))
        except RuntimeError as ex:
            raise EstimationError(
                f"run {run.name!r}: the VO-only system is singular ({str(ex).splitlines()[0]})"
            ) from None
        cov = np.stack([sig[(pose_key(k), pose_key(k))] for k in range(n)])
    unused = [name for name, s in (("IMU", run.imu), ("GNSS", run.gnss)) if s is not None]
    stats = {
        "graph": "vo_only",
        "keyframes": int(n),
        "vo_factors": n_vo,
        "gnss_factors": 0,
        "motion_prior": "constant velocity (white-noise acceleration)",
        "motion_prior_accel_m_s2_sqrt_hz": gc.motion_prior_accel_m_s2_sqrt_hz,
        "motion_prior_angular_accel_rad_s2_sqrt_hz": gc.motion_prior_angular_accel_rad_s2_sqrt_hz,
        "slip_note": NO_WHEELS_REASON,
        "unused_streams": unused,
        **solver_stats(st, t0),
        "duration_s": float((t_kf[-1] - t_kf[0]) * 1e-9),
    }
    log.info(
        "VO-only graph: %d keyframes, %d VO steps, cost %.4g -> %.4g in %d iterations",
        n,
        n_vo,
        st.initial_error,
        st.final_error,
        st.iterations,
    )
    nan = np.full(n, np.nan)
    return SmoothedRun(
        t_ns=t_kf,
        T_world_body=poses,
        speed_m_s=forward_speed_m_s(t_kf, poses),
        slip=nan.copy(),
        slip_std=nan.copy(),
        gyro_bias_rad_s=np.zeros((n, 3)),
        pose_cov_6x6=cov,
        wheel_travel_m=np.zeros(n),
        travel_reduction=float("nan"),
        travel_reduction_std=None,
        wheel_only=None,
        vo_only=start_at(vo_chain, poses[0]),
        smoother="batch",
        stats=stats,
        calibrated=bool(cfg.calibration.calibrated),
    )
