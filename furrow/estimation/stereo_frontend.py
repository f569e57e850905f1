"""Stereo front end for :mod:`furrow.estimation.vo`: rectification, bucketed corners, KLT
tracking and left-right matching along the epipolar line.

Images are rectified uint8 grey (H, W). Pixel coordinates are ``(u, v)``: column, row, px,
origin at the centre of the top-left pixel (OpenCV's convention).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from furrow.errors import DataError
from furrow.estimation.vo_refine import StereoIntrinsics
from furrow.streams import StereoCalibration

__all__ = [
    "Rectifier",
    "detect_bucketed",
    "match_stereo",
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
) -> tuple[np.ndarray, np.ndarray]:
    """Match left points (N, 2) into the right image of a rectified pair.

    LK from left to right (started at ``u - disparity_guess``), kept when the match lies on
    the epipolar line (``|v_r - v_l| <= max_dy_px``), its disparity is in
    ``[min_disparity_px, max_disparity_px]`` and tracking it back right-to-left lands within
    ``lr_check_px`` of the left point (the consistency check). Returns ``u_right`` (N,) px and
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
    return pr[:, 0].astype(np.float64), ok
