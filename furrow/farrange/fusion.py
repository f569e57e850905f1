"""Far-range tiles fused into a world-frame grid of class probabilities (issue 16).

Grid: square cells of ``cell_m`` in the run's world frame (x east, y north for ENU), indexed
[ix, iy] (x first, as the simulator's ``label_map.npz``); cell [0, 0] is centred at
``origin_xy_m``. Every cell a keyframe saw (:class:`furrow.farrange.tiles.TileSet` views)
receives that view's tile probabilities p_v (clipped to [``P_MIN``, 1] and renormalised, so one
confident view cannot veto a class forever), and the cell's posterior with a uniform prior is

    log P(c) = sum_v w_v log p_v(c) + const,    i.e.  P(c) ∝ prod_v p_v(c)^w_v,

the log-odds sum of independent views, each tempered by its weight (:func:`view_weight`)

    w(r, a) = 1 / (1 + (r / R_HALF_M)^2) * min(1, sin a / sin A_REF),

r the horizontal range (m) and a the grazing angle of the view's ray to the ground: a view's
footprint per pixel grows as r^2 / sin a, and the far views of one cell from successive
keyframes are not independent (the same few blurred pixels), so they must not pile up into
false certainty. ``confidence`` is the maximum posterior probability (1/C: no information,
1: certain). ``nearest_range_m`` is the smallest range the cell was seen at; ``on_path`` marks
the path strip (within ``path_width_m / 2`` of the smoothed path), the ground the vehicle felt.
The orthophoto ``rgb`` is the mean colour of the pixels the cell's centre projected to; the
``dem_m`` the median height of the stereo ground points in the cell (NaN without one).

The ground the vehicle felt adds its own evidence (``patch_evidence``): each classified patch
is one more view of every cell its footprint covers, with the near-range classifier's
calibrated class probabilities (``score_<class>``, Platt-scaled: a probability, not a vote, so
it can enter a log-odds sum) and weight :data:`PATCH_WEIGHT`. A patch rejected as
``unknown`` still adds its probabilities (rejection only withholds the label).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from furrow.errors import DataError
from furrow.farrange.tiles import TileSet, group_median

__all__ = [
    "A_REF_RAD",
    "PATCH_WEIGHT",
    "P_MIN",
    "R_HALF_M",
    "FarRangeMap",
    "accuracy_by_range",
    "build_far_range_map",
    "dem_rmse",
    "fuse_log_odds",
    "patch_cells",
    "patch_evidence",
    "path_strip",
    "view_weight",
]

P_MIN = 0.01
"""Smallest probability a view gives a class (m clipping)."""
R_HALF_M = 10.0
"""Range (m) at which a view's weight has halved."""
A_REF_RAD = float(np.radians(10.0))
"""Grazing angle from which a view's weight is full."""
PATCH_WEIGHT = 1.0
"""Weight of a felt patch's calibrated probabilities in the cells it covers (a view at range 0
and full grazing angle weighs the same)."""


def patch_evidence(
    patches: Any, class_names: Sequence[str]
) -> tuple[np.ndarray, np.ndarray] | None:
    """The felt patches as fusion evidence: (P, 5) footprints ``centre_x_m``, ``centre_y_m``,
    ``yaw_rad``, ``length_m``, ``width_m`` and (P, C) their calibrated probabilities of
    ``class_names`` (``score_<class>`` columns; a class the patch model lacks gets
    :data:`P_MIN`), over the patches with finite scores; None when the table has no scores
    or footprints."""
    cols = ["centre_x_m", "centre_y_m", "yaw_rad", "length_m", "width_m"]
    if patches is None or any(c not in patches.columns for c in cols):
        return None
    if not any(f"score_{c}" in patches.columns for c in class_names):
        return None
    P = np.full((len(patches), len(class_names)), P_MIN)
    for k, c in enumerate(class_names):
        if f"score_{c}" in patches.columns:
            P[:, k] = patches[f"score_{c}"].to_numpy(np.float64)
    fp = patches[cols].to_numpy(np.float64)
    ok = np.isfinite(P).all(axis=1) & np.isfinite(fp).all(axis=1) & (P.sum(axis=1) > 0)
    if not ok.any():
        return None
    return fp[ok], P[ok]


