"""Stereo front end for :mod:`furrow.estimation.vo`: rectification, bucketed corners, KLT
tracking and left-right matching along the epipolar line.

Images are rectified uint8 grey (H, W). Pixel coordinates are ``(u, v)``: column, row, px,
origin at the centre of the top-left pixel (OpenCV's convention).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from furrow.errors import DataError
from furrow.estimation.affine_track import AFFINE_NEIGHBOURS, local_flow_gradient
from furrow.estimation.vo_refine import StereoIntrinsics
from furrow.streams import StereoCalibration

__all__ = [
    "Rectifier",
    "detect_bucketed",
    "highpass",
    "match_stereo",
    "window_bias",
    "to_grey",
    "track_klt",
]

log = logging.getLogger(__name__)

LK_ITERATIONS = 30
LK_EPS_PX = 0.01
MIN_FAST_THRESHOLD = 5


def to_grey(img: np.ndarray) -> np.ndarray:
    """uint8 grey (H, W) from uint8 grey or RGB (H, W, 3)."""
    if img.ndim == 2:
        return img if img.dtype == np.uint8 else img.astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    raise DataError(f"stereo: images must be (H, W) grey or (H, W, 3) RGB, got {img.shape}")


def highpass(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """uint8 grey image minus its blur of about ``sigma_px`` (two passes of a box filter of
    side ``k``, ``k^2 = 6 sigma^2 + 1``: near a Gaussian, four times cheaper), around 128,
    saturated.

    Lucas-Kanade matches grey values, so a change of exposure or a moving cloud shadow
    between the keyframe and a frame pulls its tracks off (on the simulated concrete, a
    brightening of 5 DN over two frames left 10 % of the corners tracked, 62 % after this
    filter). The filter is linear and shift-invariant: a pure image translation, and so a
    disparity, is unchanged by it."""
    k = max(3, int(round(math.sqrt(6.0 * float(sigma_px) ** 2 + 1.0))) | 1)
    blur = cv2.boxFilter(cv2.boxFilter(img, -1, (k, k)), -1, (k, k))
    return cv2.addWeighted(img, 1.0, blur, -1.0, 128.0)


@dataclass
class Rectifier:
    """Rectifies raw pairs when the calibration says they are not rectified.

    ``intrinsics`` are those of the rectified pair. ``R_cam_rect`` rotates rectified-frame
    vectors into the original left camera frame (identity for rectified input), so a motion
    ``T_rect`` estimated on rectified images is ``A T_rect A^-1`` in the camera frame with
    ``A = [R_cam_rect, 0]``.
    """

    intrinsics: StereoIntrinsics
    width: int
    height: int
    R_cam_rect: np.ndarray
    _maps: tuple | None = None

    @classmethod
    def from_calibration(cls, calib: StereoCalibration) -> Rectifier:
        """Build from a StereoCalibration; uses ``cv2.stereoRectify`` when not rectified.

        Raises:
            DataError: an unrectified calibration lacks K/D/R/T.
        """
        size = (int(calib.width), int(calib.height))
        if calib.rectified:
            K = StereoIntrinsics(calib.fx, calib.fy, calib.cx, calib.cy, calib.baseline_m)
            return cls(K, size[0], size[1], np.eye(3))
        missing = [
            n
            for n in ("K_left", "D_left", "K_right", "D_right", "R", "T")
            if getattr(calib, n) is None
        ]
        if missing:
            raise DataError(
                f"stereo: calibration is marked unrectified but lacks {', '.join(missing)}; "
                "give the raw intrinsics, distortion and the right-from-left R, T"
            )
        K1 = np.asarray(calib.K_left, float)
        K2 = np.asarray(calib.K_right, float)
        D1 = np.asarray(calib.D_left, float).ravel()
        D2 = np.asarray(calib.D_right, float).ravel()
        R = np.asarray(calib.R, float)
        T = np.asarray(calib.T, float).reshape(3, 1)
        R1, R2, P1, P2, _Q, _r1, _r2 = cv2.stereoRectify(
            K1, D1, K2, D2, size, R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
        )
        maps = (
            cv2.initUndistortRectifyMap(K1, D1, R1, P1, size, cv2.CV_16SC2),
            cv2.initUndistortRectifyMap(K2, D2, R2, P2, size, cv2.CV_16SC2),
        )
        baseline = -P2[0, 3] / P2[0, 0]
        if baseline <= 0:
            raise DataError(
                f"stereo: rectified baseline {baseline:.4f} m is not positive; the right "
                "camera must lie to the right of the left one (check R, T are right-from-left)"
            )
        K = StereoIntrinsics(P1[0, 0], P1[1, 1], P1[0, 2], P1[1, 2], float(baseline))
        log.info("rectifying stereo pairs: fx=%.2f baseline=%.4f m", K.fx, K.baseline_m)
        return cls(K, size[0], size[1], R1.T, maps)

    def __call__(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grey rectified (left, right) from a raw pair.

        Raises:
            DataError: the image size differs from the calibration's.
        """
        gl, gr = to_grey(left), to_grey(right)
        for name, g in (("left", gl), ("right", gr)):
            if g.shape != (self.height, self.width):
                raise DataError(
                    f"stereo: {name} image is {g.shape[1]}x{g.shape[0]} but the calibration "
                    f"is {self.width}x{self.height}; fix the calibration or the image topic"
                )
        if self._maps is None:
            return gl, gr
        (m1l, m2l), (m1r, m2r) = self._maps
        return (
            cv2.remap(gl, m1l, m2l, cv2.INTER_LINEAR),
            cv2.remap(gr, m1r, m2r, cv2.INTER_LINEAR),
        )


