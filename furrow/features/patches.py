"""Ground patches stitched from stereo points with the optimised poses (paper Section 6.1).

The path is cut into patches every ``patches.travel_m`` travelled (the proprioceptive table
does that, :func:`furrow.features.proprio.proprio_feature_table`); a patch's *footprint* is the
chassis rectangle (``length_m`` x ``width_m``) on the ground, centred on the vehicle's
position half-way through the patch and aligned with its heading. Stereo points from the
keyframes (disparity -> 3D -> world frame through ``T_world_body @ T_body_cam``) that lie at
ground level (below the undercarriage in the observing body frame) are accumulated; a patch
takes the points in its footprint that were seen *before* the vehicle got there, so the
exteroceptive set E is attached from a distance and the proprioceptive set P when the patch
is traversed (the paper's two-step process).

Body frame: origin on the ground plane under the vehicle (x forward, y left, z up).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from furrow.config import FurrowConfig
from furrow.features.colour import COLOUR_FEATURES, c1c2c3, grouped_colour_moments
from furrow.features.geometry import GEOMETRIC_FEATURES, grouped_geometric_features
from furrow.streams import StereoCalibration, StereoSequence

__all__ = [
    "MATCH_WIDTH_PX",
    "GroundPointCloud",
    "assign_points_to_patches",
    "disparity_points",
    "exteroceptive_features",
    "ground_view",
    "patch_footprints",
    "select_frames",
    "stereo_ground_points",
]

log = logging.getLogger(__name__)


@dataclass
class GroundPointCloud:
    """Stitched ground points in the world frame: ``xyz_m`` (N, 3), ``rgb`` (N, 3) uint8,
    ``t_ns`` (N,) the time of the frame that saw each point."""

    xyz_m: np.ndarray
    rgb: np.ndarray
    t_ns: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @staticmethod
    def empty() -> GroundPointCloud:
        return GroundPointCloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int64))


def patch_footprints(
    table: pd.DataFrame,
    t_ns: np.ndarray,
    T_world_body: np.ndarray,
    config: FurrowConfig,
    interpolate: Callable[[np.ndarray], np.ndarray] | None = None,
) -> pd.DataFrame:
    """Add the footprint of each patch to ``table`` (rows with ``t_start_ns``/``t_end_ns``):
    ``centre_x_m``, ``centre_y_m``, ``centre_z_m`` (world, m), ``yaw_rad`` (heading),
    ``length_m``, ``width_m``. The centre is the body origin at the patch's mid time;
    ``interpolate(t_ns) -> (M, 4, 4)`` gives poses at any time (default: nearest keyframe)."""
    mid = (table["t_start_ns"].to_numpy(np.int64) + table["t_end_ns"].to_numpy(np.int64)) // 2
    if interpolate is not None:
        T = interpolate(mid)
    else:
        j = np.clip(np.searchsorted(t_ns, mid), 0, len(t_ns) - 1)
        T = T_world_body[j]
    out = table.copy()
    out["centre_x_m"], out["centre_y_m"], out["centre_z_m"] = T[:, 0, 3], T[:, 1, 3], T[:, 2, 3]
    out["yaw_rad"] = np.arctan2(T[:, 1, 0], T[:, 0, 0])
    out["length_m"] = config.patches.length_m
    out["width_m"] = config.patches.width_m
    return out


def select_frames(
    t_frames_ns: np.ndarray, t_ns: np.ndarray, T_world_body: np.ndarray, spacing_m: float
) -> np.ndarray:
    """Indices of stereo frames to triangulate: the first frame, then one each time the
    vehicle has moved ``spacing_m`` (consecutive frames at 0.5 m/s and 8.5 Hz overlap almost
    entirely, so triangulating every one only repeats points)."""
    j = np.clip(np.searchsorted(t_ns, t_frames_ns), 0, len(t_ns) - 1)
    p = T_world_body[j, :3, 3]
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    marks = np.floor(dist / spacing_m + 1e-9).astype(np.int64)
    keep = np.concatenate([[True], np.diff(marks) > 0])
    return np.flatnonzero(keep)


MATCH_WIDTH_PX = 320
"""Width (px) the pair is block-matched at: larger images are area-downscaled by an integer
factor first (see :func:`disparity_points`)."""


def ground_view(
    calib: StereoCalibration,
    T_body_cam: np.ndarray,
    max_range_m: float,
    slope_margin_deg: float = 8.0,
    near_margin: float = 0.75,
) -> tuple[int, float]:
    """Where the ground can be in the image: the first row ``v0`` that can see ground within
    ``max_range_m`` of depth, and the largest disparity (px) of the ground (the nearest,
    at the bottom of the image).

    From the camera's height and tilt over the body's ground plane (z = 0 in the body frame):
    rows whose rays dip less than ``slope_margin_deg`` above the flat-ground angle of
    ``max_range_m`` are kept (rising ground ahead comes closer than flat ground), and the
    nearest flat-ground depth is shrunk by ``near_margin`` (bumps and pitch under the
    vehicle). A camera that sees no flat ground keeps the whole image and the full range.
    """
    h, w = calib.height, calib.width
    R, c = np.asarray(T_body_cam, float)[:3, :3], np.asarray(T_body_cam, float)[:3, 3]
    v = np.arange(h, dtype=float)
    out_v0, d_max = 0, calib.fx * calib.baseline_m / 0.3
    if c[2] <= 0:
        return out_v0, d_max
    deps, depth = [], []
    for u in (0.0, calib.cx, w - 1.0):
        d = np.stack([np.full(h, (u - calib.cx) / calib.fx), (v - calib.cy) / calib.fy, np.ones(h)])
        db = R @ d  # ray directions in the body frame (camera z = 1: t is the depth)
        horiz = np.hypot(db[0], db[1])
        deps.append(np.degrees(np.arctan2(-db[2], horiz)))
        with np.errstate(divide="ignore", invalid="ignore"):
            depth.append(np.where(db[2] < 0, c[2] / -db[2], np.inf))
    dep = np.max(deps, axis=0)  # steepest-dipping column of each row
    limit = np.degrees(np.arcsin(min(1.0, c[2] / max_range_m))) - slope_margin_deg
    rows = np.flatnonzero(dep >= limit)
    z_near = float(np.min(depth))
    if rows.size == 0 or not np.isfinite(z_near):
        return out_v0, d_max
    return int(rows[0]), calib.fx * calib.baseline_m / (near_margin * z_near)


def disparity_points(
    left: np.ndarray,
    right: np.ndarray,
    calib: StereoCalibration,
    max_range_m: float = 6.0,
    stride: int = 2,
    first_row: int = 0,
    max_disparity_px: float | None = None,
    match_width_px: int = MATCH_WIDTH_PX,
) -> tuple[np.ndarray, np.ndarray]:
    """3-D points (M, 3) in the left optical frame and their RGB (M, 3) uint8 from a rectified
    pair: semi-global block matching (OpenCV StereoSGBM), Z = fx B / d, points beyond
    ``max_range_m`` dropped (disparity too small to be accurate).

    The match runs on rows ``first_row`` and below, for disparities from fx B / max_range_m
    to ``max_disparity_px`` (default: down to 0.8 m), on the pair area-downscaled by the
    integer factor k = width // ``match_width_px`` (1 up to 639 px wide at the default):
    at 640x480 that is 10-20 times cheaper than a full-size match over the full range, and the
    ground patches lose nothing they use (their colour is a mean over thousands of points,
    their geometry a plane fit). A point is taken every ``stride`` full-size pixels (every
    max(1, stride // k) matched pixels), at the centre of its k x k block; its colour is the
    full-size left pixel at the block's corner (the pixels a stride-``stride`` sampling of the
    full image would take).
    """
    import cv2

    grey_l = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY) if left.ndim == 3 else left
    grey_r = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY) if right.ndim == 3 else right
    k = max(1, int(calib.width) // max(int(match_width_px), 1))
    v0 = int(np.clip(first_row, 0, grey_l.shape[0] - 1)) // k * k
    gl, gr = grey_l[v0:], grey_r[v0:]
    if k > 1:
        hk, wk = gl.shape[0] // k, gl.shape[1] // k
        gl = cv2.resize(gl[: hk * k, : wk * k], (wk, hk), interpolation=cv2.INTER_AREA)
        gr = cv2.resize(gr[: hk * k, : wk * k], (wk, hk), interpolation=cv2.INTER_AREA)
    fb = calib.fx * calib.baseline_m
    min_disp = fb / max_range_m
    d_hi = fb / 0.8 if max_disparity_px is None else float(max_disparity_px)
    lo = int(np.floor(min_disp / k)) - 1  # matched scale, one pixel of margin
    n_disp = max(16, int(np.ceil((d_hi / k - lo) / 16.0)) * 16)
    sgbm = cv2.StereoSGBM_create(
        minDisparity=lo,
        numDisparities=n_disp,
        blockSize=5,
        P1=8 * 25,
        P2=32 * 25,
        uniquenessRatio=10,
        speckleWindowSize=50,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    disp = sgbm.compute(gl, gr).astype(np.float32) / 16.0
    s = max(1, int(stride) // k)
    vm, um = np.mgrid[0 : disp.shape[0] : s, 0 : disp.shape[1] : s]
    d = disp[vm, um] * k  # full-size disparity
    ok = d > min_disp
    um, vm, d = um[ok], vm[ok], d[ok].astype(np.float64)
    off = (k - 1) / 2.0  # block centre in full-size pixels
    u = um * k + off
    v = vm * k + v0 + off
    z = fb / d
    xyz = np.column_stack([(u - calib.cx) * z / calib.fx, (v - calib.cy) * z / calib.fy, z])
    ui, vi = um * k, vm * k + v0
    rgb = left[vi, ui] if left.ndim == 3 else np.repeat(left[vi, ui][:, None], 3, axis=1)
    return xyz, rgb.astype(np.uint8)


def stereo_ground_points(
    stereo: StereoSequence,
    frame_indices: Iterable[int],
    T_world_body_at: Callable[[np.ndarray], np.ndarray],
    config: FurrowConfig,
    max_range_m: float = 6.0,
    on_frame: Callable[[int, int], None] | None = None,
    stride: int = 4,
    on_left: Callable[[int, np.ndarray], None] | None = None,
) -> GroundPointCloud:
    """Stitch the ground points of the chosen stereo frames into the world frame.

    A point is ground when it lies below the undercarriage (``vehicle.undercarriage_height_m``)
    in the body frame of the keyframe that saw it (body origin on the ground plane), which
    discards bushes, trees and obstacles as the paper does. Block matching is limited to the
    rows and disparities where ground within ``max_range_m`` can be (:func:`ground_view`);
    a point is taken every ``stride`` pixels (:func:`disparity_points`). ``on_left(k, left)``
    is given each decoded left image (k: its position in ``frame_indices``), so that what
    else needs the keyframe images does not decode them again.
    """
    T_body_cam = config.sensors.T_body_cam()
    frames = list(frame_indices)
    if not frames:
        return GroundPointCloud.empty()
    first_row, d_max = ground_view(stereo.calibration, T_body_cam, max_range_m)
    t_frames = stereo.t_ns[frames]
    T_wb = T_world_body_at(t_frames)
    xyz_all, rgb_all, t_all = [], [], []
    clearance = config.vehicle.undercarriage_height_m
    for k, i in enumerate(frames):
        left, right = stereo.pair(int(i))
        if on_left is not None:
            on_left(k, left)
        p_cam, rgb = disparity_points(
            left, right, stereo.calibration, max_range_m, stride, first_row, d_max
        )
        p_body = p_cam @ T_body_cam[:3, :3].T + T_body_cam[:3, 3]
        ground = p_body[:, 2] < clearance
        p_world = p_body[ground] @ T_wb[k, :3, :3].T + T_wb[k, :3, 3]
        xyz_all.append(p_world)
        rgb_all.append(rgb[ground])
        t_all.append(np.full(p_world.shape[0], t_frames[k], np.int64))
        if on_frame:
            on_frame(k + 1, len(frames))
    return GroundPointCloud(np.concatenate(xyz_all), np.concatenate(rgb_all), np.concatenate(t_all))


def assign_points_to_patches(
    points: GroundPointCloud, footprints: pd.DataFrame, cell_m: float = 0.1
) -> np.ndarray:
    """Patch index (row of ``footprints``) of each point, -1 for none: the point's (x, y) lies
    in the patch's oriented rectangle and was seen before the patch was entered
    (``t_ns < t_start_ns``). A point in two footprints (at a turn) goes to the nearer centre.

    Candidates come from a hash grid of ``cell_m`` cells: each footprint is listed in the
    cells its bounding circle covers, and each point is tested exactly against the
    footprints listed in its cell (so the work is per point in a footprint, not per point
    times footprints).
    """
    n = len(points)
    group = np.full(n, -1, np.int64)
    if n == 0 or len(footprints) == 0:
        return group
    cx, cy = footprints["centre_x_m"].to_numpy(float), footprints["centre_y_m"].to_numpy(float)
    yaw = footprints["yaw_rad"].to_numpy(float)
    half_l = footprints["length_m"].to_numpy(float) / 2
    half_w = footprints["width_m"].to_numpy(float) / 2
    t_start = footprints["t_start_ns"].to_numpy(np.int64)
    radius = np.hypot(half_l, half_w)
    # cells covered by each footprint's bounding circle: (P, m*m) keys
    m = int(np.ceil(2 * radius.max() / cell_m)) + 2
    i0 = np.floor((cx - radius) / cell_m).astype(np.int64)
    j0 = np.floor((cy - radius) / cell_m).astype(np.int64)
    oi, oj = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    ci = i0[:, None] + oi.ravel()[None, :]
    cj = j0[:, None] + oj.ravel()[None, :]
    # keep the cells that touch the circle (distance from the centre to the cell)
    nx = np.clip(cx[:, None], ci * cell_m, (ci + 1) * cell_m) - cx[:, None]
    ny = np.clip(cy[:, None], cj * cell_m, (cj + 1) * cell_m) - cy[:, None]
    near = np.hypot(nx, ny) <= radius[:, None]
    pid = np.broadcast_to(np.arange(len(footprints))[:, None], ci.shape)[near]
    ci, cj = ci[near], cj[near]
    base_i, base_j = ci.min(), cj.min()
    span = cj.max() - base_j + 1
    keys = (ci - base_i) * span + (cj - base_j)
    order = np.argsort(keys, kind="stable")
    keys, pid = keys[order], pid[order]
    # each point's cell and its candidate range in the sorted key table
    x, y = points.xyz_m[:, 0], points.xyz_m[:, 1]
    pi = np.floor(x / cell_m).astype(np.int64) - base_i
    pj = np.floor(y / cell_m).astype(np.int64) - base_j
    inside_grid = (pi >= 0) & (pj >= 0) & (pj < span)
    cand = np.flatnonzero(inside_grid)
    pk = pi[cand] * span + pj[cand]
    lo = np.searchsorted(keys, pk, side="left")
    hi = np.searchsorted(keys, pk, side="right")
    has = hi > lo
    cand, lo, hi = cand[has], lo[has], hi[has]
    best = np.full(cand.size, np.inf)
    got = np.full(cand.size, -1, np.int64)
    px, py, pt = x[cand], y[cand], points.t_ns[cand]
    for c in range(int((hi - lo).max()) if cand.size else 0):
        sel = np.flatnonzero(lo + c < hi)
        j = pid[lo[sel] + c]
        dx, dy = px[sel] - cx[j], py[sel] - cy[j]
        along = np.cos(yaw[j]) * dx + np.sin(yaw[j]) * dy
        across = -np.sin(yaw[j]) * dx + np.cos(yaw[j]) * dy
        ok = (np.abs(along) <= half_l[j]) & (np.abs(across) <= half_w[j]) & (pt[sel] < t_start[j])
        dist = np.hypot(dx, dy)
        better = ok & (dist < best[sel])
        got[sel[better]] = j[better]
        best[sel[better]] = dist[better]
    group[cand] = got
    return group


def exteroceptive_features(
    points: GroundPointCloud, group: np.ndarray, n_patches: int, min_points: int
) -> pd.DataFrame:
    """Per patch: ``n_points``, the 12 c1c2c3 moments (paper Eqs. 1-7), the 4 geometric
    features (Eq. 8) and the ``valid_colour`` / ``valid_geometric`` flags (at least
    ``min_points`` points). Patches with too few points keep NaN features."""
    used = np.flatnonzero(group >= 0)
    g = group[used]
    n = np.bincount(g, minlength=n_patches)
    if used.size:
        colour = grouped_colour_moments(c1c2c3(points.rgb[used]), g, n_patches)
        geom = grouped_geometric_features(points.xyz_m[used], g, n_patches)
    else:
        colour = np.full((n_patches, len(COLOUR_FEATURES)), np.nan)
        geom = np.full((n_patches, len(GEOMETRIC_FEATURES)), np.nan)
    enough = n >= max(min_points, 3)
    colour[~enough] = np.nan
    geom[~enough] = np.nan
    df = pd.DataFrame(colour, columns=COLOUR_FEATURES)
    df[GEOMETRIC_FEATURES] = geom
    df.insert(0, "n_points", n)
    df["valid_colour"] = enough & np.isfinite(colour).all(axis=1)
    df["valid_geometric"] = enough & np.isfinite(geom).all(axis=1)
    return df