def patch_cells(footprints: np.ndarray, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Cells (ix, iy on the grid of ``cell_m`` whose cell [i, j] spans [i, i + 1) cell_m in x,
    as the tiles' ``view_ij``)
    whose centres lie in the oriented footprints (P, 5) of :func:`patch_evidence`: (M, 2)
    int64 cells and (M,) the patch of each (each cell once per patch)."""
    cells, owner = [], []
    for p, (cx, cy, yaw, length, width) in enumerate(np.asarray(footprints, np.float64)):
        r = 0.5 * np.hypot(length, width)
        lo = np.floor((np.array([cx, cy]) - r) / cell_m).astype(np.int64)
        hi = np.ceil((np.array([cx, cy]) + r) / cell_m).astype(np.int64)
        I, J = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        dx, dy = (I.ravel() + 0.5) * cell_m - cx, (J.ravel() + 0.5) * cell_m - cy
        along = dx * np.cos(yaw) + dy * np.sin(yaw)
        across = -dx * np.sin(yaw) + dy * np.cos(yaw)
        inside = (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)
        cells.append(np.column_stack([I.ravel()[inside], J.ravel()[inside]]))
        owner.append(np.full(int(inside.sum()), p, np.int64))
    if not cells:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    return np.concatenate(cells), np.concatenate(owner)


@dataclass
class FarRangeMap:
    """The fused far-range map: (nx, ny) grids indexed [ix, iy] (see the module docstring).

    ``proba`` (nx, ny, C) float32 and ``confidence`` NaN where unseen; ``label`` int16 class
    index, -1 unseen; ``n_views`` int32; ``nearest_range_m`` float32 (NaN unseen);
    ``on_path`` bool; ``rgb`` (nx, ny, 3) uint8 with ``rgb_valid``; ``dem_m`` float32 (m,
    world z, NaN without stereo points)."""

    origin_xy_m: np.ndarray
    cell_m: float
    class_names: list[str]
    proba: np.ndarray
    label: np.ndarray
    confidence: np.ndarray
    n_views: np.ndarray
    nearest_range_m: np.ndarray
    on_path: np.ndarray
    rgb: np.ndarray
    rgb_valid: np.ndarray
    dem_m: np.ndarray
    classified: bool = True
    """False for a map of appearance and height only (no labelled tile and no model: the
    orthophoto and the DEM are real, ``label`` / ``proba`` / ``confidence`` say nothing)."""

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.label.shape)  # type: ignore[return-value]

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(nx, ny) world x and y (m) of every cell centre."""
        nx, ny = self.shape
        X = self.origin_xy_m[0] + self.cell_m * np.arange(nx)
        Y = self.origin_xy_m[1] + self.cell_m * np.arange(ny)
        return np.meshgrid(X, Y, indexing="ij")

    def cell_of(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell index (ix, iy) of world points (M, 2) and whether it lies in the grid."""
        xy = np.atleast_2d(np.asarray(xy_m, float))
        ij = np.floor((xy - self.origin_xy_m) / self.cell_m + 0.5).astype(np.int64)
        nx, ny = self.shape
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        return ij[:, 0], ij[:, 1], ok

    @property
    def seen(self) -> np.ndarray:
        return self.label >= 0


def view_weight(range_m: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Weight of a view, w = 1 / (1 + (r / R_HALF_M)^2) * min(1, sin a / sin A_REF_RAD)."""
    r = np.asarray(range_m, float)
    a = np.asarray(angle_rad, float)
    return 1.0 / (1.0 + (r / R_HALF_M) ** 2) * np.minimum(1.0, np.sin(a) / np.sin(A_REF_RAD))


def fuse_log_odds(
    cell: np.ndarray,
    proba: np.ndarray,
    weight: np.ndarray,
    n_cells: int,
    p_min: float = P_MIN,
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior (n_cells, C) of cells from views: view v of cell ``cell[v]`` gives class
    probabilities ``proba[v]`` (clipped to [p_min, 1], renormalised) with weight
    ``weight[v]``; P(c) ∝ prod_v p_v(c)^w_v (uniform prior). Cells without a view are NaN.
    Also returns the summed weights per cell."""
    p = np.clip(np.asarray(proba, float), p_min, 1.0)
    p /= p.sum(axis=1, keepdims=True)
    w = np.asarray(weight, float)
    c = np.asarray(cell, np.int64)
    n_cls = p.shape[1]
    logp = np.zeros((n_cells, n_cls))
    for k in range(n_cls):
        logp[:, k] = np.bincount(c, w * np.log(p[:, k]), n_cells)
    wsum = np.bincount(c, w, n_cells)
    has = np.bincount(c, minlength=n_cells) > 0
    logp -= logp.max(axis=1, keepdims=True)
    post = np.exp(logp)
    post /= post.sum(axis=1, keepdims=True)
    post[~has] = np.nan
    return post, wsum


def path_strip(path_xy_m: np.ndarray, X: np.ndarray, Y: np.ndarray, width_m: float) -> np.ndarray:
    """Cells (centres X, Y) within ``width_m / 2`` of the polyline ``path_xy_m`` (K, 2)."""
    from scipy.spatial import cKDTree

    out = np.zeros(X.shape, bool)
    p = np.asarray(path_xy_m, float).reshape(-1, 2)
    if len(p) == 0:
        return out
    step = max(
        min(width_m, float(np.min(np.diff(X[:, 0]))) if X.shape[0] > 1 else width_m) / 4, 1e-3
    )
    dense = [p[:1]]
    for a, b in zip(p[:-1], p[1:], strict=True):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / step)))
        dense.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    tree = cKDTree(np.concatenate(dense))
    d, _ = tree.query(np.column_stack([X.ravel(), Y.ravel()]), distance_upper_bound=width_m / 2)
    return np.isfinite(d).reshape(X.shape)


def build_far_range_map(
    tiles: TileSet,
    tile_proba: np.ndarray,
    class_names: Sequence[str],
    path_xy_m: np.ndarray,
    path_width_m: float,
    margin_cells: int = 2,
    patches: tuple[np.ndarray, np.ndarray] | None = None,
) -> FarRangeMap:
    """Fuse a run's tile probabilities (N, C) over its views into a :class:`FarRangeMap` on
    the tile set's own world grid (``tiles.cell_m``), covering every view and the path.
    ``patches``: the felt patches' footprints and calibrated probabilities
    (:func:`patch_evidence`), fused into the cells they cover with :data:`PATCH_WEIGHT`.

    Raises:
        DataError: ``tile_proba`` does not match the tiles or the class names.
    """
    P = np.asarray(tile_proba, float)
    if P.shape != (len(tiles), len(class_names)):
        raise DataError(
            f"far-range fusion: tile probabilities {P.shape}, expected "
            f"({len(tiles)}, {len(class_names)}) for the tiles and class names"
        )
    cell = float(tiles.cell_m)
    path = np.asarray(path_xy_m, float).reshape(-1, 2)
    ij = tiles.view_ij.astype(np.int64)
    path_ij = np.floor(path / cell).astype(np.int64)
    pad = margin_cells + int(np.ceil(path_width_m / cell))
    allij = np.concatenate([ij, path_ij - pad, path_ij + pad]) if len(path) else ij
    if len(allij) == 0:
        raise DataError("far-range fusion: no view and no path; nothing to map")
    lo = allij.min(axis=0) - margin_cells
    hi = allij.max(axis=0) + margin_cells
    nx, ny = (hi - lo + 1).tolist()
    origin = (lo + 0.5) * cell
    lin = (ij[:, 0] - lo[0]) * ny + (ij[:, 1] - lo[1])
    n_cells = nx * ny
    w = view_weight(tiles.view_range_m, tiles.view_cell_angle_rad)
    view_p = P[tiles.view_tile]
    cells_v = lin
    if patches is not None and len(patches[0]):
        pij, owner = patch_cells(patches[0], cell)
        pij = pij - lo
        inside = (pij[:, 0] >= 0) & (pij[:, 0] < nx) & (pij[:, 1] >= 0) & (pij[:, 1] < ny)
        plin = pij[inside, 0] * ny + pij[inside, 1]
        cells_v = np.concatenate([lin, plin])
        view_p = np.concatenate([view_p, np.asarray(patches[1], float)[owner[inside]]])
        w = np.concatenate([w, np.full(plin.size, PATCH_WEIGHT)])
    post, _ = fuse_log_odds(cells_v, view_p, w, n_cells)
    n_views = np.bincount(lin, minlength=n_cells).astype(np.int32)
    seen = n_views > 0
    label = np.full(n_cells, -1, np.int16)
    label[seen] = np.argmax(post[seen], axis=1)
    conf = np.full(n_cells, np.nan, np.float32)
    conf[seen] = post[seen].max(axis=1)
    nearest = np.full(n_cells, np.inf)
    np.minimum.at(nearest, lin, tiles.view_range_m.astype(float))
    nearest[~seen] = np.nan
    rgb = np.zeros((n_cells, 3))
    for k in range(3):
        rgb[:, k] = np.bincount(lin, tiles.view_rgb[:, k].astype(float), n_cells)
    with np.errstate(invalid="ignore", divide="ignore"):
        rgb = np.nan_to_num(rgb / n_views[:, None])
    dem = np.full(n_cells, np.nan)
    if len(tiles.dem_xyz_m):
        dij = np.floor(tiles.dem_xyz_m[:, :2] / cell).astype(np.int64) - lo
        ok = (dij[:, 0] >= 0) & (dij[:, 0] < nx) & (dij[:, 1] >= 0) & (dij[:, 1] < ny)
        dlin = dij[ok, 0] * ny + dij[ok, 1]
        dem, _ = group_median(dlin, tiles.dem_xyz_m[ok, 2].astype(float), n_cells)
    X, Y = np.meshgrid(
        origin[0] + cell * np.arange(nx), origin[1] + cell * np.arange(ny), indexing="ij"
    )
    shape = (nx, ny)
    return FarRangeMap(
        origin_xy_m=origin.astype(float),
        cell_m=cell,
        class_names=list(class_names),
        proba=post.reshape(nx, ny, -1).astype(np.float32),
        label=label.reshape(shape),
        confidence=conf.reshape(shape),
        n_views=n_views.reshape(shape),
        nearest_range_m=nearest.reshape(shape).astype(np.float32),
        on_path=path_strip(path, X, Y, path_width_m),
        rgb=rgb.reshape(nx, ny, 3).round().clip(0, 255).astype(np.uint8),
        rgb_valid=seen.reshape(shape),
        dem_m=dem.reshape(shape).astype(np.float32),
    )


def _to_truth_frame(
    x: np.ndarray, y: np.ndarray, T: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    if T is None:
        return x, y
    T = np.asarray(T, float)
    p = np.column_stack([x, y, np.zeros_like(x), np.ones_like(x)]) @ T.T
    return p[:, 0], p[:, 1]


def accuracy_by_range(
    fmap: FarRangeMap,
    truth: dict[str, Any],
    T_truth_world: np.ndarray | None = None,
    bins: Sequence[tuple[float, float]] = ((0, 5), (5, 10), (10, 20)),
) -> dict[str, Any]:
    """Accuracy of the map against a truth raster (``label_map.npz`` as a dict: ``labels``
    [ix, iy], ``class_names``, ``cell_size_m``, ``origin_xy_m``) over the seen cells off the
    path strip (ground the vehicle never drove on), binned by the nearest range the cell was
    seen at. ``T_truth_world`` (4, 4) maps the map's world frame to the truth's (None: the
    same). Returns ``bins`` (list of ``{"range_m": [lo, hi], "accuracy", "n_cells"}``),
    ``accuracy`` and ``n_cells`` over all bins, ``mapped_area_m2`` (every seen cell),
    ``path_strip_area_m2`` and ``area_ratio`` (mapped / path strip)."""
    X, Y = fmap.cell_centres()
    sel = fmap.seen & ~fmap.on_path
    x, y = _to_truth_frame(X[sel], Y[sel], T_truth_world)
    lab = np.asarray(truth["labels"])
    cs = float(truth["cell_size_m"])
    o = np.asarray(truth["origin_xy_m"], float)
    ti = np.rint((x - o[0]) / cs).astype(np.int64)
    tj = np.rint((y - o[1]) / cs).astype(np.int64)
    inside = (ti >= 0) & (ti < lab.shape[0]) & (tj >= 0) & (tj < lab.shape[1])
    names_t = [str(n) for n in np.asarray(truth["class_names"])]
    true_name = np.full(x.size, "", dtype=object)
    true_name[inside] = np.asarray(names_t, dtype=object)[lab[ti[inside], tj[inside]]]
    pred_name = np.asarray(fmap.class_names, dtype=object)[fmap.label[sel]]
    correct = pred_name == true_name
    rng = fmap.nearest_range_m[sel]
    out_bins = []
    n_all = 0
    n_ok = 0
    for lo, hi in bins:
        m = inside & (rng >= lo) & (rng < hi)
        n = int(m.sum())
        k = int(correct[m].sum())
        n_all += n
        n_ok += k
        out_bins.append(
            {"range_m": [float(lo), float(hi)], "accuracy": k / n if n else None, "n_cells": n}
        )
    cell_a = fmap.cell_m**2
    mapped = float(fmap.seen.sum() * cell_a)
    strip = float(fmap.on_path.sum() * cell_a)
    return {
        "bins": out_bins,
        "accuracy": n_ok / n_all if n_all else None,
        "n_cells": n_all,
        "mapped_area_m2": mapped,
        "path_strip_area_m2": strip,
        "area_ratio": mapped / strip if strip > 0 else None,
    }


def dem_rmse(
    fmap: FarRangeMap,
    height: Callable[[np.ndarray, np.ndarray], Any] | dict[str, Any],
    within_m: float = 10.0,
    T_truth_world: np.ndarray | None = None,
) -> dict[str, float | int | None]:
    """RMSE and median absolute error (m) of the DEM against the true ground height over
    cells with a DEM value seen within ``within_m``: ``height`` is ``f(x, y) -> z`` (or a
    tuple whose first item is z, as ``Terrain.geometry``) in the truth frame, or a raster
    dict with ``height_m`` [ix, iy], ``cell_size_m``, ``origin_xy_m``."""
    X, Y = fmap.cell_centres()
    sel = np.isfinite(fmap.dem_m) & (fmap.nearest_range_m <= within_m)
    x, y = _to_truth_frame(X[sel], Y[sel], T_truth_world)
    if callable(height):
        z = height(x, y)
        z = np.asarray(z[0] if isinstance(z, tuple) else z, float)
    else:
        h = np.asarray(height["height_m"], float)
        cs = float(height["cell_size_m"])
        o = np.asarray(height["origin_xy_m"], float)
        ti = np.clip(np.rint((x - o[0]) / cs).astype(np.int64), 0, h.shape[0] - 1)
        tj = np.clip(np.rint((y - o[1]) / cs).astype(np.int64), 0, h.shape[1] - 1)
        z = h[ti, tj]
    err = fmap.dem_m[sel].astype(float) - z
    err = err[np.isfinite(err)]
    if err.size == 0:
        return {"rmse_m": None, "median_abs_m": None, "n_cells": 0}
    return {
        "rmse_m": float(np.sqrt(np.mean(err**2))),
        "median_abs_m": float(np.median(np.abs(err))),
        "n_cells": int(err.size),
    }