_FAST: dict[int, cv2.FastFeatureDetector] = {}


def detect_bucketed(
    img: np.ndarray,
    existing_uv: np.ndarray,
    *,
    bucket_px: int,
    per_bucket: int,
    detector: str = "fast",
    fast_threshold: int = 20,
    min_distance_px: int = 8,
    border_px: int = 10,
) -> np.ndarray:
    """New corners spread over the image: at most ``per_bucket`` per ``bucket_px`` square,
    counting the ``existing_uv`` (N, 2) features already there, strongest first, none within
    ``min_distance_px`` of an existing feature. Returns (M, 2) float32 ``u, v`` px.

    With ``detector="fast"``, ``fast_threshold`` is the starting threshold: it is halved
    (down to ``MIN_FAST_THRESHOLD``) while the image has fewer corners than the budget."""
    h, w = img.shape
    if detector == "fast":
        # FAST's threshold is absolute: on dark, low-contrast ground (ploughed soil) halve it
        # until the image offers corners for the whole budget (or it reaches MIN_FAST_THRESHOLD)
        want = per_bucket * _n_buckets(w, h, bucket_px)
        thr = int(fast_threshold)
        while True:
            fd = _FAST.get(thr)
            if fd is None:
                fd = _FAST[thr] = cv2.FastFeatureDetector_create(thr, True)
            kps = fd.detect(img)
            if len(kps) >= want or thr <= MIN_FAST_THRESHOLD:
                break
            thr = max(MIN_FAST_THRESHOLD, thr // 2)
        if not kps:
            return np.zeros((0, 2), np.float32)
        uv = cv2.KeyPoint_convert(kps).reshape(-1, 2).astype(np.float32)
        score = np.array([k.response for k in kps], np.float32)
    elif detector == "gftt":
        c = cv2.goodFeaturesToTrack(img, 4 * per_bucket * _n_buckets(w, h, bucket_px), 0.005, 5)
        if c is None:
            return np.zeros((0, 2), np.float32)
        uv = c.reshape(-1, 2).astype(np.float32)
        score = -np.arange(uv.shape[0], dtype=np.float32)  # returned strongest first
    else:
        raise ValueError(f"unknown detector {detector!r}")
    inside = (
        (uv[:, 0] >= border_px)
        & (uv[:, 0] < w - border_px)
        & (uv[:, 1] >= border_px)
        & (uv[:, 1] < h - border_px)
    )
    uv, score = uv[inside], score[inside]
    if uv.shape[0] == 0:
        return uv
    # reject candidates near existing features (occupancy grid of min_distance cells, dilated)
    g = max(int(min_distance_px), 1)
    gh, gw = h // g + 1, w // g + 1
    if existing_uv.shape[0]:
        occ = np.zeros((gh, gw), np.uint8)
        ex = np.clip((existing_uv / g).astype(int), 0, [gw - 1, gh - 1])
        occ[ex[:, 1], ex[:, 0]] = 1
        occ = cv2.dilate(occ, np.ones((3, 3), np.uint8))
        ci = (uv / g).astype(int)
        keep = occ[ci[:, 1], ci[:, 0]] == 0
        uv, score = uv[keep], score[keep]
    # bucket quota
    bw = w // bucket_px + 1
    cell = (uv[:, 1] // bucket_px).astype(int) * bw + (uv[:, 0] // bucket_px).astype(int)
    n_cells = bw * (h // bucket_px + 1)
    quota = np.full(n_cells, per_bucket, int)
    if existing_uv.shape[0]:
        ec = (existing_uv[:, 1] // bucket_px).astype(int) * bw + (
            existing_uv[:, 0] // bucket_px
        ).astype(int)
        quota -= np.bincount(np.clip(ec, 0, n_cells - 1), minlength=n_cells)
    order = np.lexsort((-score, cell))
    cs = cell[order]
    first = np.searchsorted(cs, cs, side="left")
    rank = np.arange(cs.size) - first
    sel = order[rank < quota[cs]]
    uv = uv[sel]
    # thin out clusters of new corners: one per min-distance cell
    ci = (uv / g).astype(int)
    _, uniq = np.unique(ci[:, 1] * gw + ci[:, 0], return_index=True)
    return uv[np.sort(uniq)]


def _n_buckets(w: int, h: int, bucket_px: int) -> int:
    return (w // bucket_px + 1) * (h // bucket_px + 1)


def track_klt(
    prev: np.ndarray,
    cur: np.ndarray,
    uv: np.ndarray,
    guess: np.ndarray | None = None,
    *,
    window_px: int = 15,
    levels: int = 3,
    max_error: float = 30.0,
    back_check_px: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Track (N, 2) points from ``prev`` to ``cur`` with pyramidal Lucas-Kanade.

    ``guess`` (N, 2) are predicted positions in ``cur``. Returns the positions (N, 2) float32
    and an ok mask: LK converged, inside the image, photometric error (mean absolute grey
    difference) below ``max_error`` and, with ``back_check_px``, tracking back lands within
    that many px of the start.
    """
    n = uv.shape[0]
    if n == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    p0 = np.ascontiguousarray(uv, np.float32).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, LK_ITERATIONS, LK_EPS_PX)
    if guess is not None:
        p1 = np.ascontiguousarray(guess, np.float32).reshape(-1, 1, 2).copy()
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
    else:
        p1, flags = None, 0
    p1, st, err = cv2.calcOpticalFlowPyrLK(
        prev,
        cur,
        p0,
        p1,
        winSize=(window_px, window_px),
        maxLevel=levels,
        criteria=crit,
        flags=flags,
    )
    p1 = p1.reshape(-1, 2)
    h, w = cur.shape
    ok = (
        (st.ravel() == 1)
        & (err.ravel() < max_error)
        & (p1[:, 0] >= 0)
        & (p1[:, 0] <= w - 1)
        & (p1[:, 1] >= 0)
        & (p1[:, 1] <= h - 1)
    )
    if back_check_px is not None and ok.any():
        idx = np.flatnonzero(ok)
        pb, stb, _ = cv2.calcOpticalFlowPyrLK(
            cur,
            prev,
            p1[idx].reshape(-1, 1, 2),
            p0[idx].copy(),
            winSize=(window_px, window_px),
            maxLevel=levels,
            criteria=crit,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        d = np.linalg.norm(pb.reshape(-1, 2) - uv[idx], axis=1)
        ok[idx] = (stb.ravel() == 1) & (d <= back_check_px)
    return p1, ok


def match_stereo(
    left: np.ndarray,
    right: np.ndarray,
    uv: np.ndarray,
    disparity_guess: np.ndarray | None = None,
    *,
    window_px: int = 15,
    levels: int = 4,
    max_dy_px: float = 1.0,
    lr_check_px: float = 0.5,
    min_disparity_px: float = 1.0,
    max_disparity_px: float = 200.0,
    max_error: float = 30.0,
    bias_correction: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Match left points (N, 2) into the right image of a rectified pair.

    LK from left to right (started at ``u - disparity_guess``), kept when the match lies on
    the epipolar line (``|v_r - v_l| <= max_dy_px``), its disparity is in
    ``[min_disparity_px, max_disparity_px]`` and tracking it back right-to-left lands within
    ``lr_check_px`` of the left point (the consistency check). With ``bias_correction`` the
    matches' disparities are corrected for the window's texture centroid
    and its local disparity gradient (:func:`window_bias`). Returns ``u_right`` (N,) px and
    an ok mask.
    """
    n = uv.shape[0]
    if n == 0:
        return np.zeros(0), np.zeros(0, bool)
    guess = uv.astype(np.float32).copy()
    if disparity_guess is not None:
        guess[:, 0] -= np.asarray(disparity_guess, np.float32)
    pr, ok = track_klt(
        left, right, uv, guess, window_px=window_px, levels=levels, max_error=max_error
    )
    d = uv[:, 0] - pr[:, 0]
    ok &= (np.abs(pr[:, 1] - uv[:, 1]) <= max_dy_px) & (d >= min_disparity_px)
    ok &= d <= max_disparity_px
    if ok.any():
        idx = np.flatnonzero(ok)
        pl, okb = track_klt(
            right, left, pr[idx], uv[idx], window_px=window_px, levels=1, max_error=max_error
        )
        ok[idx] = okb & (np.linalg.norm(pl - uv[idx], axis=1) <= lr_check_px)
    u_r = pr[:, 0].astype(np.float64)
    if bias_correction and ok.sum() >= BIAS_NEIGHBOURS:
        idx = np.flatnonzero(ok)
        flow = np.column_stack([u_r[idx] - uv[idx, 0], pr[idx, 1] - uv[idx, 1]])
        u_r[idx] -= window_bias(left, uv[idx], flow, window_px)[:, 0]
    return u_r, ok


BIAS_NEIGHBOURS = AFFINE_NEIGHBOURS
"""Matches in the local affine fit of the disparity (the point itself included)."""


def window_bias(img: np.ndarray, uv: np.ndarray, flow: np.ndarray, window_px: int) -> np.ndarray:
    """The bias of Lucas-Kanade matches where the motion varies over the window: (N, 2) px to
    subtract from the matched positions.

    Lucas-Kanade fits one shift to the whole window: with the structure tensor ``G(x)`` of
    the template ``img`` at each window pixel and the motion ``f(x) = f0 + J (x - x0)``
    varying over the window, it returns ``f0 + M^-1 sum G(x) J (x - x0)`` (``M = sum G``),
    the motion at the window's texture centroid, not at the point. On the ground the
    disparity grows ~0.28 px per row (320x240) and the flow from the keyframe expands: on the
    simulated terrains this bias is most of the measured disparity error (correlation 0.83,
    slope 1.0 on dirt road), its mean 0.03-0.1 px, growing toward the horizon, where haze and
    mip-mapping leave the window's near rows the texture; it passes for a disparity offset
    and moves the VO's scale with the ground's texture. ``J`` is a local affine fit of the
    matched ``flow`` (N, 2) (a plane in space moves affinely, to first order) over the
    :data:`BIAS_NEIGHBOURS` nearest matches (one pass of
    :func:`furrow.estimation.affine_track.local_flow_gradient`); fits that do not hold (a
    depth edge, wrong matches: a residual spread or a gradient beyond that function's limits)
    give no correction."""
    n = uv.shape[0]
    out = np.zeros((n, 2))
    if n < BIAS_NEIGHBOURS:
        return out
    h, w = img.shape
    r = window_px // 2
    k = 2 * r + 1
    cu = np.clip(np.rint(uv[:, 0]).astype(np.intp), r + 1, w - r - 2)
    cv_ = np.clip(np.rint(uv[:, 1]).astype(np.intp), r + 1, h - r - 2)
    # each point's window with a one-pixel margin, gathered once; central differences in it
    # (only the N k^2 pixels the windows hold: cheaper than two Sobel passes over the image)
    m = np.arange(-r - 1, r + 2)
    img = np.ascontiguousarray(img)
    at = (cv_ * w + cu)[:, None] + (m[:, None] * w + m[None, :]).ravel()
    patch = np.take(img, at).reshape(n, k + 2, k + 2).astype(np.float32)
    gx = 0.5 * (patch[:, 1:-1, 2:] - patch[:, 1:-1, :-2])
    gy = 0.5 * (patch[:, 2:, 1:-1] - patch[:, :-2, 1:-1])
    G = np.stack([gx * gx, gx * gy, gy * gy], 1)  # (N, [xx, xy, yy], rows v, columns u)
    # moments of G over the window: sum G, sum G (x - x0)_u, sum G (x - x0)_v, with the
    # offsets of a sub-pixel point from its rounded window's pixels (separable in u and v)
    offs = np.arange(-r, r + 1, dtype=np.float32)
    S = G.reshape(-1, k) @ np.stack([np.ones(k, np.float32), offs], 1)  # per row: sum, sum u
    S = S.reshape(n, 3, k, 2).astype(np.float64)
    tot = S[..., 0].sum(axis=2)  # (N, 3): M's [xx, xy, yy]
    m_u = S[..., 1].sum(axis=2) + (cu - uv[:, 0])[:, None] * tot
    m_v = S[..., 0] @ offs.astype(np.float64) + (cv_ - uv[:, 1])[:, None] * tot
    # J: the local affine fit of the matched flow over the nearest matches
    J, fit_ok = local_flow_gradient(uv, flow, BIAS_NEIGHBOURS, robust=False)
    # sum_x G(x) J (x - x0) = G_u J[:, :, 0] + G_v J[:, :, 1]
    ju_u, ju_v, jv_u, jv_v = J[:, 0, 0], J[:, 1, 0], J[:, 0, 1], J[:, 1, 1]
    rhs_u = m_u[:, 0] * ju_u + m_u[:, 1] * ju_v + m_v[:, 0] * jv_u + m_v[:, 1] * jv_v
    rhs_v = m_u[:, 1] * ju_u + m_u[:, 2] * ju_v + m_v[:, 1] * jv_u + m_v[:, 2] * jv_v
    a, b, c = tot.T
    det = a * c - b * b
    ok = (det > 1e-6 * np.maximum(a + c, 1e-12) ** 2) & fit_ok
    det = np.where(ok, det, 1.0)  # M^-1 rhs by the 2x2 adjugate
    out[:, 0] = np.where(ok, (c * rhs_u - b * rhs_v) / det, 0.0)
    out[:, 1] = np.where(ok, (a * rhs_v - b * rhs_u) / det, 0.0)
    return out
