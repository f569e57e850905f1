"""Stereo visual odometry: relative motions of the left camera with 6x6 covariances.

The pipeline per stereo pair (one pair decoded at a time, so memory does not grow with the
run's length):

1. rectify when the calibration says the pair is raw (``cv2.stereoRectify``), convert to grey,
   subtract a blur (``VOConfig.highpass_sigma_px``: Lucas-Kanade is not robust to a change of
   exposure or a cloud shadow, which on the simulated concrete lost the tracks every few
   seconds);
2. track the current keyframe's features into the frame with pyramidal KLT, from the
   keyframe's image (default; ``track_from="previous"`` chains frame to frame), started at
   their projection under a constant-velocity prediction, each track corrected for its window's
   texture centroid times the local flow gradient (``track_bias_correction``);
3. PnP with RANSAC on the keyframe's triangulated points (pycolmap LO-RANSAC or OpenCV's
   classic ``solvePnPRansac``, ``VOConfig.pnp``);
4. match the inliers left-right along the epipolar line (KLT with a left-right consistency
   check, gated by the predicted disparity), the disparities corrected for the window's
   texture centroid times the local disparity gradient (``stereo_bias_correction``: on the
   ground that bias, 0.03-0.1 px, passed for a disparity offset and moved the scale with the
   ground's texture; :func:`furrow.estimation.stereo_frontend.window_bias`);
5. refine pose and points on the stereo reprojection error of both frames (two-view stereo
   bundle adjustment in ``(u, disparity, v)``, points eliminated by the Schur complement,
   :func:`furrow.estimation.vo_refine.refine_two_view`), by default with a disparity offset
   of the stereo rig estimated jointly and carried from frame to frame (self-calibration: on
   the KITTI excerpt the measured disparities are ~0.2-0.3 px short, which made far points
   give 1.8 % longer steps than near ones; each frame's prior on it is the estimate at its
   keyframe, since frames tracked from one keyframe share its observations); the pixel noise
   of each kind of observation is estimated from the frame's residuals (variance components),
   observations
   beyond ``refine_gate_sigma`` of it are dropped, and the pose covariance is the inverse
   Schur-reduced information of the weighted problem;
6. decide whether the frame is a new keyframe (travel, rotation, elapsed time or lost tracks,
   so that a slow vehicle's 6 cm steps are not chained one by one); a new keyframe gets its
   features topped up by bucketed corners matched left-right and triangulated.

A frame where any step fails is flagged in its :class:`FrameQuality` and skipped: the next
frame is tracked from the keyframe (or the last good frame) again, so the next relative
motion is measured across the gap; nothing is interpolated. After ``max_lost_frames``
failures in a row a new segment starts with no relative motion linking it to the previous
one.

Frames and conventions: camera optical frame (x right, y down, z forward) of the *left*
camera; ``T_a_b`` is the pose of frame b in frame a. Covariances are in GTSAM ``Pose3``
tangent order ``[rot (rad), trans (m)]`` with right perturbation ``T = T_hat Exp(xi)``, i.e.
directly usable as the noise model of a ``gtsam.BetweenFactorPose3``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from furrow.config import VOConfig
from furrow.errors import DataError
from furrow.estimation.affine_track import AFFINE_NEIGHBOURS, refine_affine
from furrow.estimation.stereo_frontend import (
    Rectifier,
    detect_bucketed,
    highpass,
    match_stereo,
    track_klt,
    window_bias,
)
from furrow.estimation.vo_pnp import solve_pnp_ransac
from furrow.estimation.vo_refine import (
    adjoint_pose3,
    refine_two_view,
    se3_exp,
    se3_inverse,
    se3_log,
    stereo_project,
    triangulate,
)
from furrow.streams import StereoCalibration, StereoSequence

__all__ = [
    "FrameQuality",
    "RelativeMotion",
    "StereoVO",
    "VOResult",
    "run_vo",
    "vo_of_run",
    "vo_settings",
]

log = logging.getLogger(__name__)

STAGES = ("decode", "rectify", "track", "pnp", "stereo", "refine", "keyframe")


@dataclass(frozen=True)
class FrameQuality:
    """Quality record of one stereo pair.

    ``tracked``: keyframe features tracked into this frame; ``stereo``: of the PnP inliers,
    those matched left-right; ``inliers``: points kept by the refinement; ``mean_reproj_px``:
    mean left-image reprojection error of the inliers over both frames; ``motion_m``: distance
    from the reference keyframe (NaN when failed); ``disparity_offset_px`` the stereo
    disparity offset in use after the frame (``VOConfig.estimate_disparity_offset``).
    ``failed`` frames carry a ``reason`` and contribute no motion.
    """

    index: int
    t_ns: int
    keyframe: bool
    failed: bool
    reason: str
    tracked: int
    pnp_inliers: int
    stereo: int
    inliers: int
    mean_reproj_px: float
    motion_m: float
    segment: int
    disparity_offset_px: float = float("nan")


@dataclass(frozen=True)
class RelativeMotion:
    """Motion of the left camera between two consecutive keyframes of one segment.

    ``T_from_to`` (4x4) is the pose of the later camera in the earlier one; ``cov_6x6`` its
    covariance, GTSAM ``Pose3`` tangent ``[rot, trans]``, right perturbation.
    """

    from_keyframe: int
    to_keyframe: int
    t_from_ns: int
    t_to_ns: int
    T_from_to: np.ndarray
    cov_6x6: np.ndarray
    inliers: int
    sigma_px: float

    def in_body(self, T_body_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: N803
        """The same motion of the body frame: ``(T_bodyfrom_bodyto, cov_6x6)``.

        ``T_b = T_body_cam T_c T_body_cam^-1``; the covariance moves with the adjoint of
        ``T_body_cam`` (same tangent convention).
        """
        T_bc = np.asarray(T_body_cam, float)
        T = T_bc @ self.T_from_to @ se3_inverse(T_bc)
        A = adjoint_pose3(T_bc)
        return T, A @ self.cov_6x6 @ A.T


@dataclass(frozen=True)
class VOResult:
    """Visual odometry of one stereo sequence.

    ``t_ns`` (N,) keyframe times; ``T_world_cam`` (N, 4, 4) keyframe poses of the left camera,
    world = the first keyframe's camera frame; ``segment`` (N,) segment number (a new segment
    starts after ``max_lost_frames`` failures; its first pose repeats the last pose of the
    previous segment and no motion links the two); ``frame_index`` (N,) index of each keyframe
    in the sequence; ``motions`` the relative motions between consecutive keyframes;
    ``quality`` one record per stereo pair; ``timing_s`` seconds per stage;
    ``disparity_offset_px`` the stereo disparity offset at the end of the run (the final
    estimate with ``disparity_offset_estimated``, else the fixed value; NaN when not known),
    its standard deviation ``disparity_offset_sigma_px`` (NaN when fixed) and
    ``image_width_px`` the width of the images it is in px of.
    """

    t_ns: np.ndarray
    T_world_cam: np.ndarray
    segment: np.ndarray
    frame_index: np.ndarray
    motions: list[RelativeMotion]
    quality: list[FrameQuality]
    timing_s: dict[str, float] = field(default_factory=dict)
    disparity_offset_px: float = float("nan")
    disparity_offset_sigma_px: float = float("nan")
    disparity_offset_estimated: bool = False
    image_width_px: int = 0

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @property
    def n_failed(self) -> int:
        """Number of flagged stereo pairs."""
        return sum(q.failed for q in self.quality)

    def T_world_body(self, T_body_cam: np.ndarray) -> np.ndarray:  # noqa: N802, N803
        """(N, 4, 4) body poses, world = the body frame at the first keyframe."""
        T_bc = np.asarray(T_body_cam, float)
        return T_bc @ self.T_world_cam @ se3_inverse(T_bc)


@dataclass
class _Keyframe:
    number: int
    index: int
    t_ns: int
    z: np.ndarray  # (N, 3) u_left, u_right, v px
    X: np.ndarray  # (N, 3) points in this keyframe's rectified left frame, m


class StereoVO:
    """Streaming stereo VO: feed pairs with :meth:`process`, collect with :meth:`result`."""

    def __init__(self, calibration: StereoCalibration, config: VOConfig | None = None) -> None:
        self.cfg = config or VOConfig()
        self.rect = Rectifier.from_calibration(calibration)
        self.width_px = int(calibration.width)
        self.K = self.rect.intrinsics
        A = np.eye(4)
        A[:3, :3] = self.rect.R_cam_rect
        self._A, self._A_inv = A, se3_inverse(A)
        self.timing = dict.fromkeys(STAGES, 0.0)
        self._kf: _Keyframe | None = None
        self._uv: np.ndarray = np.zeros((0, 2))  # keyframe features in the last good frame
        self._alive: np.ndarray = np.zeros(0, bool)
        self._prev: np.ndarray | None = None
        self._kf_img: np.ndarray | None = None
        self._kf_img_right: np.ndarray | None = None
        self._prev_t_ns = 0
        self._T_kf_prev = np.eye(4)
        self._step: np.ndarray | None = None  # T_prevprev_prev of the last good step
        self._step_dt = 0.0
        self._lost = 0
        self._segment = 0
        self._sigmas: tuple[float, ...] | None = None  # last noise estimate (warm start)
        # disparity offset (true = measured + offset) and its variance, px
        self._delta = float(self.cfg.disparity_offset_px)
        self._delta_var = float(self.cfg.disparity_offset_prior_sigma_px) ** 2
        # the offset's estimate at the current keyframe: the prior of every frame tracked from
        # it (a frame's posterior is not the next frame's prior: both see the keyframe's
        # observations, and chaining them would count those again at every frame)
        self._delta_kf, self._delta_var_kf = self._delta, self._delta_var
        # per keyframe motion: (T_rect, offset used, d xi / d offset) for the back-correction
        self._motion_offset: list[tuple[np.ndarray, float, np.ndarray | None]] = []
        self._T_world_kf = np.eye(4)  # rectified frame
        self._n = 0
        self._kf_t: list[int] = []
        self._kf_T: list[np.ndarray] = []
        self._kf_seg: list[int] = []
        self._kf_idx: list[int] = []
        self._motions: list[RelativeMotion] = []
        self._quality: list[FrameQuality] = []

    # ------------------------------------------------------------------ helpers
    def _tic(self) -> float:
        return time.perf_counter()

    def _toc(self, stage: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.timing[stage] += t1 - t0
        return t1

    def _to_cam(self, T_rect: np.ndarray) -> np.ndarray:
        return self._A @ T_rect @ self._A_inv

    def _record(self, index: int, t_ns: int, **kw) -> FrameQuality:
        base = dict(
            keyframe=False,
            failed=False,
            reason="",
            tracked=0,
            pnp_inliers=0,
            stereo=0,
            inliers=0,
            mean_reproj_px=float("nan"),
            motion_m=float("nan"),
        )
        base.update(kw)
        q = FrameQuality(
            index=index,
            t_ns=int(t_ns),
            segment=self._segment,
            disparity_offset_px=self._delta,
            **base,
        )
        self._quality.append(q)
        if q.failed:
            log.debug("frame %d (t=%d ns) failed: %s", index, t_ns, q.reason)
        return q

    def _fail(self, index: int, t_ns: int, reason: str, **kw) -> FrameQuality:
        self._lost += 1
        if self._kf is not None and self._lost > self.cfg.max_lost_frames:
            log.warning(
                "VO lost for %d frames at t=%d ns: starting segment %d",
                self._lost,
                t_ns,
                self._segment + 1,
            )
            self._T_world_kf = self._T_world_kf @ self._T_kf_prev
            self._kf = None
            self._segment += 1
            self._step = None
        return self._record(index, t_ns, failed=True, reason=reason, **kw)

    def _new_features(
        self, left: np.ndarray, right: np.ndarray, existing_uv: np.ndarray, existing_d: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Bucketed corners not near ``existing_uv``, matched left-right: (M, 3) z, (M, 3) X."""
        c = self.cfg
        h, w = left.shape
        n_b = (w // c.bucket_px + 1) * (h // c.bucket_px + 1)
        per_bucket = max(1, math.ceil(c.max_features / n_b))
        uv = detect_bucketed(
            left,
            existing_uv,
            bucket_px=c.bucket_px,
            per_bucket=per_bucket,
            detector=c.detector,
            fast_threshold=c.fast_threshold,
            min_distance_px=c.min_feature_distance_px,
            border_px=c.klt_window_px // 2 + 2,
        )
        if uv.shape[0] == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        guess = None
        if existing_d.size >= 10:
            guess = _disparity_prior(existing_uv, existing_d, uv, h)
        u_r, ok = match_stereo(
            left,
            right,
            uv,
            guess,
            window_px=c.stereo_window_px,
            levels=c.stereo_levels,
            max_dy_px=c.stereo_max_dy_px,
            lr_check_px=c.stereo_lr_check_px,
            min_disparity_px=c.min_disparity_px,
            bias_correction=c.stereo_bias_correction,
        )
        z = np.column_stack([uv[ok, 0], u_r[ok], uv[ok, 1]]).astype(float)
        return z, self._triangulate(z)

    def _triangulate(self, z: np.ndarray) -> np.ndarray:
        """Points from raw stereo observations, with the current disparity offset."""
        return triangulate(z[:, 0], z[:, 1] - self._delta, z[:, 2], self.K)

    def _make_keyframe(self, index, t_ns, left, right, z_keep: np.ndarray) -> int:
        """Set a new keyframe from kept stereo observations plus new corners; returns its size."""
        t0 = self._tic()
        X_keep = self._triangulate(z_keep)
        z_new, X_new = self._new_features(
            left, right, z_keep[:, [0, 2]], z_keep[:, 0] - z_keep[:, 1]
        )
        self._set_keyframe(
            index, t_ns, left, np.vstack([z_keep, z_new]), np.vstack([X_keep, X_new]), right
        )
        self._toc("keyframe", t0)
        return self._kf.z.shape[0]

    def _set_keyframe(
        self,
        index: int,
        t_ns: int,
        left: np.ndarray,
        z: np.ndarray,
        X: np.ndarray,
        right: np.ndarray | None = None,
    ) -> None:
        self._kf = _Keyframe(len(self._kf_t), index, int(t_ns), z, X)
        self._kf_img = left
        self._kf_img_right = right
        self._uv = z[:, [0, 2]].copy()
        self._alive = np.ones(z.shape[0], bool)
        self._T_kf_prev = np.eye(4)
        self._kf_t.append(int(t_ns))
        self._kf_T.append(self._T_world_kf.copy())
        self._kf_seg.append(self._segment)
        self._kf_idx.append(index)

    def _track(
        self, src_img: np.ndarray, dst_img: np.ndarray, src: np.ndarray, guess: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """LK from ``src`` in ``src_img`` to ``dst_img`` (started at ``guess``), each track
        corrected for where its texture sits in the window (``track_bias_correction``)."""
        c = self.cfg
        dst, ok = track_klt(
            src_img,
            dst_img,
            src,
            guess,
            window_px=c.klt_window_px,
            levels=c.klt_levels,
            max_error=c.klt_max_error,
        )
        if (c.track_affine or c.track_bias_correction) and ok.sum() >= AFFINE_NEIGHBOURS:
            k = np.flatnonzero(ok)  # both fit the flow over its AFFINE_NEIGHBOURS nearest
            if c.track_affine:
                dst[k], ok[k] = refine_affine(src_img, dst_img, src[k], dst[k], c.klt_window_px)
            else:
                dst[k] -= window_bias(src_img, src[k], dst[k] - src[k], c.klt_window_px)
        return dst, ok

    def _track_right(
        self, R: np.ndarray, z_kf: np.ndarray, uv: np.ndarray, d_pred: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Right positions in this frame by tracking the keyframe's right matches in the right
        image (the circle left-kf -> left, right-kf -> right): ``u_right`` (N,) and an ok mask.

        The step's length rests on each point's disparity change between the keyframe and the
        frame, ~3 px over a 0.2 m step at 2 m, so a stereo matcher's bias that differs between
        a fresh keyframe match and this frame's match (the window sees the point's texture
        larger) moves the scale 10x more than the same bias on the depth; tracked from the
        keyframe's own right match, a point's right position shares its keyframe's bias."""
        c = self.cfg
        src = np.ascontiguousarray(z_kf[:, [1, 2]], np.float32)
        guess = np.column_stack([uv[:, 0] - d_pred, uv[:, 1]]).astype(np.float32)
        pr, ok = self._track(self._kf_img_right, R, src, guess)
        d = uv[:, 0] - pr[:, 0]
        ok &= (np.abs(pr[:, 1] - uv[:, 1]) <= c.stereo_max_dy_px) & (d >= c.min_disparity_px)
        return pr[:, 0].astype(np.float64), ok

    # ------------------------------------------------------------------ main step
    def process(self, t_ns: int, left: np.ndarray, right: np.ndarray) -> FrameQuality:
        """Process one stereo pair (uint8 grey or RGB); returns its quality record."""
        c = self.cfg
        index = self._n
        self._n += 1
        t0 = self._tic()
        L, R = self.rect(left, right)
        if c.highpass_sigma_px > 0:
            L, R = highpass(L, c.highpass_sigma_px), highpass(R, c.highpass_sigma_px)
        t0 = self._toc("rectify", t0)

        if self._kf is None:  # (re)initialise
            z, X = self._new_features(L, R, np.zeros((0, 2)), np.zeros(0))
            self._toc("keyframe", t0)
            if z.shape[0] < c.min_inliers:
                return self._fail(
                    index, t_ns, "initialisation: too few stereo features", stereo=int(z.shape[0])
                )
            self._set_keyframe(index, t_ns, L, z, X, R)
            self._prev, self._prev_t_ns, self._lost = L, int(t_ns), 0
            return self._record(
                index,
                t_ns,
                keyframe=True,
                stereo=int(z.shape[0]),
                inliers=int(z.shape[0]),
                motion_m=0.0,
            )

        kf = self._kf
        # ---- prediction (constant velocity over the elapsed time)
        dt = (int(t_ns) - self._prev_t_ns) * 1e-9
        T_pred = self._T_kf_prev
        if self._step is not None and self._step_dt > 0 and dt > 0:
            T_pred = T_pred @ se3_exp(se3_log(self._step) * min(dt / self._step_dt, 5.0))
        idx = np.flatnonzero(self._alive)
        X = kf.X[idx]
        P = (X - T_pred[:3, 3]) @ T_pred[:3, :3]
        guess = self._uv[idx].astype(np.float32).copy()
        front = P[:, 2] > 0.3
        if front.any():
            guess[front] = stereo_project(P[front], self.K)[:, [0, 2]]
        # ---- track (from the keyframe image by default: chaining frame-to-frame LK over a
        # slow vehicle's sub-pixel steps accumulates LK's sub-pixel bias)
        if c.track_from == "keyframe":
            src_img, src_uv = self._kf_img, kf.z[idx][:, [0, 2]]
        else:
            src_img, src_uv = self._prev, self._uv[idx]
        uv, ok = self._track(src_img, L, src_uv, guess)
        t0 = self._toc("track", t0)
        n_tracked = int(ok.sum())
        if n_tracked < c.min_inliers:
            return self._fail(index, t_ns, "too few tracked features", tracked=n_tracked)
        idx, uv, X = idx[ok], uv[ok], X[ok]
        # ---- PnP
        pnp = solve_pnp_ransac(
            X,
            uv,
            self.K,
            method=c.pnp,
            threshold_px=c.pnp_threshold_px,
            max_iterations=c.pnp_max_iterations,
            seed=index,
        )
        t0 = self._toc("pnp", t0)
        n_pnp = int(pnp.inliers.sum())
        if pnp.T_ref_cur is None or n_pnp < c.min_inliers:
            return self._fail(
                index, t_ns, "PnP: too few inliers", tracked=n_tracked, pnp_inliers=n_pnp
            )
        T = pnp.T_ref_cur
        m = pnp.inliers
        idx, uv, X = idx[m], uv[m], X[m]
        # ---- left-right matching at the current frame, gated by the predicted disparity
        P = (X - T[:3, 3]) @ T[:3, :3]
        front = P[:, 2] > 0.3
        d_pred = np.where(front, self.K.fx * self.K.baseline_m / np.maximum(P[:, 2], 0.3), 0.0)
        d_pred = d_pred - self._delta  # as measured
        if c.stereo_current == "track" and self._kf_img_right is not None:
            u_r, ok_s = self._track_right(R, kf.z[idx], uv, d_pred)
        else:
            u_r, ok_s = match_stereo(
                L,
                R,
                uv,
                d_pred,
                window_px=c.stereo_window_px,
                levels=2,
                max_dy_px=c.stereo_max_dy_px,
                lr_check_px=c.stereo_lr_check_px,
                min_disparity_px=c.min_disparity_px,
                bias_correction=c.stereo_bias_correction,
            )
        ok_s &= np.abs((uv[:, 0] - u_r) - d_pred) <= c.stereo_gate_px
        t0 = self._toc("stereo", t0)
        n_stereo = int(ok_s.sum())
        if n_stereo < c.min_inliers:
            return self._fail(
                index,
                t_ns,
                "stereo: too few left-right matches (swapped or unsynchronised cameras?)",
                tracked=n_tracked,
                pnp_inliers=n_pnp,
                stereo=n_stereo,
            )
        z_cur = np.column_stack([uv[:, 0], np.where(ok_s, u_r, np.nan), uv[:, 1]])
        # ---- refinement
        res = refine_two_view(
            kf.z[idx],
            z_cur,
            X,
            T,
            self.K,
            huber_px=c.refine_huber_px,
            outlier_px=c.refine_outlier_px,
            max_iterations=c.refine_iterations,
            sigma_floor_px=c.sigma_floor_px,
            disparity_sigma_floor_px=c.disparity_sigma_floor_px,
            disparity_inflation=c.disparity_sigma_inflation,
            sigmas_init_px=self._sigmas,
            gate_sigma=c.refine_gate_sigma,
            disparity_offset_px=self._delta_kf,
            estimate_disparity_offset=c.estimate_disparity_offset,
            disparity_offset_prior_sigma_px=math.sqrt(
                self._delta_var_kf + c.disparity_offset_walk_px**2
            ),
        )
        t0 = self._toc("refine", t0)
        n_in = int(res.inliers.sum())
        if np.all(np.isfinite(res.sigmas_px)):
            self._sigmas = res.sigmas_px
        kw = dict(
            tracked=n_tracked,
            pnp_inliers=n_pnp,
            stereo=n_stereo,
            inliers=n_in,
            mean_reproj_px=res.mean_reproj_px,
        )
        if n_in < c.min_inliers or not np.all(np.isfinite(res.cov_6x6)):
            return self._fail(index, t_ns, "refinement: too few inliers", **kw)
        T = res.T_ref_cur
        # ---- plausibility of the step from the last good frame
        step = se3_inverse(self._T_kf_prev) @ T
        dt_ok = max(dt, 1e-3)
        speed = float(np.linalg.norm(step[:3, 3])) / dt_ok
        rate = math.degrees(float(np.linalg.norm(se3_log(step)[:3]))) / dt_ok
        if speed > c.max_speed_m_s or rate > c.max_rotation_rate_deg_s:
            return self._fail(
                index, t_ns, f"implausible motion ({speed:.1f} m/s, {rate:.0f} deg/s)", **kw
            )
        # ---- accept the frame
        self._lost = 0
        if c.estimate_disparity_offset and math.isfinite(res.disparity_offset_sigma_px):
            self._delta = res.disparity_offset_px
            self._delta_var = res.disparity_offset_sigma_px**2
        self._step, self._step_dt = step, dt
        self._T_kf_prev = T
        self._prev, self._prev_t_ns = L, int(t_ns)
        keep = res.inliers
        alive = np.zeros_like(self._alive)
        alive[idx[keep]] = True
        self._alive = alive
        self._uv[idx[keep]] = uv[keep]
        dist = float(np.linalg.norm(T[:3, 3]))
        rot = math.degrees(float(np.linalg.norm(se3_log(T)[:3])))
        elapsed = (int(t_ns) - kf.t_ns) * 1e-9
        is_kf = (
            dist >= c.min_keyframe_motion_m
            or rot >= c.min_keyframe_rotation_deg
            or elapsed >= c.max_keyframe_interval_s
            or n_in < c.keyframe_min_tracked_fraction * kf.z.shape[0]
        )
        if is_kf:
            Ad = adjoint_pose3(self._A)
            # the image-noise covariance under-reports errors that persist from step to step:
            # scaled by the calibrated VOConfig.covariance_scale (see its description)
            cov_cam = c.covariance_scale * (Ad @ res.cov_6x6 @ Ad.T) + _model_error_cov(T, c)
            self._motions.append(
                RelativeMotion(
                    from_keyframe=kf.number,
                    to_keyframe=kf.number + 1,
                    t_from_ns=kf.t_ns,
                    t_to_ns=int(t_ns),
                    T_from_to=self._to_cam(T),
                    cov_6x6=0.5 * (cov_cam + cov_cam.T),
                    inliers=n_in,
                    sigma_px=res.sigma_px,
                )
            )
            self._motion_offset.append((T.copy(), res.disparity_offset_px, res.offset_gain))
            self._delta_kf, self._delta_var_kf = self._delta, self._delta_var
            self._T_world_kf = self._T_world_kf @ T
            z_keep = z_cur[keep]
            z_keep = z_keep[np.isfinite(z_keep[:, 1])]
            self._make_keyframe(index, t_ns, L, R, z_keep)
        return self._record(index, t_ns, keyframe=is_kf, motion_m=dist, **kw)

    def result(self) -> VOResult:
        """The keyframe trajectory, relative motions and quality records so far.

        With ``VOConfig.disparity_offset_backcorrect`` (and the offset estimated), every
        motion is moved to the offset's latest estimate (which has seen every frame so far),
        to first order: ``T Exp(g (delta_last - delta_k))`` with ``g`` the motion's pose
        change per px of offset (:attr:`TwoViewResult.offset_gain`); the keyframe poses are
        chained again from the corrected motions. The offset is a constant of the rig, but its
        estimate settles over the run: early motions made with an unsettled estimate carry a
        scale error of about ``-(delta_k - delta) / d`` at disparity ``d``.
        """
        motions = list(self._motions)
        kf_T = list(self._kf_T)
        c = self.cfg
        if c.estimate_disparity_offset and c.disparity_offset_backcorrect and motions:
            motions, kf_T = self._backcorrected(motions, kf_T)
        T = np.array([self._to_cam(T) for T in kf_T]).reshape(-1, 4, 4)
        return VOResult(
            t_ns=np.array(self._kf_t, np.int64),
            T_world_cam=T,
            segment=np.array(self._kf_seg, int),
            frame_index=np.array(self._kf_idx, int),
            motions=motions,
            quality=list(self._quality),
            timing_s=dict(self.timing),
            disparity_offset_px=float(self._delta),
            disparity_offset_sigma_px=(
                math.sqrt(self._delta_var) if c.estimate_disparity_offset else float("nan")
            ),
            disparity_offset_estimated=bool(c.estimate_disparity_offset),
            image_width_px=self.width_px,
        )

    def _backcorrected(
        self, motions: list[RelativeMotion], kf_T: list[np.ndarray]
    ) -> tuple[list[RelativeMotion], list[np.ndarray]]:
        """Motions and keyframe poses (rectified frame) moved to the latest offset estimate."""
        delta = self._delta
        by_to: dict[int, np.ndarray] = {}
        out = []
        for m, (T, d_k, gain) in zip(motions, self._motion_offset, strict=True):
            if gain is None or not np.all(np.isfinite(gain)):
                out.append(m)
                continue
            Tc = T @ se3_exp(gain * (delta - d_k))
            by_to[m.to_keyframe] = Tc
            out.append(dataclasses.replace(m, T_from_to=self._to_cam(Tc)))
        new = [kf_T[0]] if kf_T else []
        for j in range(1, len(kf_T)):
            rel = by_to.get(j)
            if rel is None:  # a segment start, or an uncorrected motion: keep its link
                rel = se3_inverse(kf_T[j - 1]) @ kf_T[j]
            new.append(new[j - 1] @ rel)
        return out, new


def _model_error_cov(T: np.ndarray, c: VOConfig) -> np.ndarray:
    """Optional calibration-error term added to a motion's covariance (zero by default):
    rotation noise ``model_rot_sigma_deg`` per axis and translation noise
    ``model_trans_sigma_frac`` of the step length per axis."""
    rot = math.radians(c.model_rot_sigma_deg) ** 2
    tr = (c.model_trans_sigma_frac * float(np.linalg.norm(T[:3, 3]))) ** 2
    return np.diag([rot, rot, rot, tr, tr, tr])


def _disparity_prior(
    uv: np.ndarray, d: np.ndarray, query: np.ndarray, height: int, band_px: int = 20
) -> np.ndarray:
    """Disparity guess per query point: median disparity of known points in its image row band."""
    nb = height // band_px + 1
    band = np.clip((uv[:, 1] // band_px).astype(int), 0, nb - 1)
    med = np.full(nb, np.nan)
    for b in np.unique(band):
        med[b] = np.median(d[band == b])
    known = np.flatnonzero(np.isfinite(med))
    if known.size == 0:
        return np.zeros(query.shape[0])
    med = np.interp(np.arange(nb), known, med[known])
    qb = np.clip((query[:, 1] // band_px).astype(int), 0, nb - 1)
    return med[qb]


def iter_timed(stereo: StereoSequence, timing: dict[str, float]) -> Iterator[tuple]:
    """Iterate a StereoSequence, adding the decode time to ``timing['decode']``."""
    it = iter(stereo)
    while True:
        t0 = time.perf_counter()
        try:
            item = next(it)
        except StopIteration:
            return
        timing["decode"] = timing.get("decode", 0.0) + time.perf_counter() - t0
        yield item


def iter_prefetched(stereo: StereoSequence, timing: dict[str, float]) -> Iterator[tuple]:
    """Iterate a StereoSequence with the next pair decoded in a background thread.

    At most two pairs are alive at a time (the one being processed and the next), so memory
    stays bounded. ``timing['decode']`` gets the decoding time (in the background) and
    ``timing['decode_wait']`` the time the caller waited for a pair. The sequence's own
    iterator is used (sequential readers such as bags stay sequential); an error while
    decoding is re-raised in the caller.
    """
    done = object()
    q: queue.Queue = queue.Queue(maxsize=1)
    stop = threading.Event()

    def produce() -> None:
        try:
            it = iter(stereo)
            while not stop.is_set():
                t0 = time.perf_counter()
                try:
                    item = next(it)
                except StopIteration:
                    break
                timing["decode"] = timing.get("decode", 0.0) + time.perf_counter() - t0
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
        except BaseException as err:  # handed to the consumer
            item = err
        else:
            item = done
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    th = threading.Thread(target=produce, name="vo-decode", daemon=True)
    th.start()
    try:
        while True:
            t0 = time.perf_counter()
            item = q.get()
            timing["decode_wait"] = timing.get("decode_wait", 0.0) + time.perf_counter() - t0
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        th.join(timeout=5.0)


VO_BLAS_THREADS = 1
"""BLAS threads while :func:`run_vo` runs (numpy's OpenBLAS and OpenCV's, via threadpoolctl).
The VO's products are a few hundred rows by 3-7 columns: OpenBLAS splits them over its
threads and its idle threads spin, so on 2 cores the default 2 threads made every stage
slower, and most of all the affine track refinement's (KITTI, bench/vo_kitti.py: 15.1 pairs/s
with 2 threads, 21.5 with 1; the tracking stage 15.0 -> 10.5 ms, the refinement 21.1 ->
13.8 ms)."""


def run_vo(
    stereo: StereoSequence, config: VOConfig | None = None, *, prefetch: bool = False
) -> VOResult:
    """Stereo visual odometry over a whole sequence, one pair decoded at a time.

    With ``prefetch`` the next pair is decoded in a background thread while the current one
    is processed (then two pairs are alive at a time; faster when a core is free).

    Returns keyframe poses ``T_world_cam`` (world = first keyframe's left camera frame),
    relative motions with 6x6 covariances (GTSAM Pose3 ``[rot, trans]``) and one quality
    record per pair. Does no file I/O.

    Raises:
        DataError: the images do not match the calibration, or the sequence is empty.
    """
    if len(stereo) == 0:
        raise DataError("stereo: the sequence has no pairs")
    vo = StereoVO(stereo.calibration, config)
    pairs = iter_prefetched if prefetch else iter_timed
    # one BLAS thread (VO_BLAS_THREADS): the VO's matrices are small, and OpenBLAS's second
    # thread only spins against the one doing the work
    with threadpool_limits(limits=VO_BLAS_THREADS, user_api="blas"):
        for t_ns, left, right in pairs(stereo, vo.timing):
            vo.process(t_ns, left, right)
    res = vo.result()
    log.info("VO: %d pairs, %d keyframes, %d failed", len(res.quality), len(res), res.n_failed)
    return res


def vo_of_run(run, config) -> VOResult | None:
    """Stereo VO on ``run`` (a :class:`furrow.streams.Run`) with ``config`` (a FurrowConfig)
    when the run has stereo and ``graph.use_vo`` is on, else None: the one rule every stage
    that runs the chain follows."""
    if run.stereo is None or not config.graph.use_vo:
        return None
    log.info("stereo VO on %d pairs", len(run.stereo))
    return run_vo(run.stereo, vo_settings(run.stereo, config))


def vo_settings(stereo: StereoSequence, config) -> VOConfig:
    """The VO settings for ``stereo`` under ``config`` (a FurrowConfig): ``config.vo`` with
    the calibration's disparity offset held fixed when it has one
    (:meth:`furrow.config.CalibrationConfig.vo_settings`)."""
    return config.calibration.vo_settings(config.vo, int(stereo.calibration.width))
