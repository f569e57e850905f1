"""Image tiles of the ground a keyframe sees, put on the ground (issue 16).

Keyframes are taken every ``map.far_range_spacing_m`` of travel
(:func:`furrow.features.patches.select_frames`). The left image's ground region is cut into
tiles by a fixed :class:`TileLayout` (the same for every keyframe of a run): columns of
``s`` px (``map.far_range_tile_px`` at 320 px width, scaled with the width) and row bands
``s`` px high near the vehicle, shorter far away, so that a band spans at most
``max(0.5 m, 15 % of its range)`` of flat ground along the ray (at least 4 px: the LBP
needs a 3x3 neighbourhood). Rows above the flat-ground row of ``map.far_range_m`` are not
tiled (sky, horizon, ground too far).

Each tile is put on the ground through its centre pixel's ray (the integer pixel
``(u0 + w // 2, v0 + h // 2)``):

* ``source = stereo``: the median depth of the tile's valid disparities (one StereoSGBM match
  per keyframe, :func:`furrow.features.patches.disparity_points`, out to
  ``map.far_range_stereo_m``; at least 30 % of the tile's matched pixels valid). A tile whose
  stereo centre lies above the undercarriage in the body frame is not ground (bush, tree,
  obstacle) and is dropped;
* ``source = surface`` (issue 25): elsewhere, the ray's first crossing of the keyframe's
  ground surface: the keyframe's ground plane (below) plus a height correction on a grid of
  :data:`SURFACE_CELL_M` cells in the body frame, the median height of the keyframe's own stereo
  ground points over the plane in each cell (the same match, out to ``map.far_range_m``; at
  least :data:`SURFACE_MIN_POINTS` points, residuals within :data:`SURFACE_MAX_RESID_M`),
  averaged with its 8 neighbours (normalised convolution; holes filled from their neighbours
  :data:`SURFACE_FILL_PASSES` times) and bilinear between cell centres. The plane alone follows
  the ground only to first order, and beyond the 8 m it was fitted on, a 5 cm rise of the
  undulation moves the ray's hit about 1 m along it (at 15 m, the camera 0.8 m up); the far
  stereo depths are noisy one by one but their median over a cell's tens of points is not.
  On the simulated ``parcels`` (bench/far_range.py, true poses) the median error of a 10-20 m
  tile's ground centre fell from about 1.1 m on the plane to about 0.4 m;
* ``source = plane``: where the surface has no correction (no stereo cell near the hit), the
  ray's intersection with the keyframe's ground plane, z = a x + b y + c in the body frame,
  least-squares fitted (twice, trimming residuals over 3 robust sigmas) to the keyframe's
  stereo ground points within ``map.far_range_stereo_m`` (below the undercarriage); the body
  frame's own ground plane z = 0 when fewer than 100 points. Rays that do not meet the
  ground in front of the camera (above its horizon) or meet it beyond ``map.far_range_m``
  (flat distance) are sky or too far: dropped.

The views (below) lift a cell's centre onto the same surface.

Per tile: the 18 appearance features :data:`TILE_FEATURES` (the ``colour_ext`` definitions of
:func:`furrow.features.colour.colour_ext_features`, computed for all tiles of an image at once:
c1c2c3 mean and variance per pixel, grey-gradient mean and std over the grey std, the 10-bin
LBP^riu2 histogram over pixels whose 3x3 neighbourhood lies in the tile), the world x, y, z
of the ground centre, range (m, horizontal distance camera -> ground centre), viewing angle
(rad, the grazing angle between the ray and the ground plane), keyframe time and source.

For the fused map each keyframe also lists its *views*: the world-grid cells (``map.cell_m``
cells, cell (i, j) centred at ((i + 1/2) cell, (j + 1/2) cell)) within ``map.far_range_m``
whose centre, lifted onto the keyframe's ground surface, projects into a kept tile, with that
cell's range, grazing angle and the pixel's colour (the orthophoto). The stereo ground points
(every second matched pixel) are kept for the DEM.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from furrow.config import FurrowConfig
from furrow.errors import DataError, ReaderError
from furrow.features.colour import c1c2c3, colour_constancy
from furrow.features.patches import disparity_points, ground_view, select_frames
from furrow.features.sets import LBP_BINS
from furrow.streams import StereoCalibration, StereoSequence

__all__ = [
    "SOURCE_PLANE",
    "SOURCE_STEREO",
    "SOURCE_SURFACE",
    "GroundSurface",
    "TILE_FEATURES",
    "TileLayout",
    "TileSet",
    "fit_ground_plane",
    "ground_surface",
    "group_median",
    "tile_features",
    "tile_keyframe",
    "tile_layout",
    "tile_run",
]

log = logging.getLogger(__name__)

TILE_FEATURES: list[str] = (
    [f"{c}_{m}" for c in ("c1", "c2", "c3") for m in ("mean", "var")]
    + ["grad_mean", "grad_std"]
    + [f"lbp_{k}" for k in range(LBP_BINS)]
)
"""Appearance features of a tile (rad, rad^2, contrast-normalised gradient, LBP shares)."""

SOURCE_STEREO, SOURCE_PLANE, SOURCE_SURFACE = 0, 1, 2
"""``TileSet.source`` codes: the tile's depth came from its own stereo, from the ground plane,
or from the ground surface (the plane corrected by the keyframe's far stereo)."""

SURFACE_CELL_M = 2.0
SURFACE_MIN_POINTS = 8
SURFACE_MAX_RESID_M = 0.6
SURFACE_FILL_PASSES = 2

MIN_TILE_PX = 4
TILE_MIN_M = 0.5
TILE_REL = 0.15
MIN_STEREO_SHARE = 0.3
MIN_PLANE_POINTS = 100
_LUMA = np.array([0.299, 0.587, 0.114])
TILE_COLOUR_CONSTANCY = False
"""Whether :func:`tile_features` corrects the light's colour per keyframe (issue 25)."""
_FORMAT = "furrow-tiles-1"


@dataclass(frozen=True)
class TileLayout:
    """Tile grid of a camera: row bands ``band_v`` (B, 2) [v0, v1) and column starts
    ``col_u`` (C,) of width ``tile_px``; tile id = band * C + column."""

    band_v: np.ndarray
    col_u: np.ndarray
    tile_px: int
    width: int
    height: int

    @property
    def n_tiles(self) -> int:
        return int(len(self.band_v) * len(self.col_u))

    def id_image(self) -> np.ndarray:
        """(H, W) int32 tile id of every pixel, -1 outside every tile."""
        ids = np.full((self.height, self.width), -1, np.int32)
        nc = len(self.col_u)
        for b, (v0, v1) in enumerate(self.band_v):
            for j, u0 in enumerate(self.col_u):
                ids[v0:v1, u0 : u0 + self.tile_px] = b * nc + j
        return ids

    def centres_px(self) -> tuple[np.ndarray, np.ndarray]:
        """Integer centre pixel (u, v) of every tile, (n_tiles,) each."""
        vc = self.band_v[:, 0] + (self.band_v[:, 1] - self.band_v[:, 0]) // 2
        uc = self.col_u + self.tile_px // 2
        V, U = np.meshgrid(vc, uc, indexing="ij")
        return U.ravel().astype(np.int64), V.ravel().astype(np.int64)


def _flat_range(calib: StereoCalibration, T_body_cam: np.ndarray) -> np.ndarray:
    """(H,) horizontal distance (m) at which the centre column's ray of each row meets the
    body's ground plane z = 0 (inf where it does not)."""
    v = np.arange(calib.height, dtype=float)
    d = np.stack([np.zeros_like(v), (v - calib.cy) / calib.fy, np.ones_like(v)])
    db = T_body_cam[:3, :3] @ d
    h = T_body_cam[2, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(db[2] < 0, h / -db[2], np.inf)
    return t * np.hypot(db[0], db[1])


def tile_layout(
    calib: StereoCalibration, T_body_cam: np.ndarray, far_range_m: float, tile_px_320: int = 16
) -> TileLayout:
    """The tile grid of a camera (see the module docstring): columns ``tile_px_320 * W / 320``
    px wide, bands from the bottom row up to the flat-ground row of ``far_range_m``."""
    w, h = int(calib.width), int(calib.height)
    s = max(MIN_TILE_PX, int(round(tile_px_320 * w / 320.0)))
    r = _flat_range(calib, np.asarray(T_body_cam, float))
    rows = np.flatnonzero(r <= far_range_m)
    bands: list[tuple[int, int]] = []
    if rows.size:
        v_far = int(rows[0])
        v_end = h
        while v_end - MIN_TILE_PX >= v_far:
            a, b = r[v_end - 1], r[v_end - 2]
            dr = abs(b - a) if np.isfinite(a) and np.isfinite(b) else 0.0
            target = max(TILE_MIN_M, TILE_REL * a) if np.isfinite(a) else TILE_MIN_M
            n = s if dr <= 0 else int(np.clip(round(target / dr), MIN_TILE_PX, s))
            v0 = v_end - n
            if v0 < v_far:
                break
            bands.append((v0, v_end))
            v_end = v0
    nc = w // s
    off = (w - nc * s) // 2
    band_v = np.asarray(bands[::-1], np.int64).reshape(-1, 2)
    return TileLayout(band_v, off + s * np.arange(nc, dtype=np.int64), s, w, h)


@dataclass
class TileSet:
    """Tiles of one run (or several, concatenated): (N,) arrays per tile, (V,) per view.

    Tiles: ``features`` (N, F) (:data:`TILE_FEATURES`), ``xyz_m`` (N, 3) world ground centre,
    ``range_m`` horizontal distance from the camera, ``view_angle_rad`` grazing angle,
    ``t_ns`` keyframe time, ``source`` (:data:`SOURCE_STEREO` / :data:`SOURCE_PLANE`),
    ``rgb`` (N, 3) uint8 mean colour, ``keyframe`` index into ``keyframe_t_ns``.
    Views: ``view_tile`` (tile row), ``view_ij`` (V, 2) world cell index, ``view_range_m``,
    ``view_cell_angle_rad``, ``view_rgb`` (V, 3). ``dem_xyz_m`` (M, 3): stereo ground points
    (world). ``cell_m``: the views' cell size. ``stats``: timings (s per keyframe).
    """

    features: np.ndarray
    xyz_m: np.ndarray
    range_m: np.ndarray
    view_angle_rad: np.ndarray
    t_ns: np.ndarray
    source: np.ndarray
    rgb: np.ndarray
    keyframe: np.ndarray
    keyframe_t_ns: np.ndarray
    view_tile: np.ndarray
    view_ij: np.ndarray
    view_range_m: np.ndarray
    view_cell_angle_rad: np.ndarray
    view_rgb: np.ndarray
    dem_xyz_m: np.ndarray
    cell_m: float = 0.25
    feature_names: list[str] = field(default_factory=lambda: list(TILE_FEATURES))
    stats: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @staticmethod
    def empty(cell_m: float = 0.25) -> TileSet:
        f = np.zeros((0, len(TILE_FEATURES)))
        z = np.zeros(0)
        return TileSet(
            f,
            np.zeros((0, 3)),
            z,
            z,
            np.zeros(0, np.int64),
            np.zeros(0, np.uint8),
            np.zeros((0, 3), np.uint8),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros((0, 2), np.int64),
            np.zeros(0, np.float32),
            np.zeros(0, np.float32),
            np.zeros((0, 3), np.uint8),
            np.zeros((0, 3), np.float32),
            cell_m=cell_m,
        )

    def save(self, path: str | Path) -> Path:
        """Write the tile set as a compressed ``.npz`` (atomically); return the path."""
        import io

        from furrow.io.atomic import atomic_write_bytes

        arrays = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if isinstance(getattr(self, f.name), np.ndarray)
        }
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            format=np.array(_FORMAT),
            cell_m=np.float64(self.cell_m),
            feature_names=np.asarray(self.feature_names),
            **arrays,
        )
        return atomic_write_bytes(path, buf.getvalue())

    @staticmethod
    def load(path: str | Path) -> TileSet:
        """Read a tile set written by :meth:`save`.

        Raises:
            ReaderError: missing file, or not a furrow tile set.
        """
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError) as err:
            raise ReaderError(
                f"{p}: cannot read the tile set ({err}); write it with TileSet.save"
            ) from err
        if str(data.pop("format", "")) != _FORMAT:
            raise ReaderError(f"{p}: not a furrow tile set ({_FORMAT}); write it with TileSet.save")
        cell_m = float(data.pop("cell_m"))
        names = [str(n) for n in data.pop("feature_names")]
        return TileSet(**data, cell_m=cell_m, feature_names=names)

    @staticmethod
    def concatenate(sets: Sequence[TileSet]) -> TileSet:
        """Tiles of several runs in one set (for training: features, range, labels); views
        and DEM points are concatenated too, but index tiles and cells of their own run, so
        a concatenated set is for training, not for one map."""
        sets = list(sets)
        if not sets:
            return TileSet.empty()
        out = {}
        for f in fields(TileSet):
            vals = [getattr(s, f.name) for s in sets]
            if all(isinstance(v, np.ndarray) for v in vals):
                out[f.name] = np.concatenate(vals)
        return TileSet(**out, cell_m=sets[0].cell_m, feature_names=list(sets[0].feature_names))


# ---------------------------------------------------------------------------------- features
def _lbp_codes(grey: np.ndarray) -> np.ndarray:
    """(H-2, W-2) LBP^riu2 code of every interior pixel (as :func:`lbp_histogram`)."""
    h, w = grey.shape
    centre = grey[1:-1, 1:-1]
    offsets = [(-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1)]
    bits = np.stack(
        [grey[1 + dy : h - 1 + dy, 1 + dx : w - 1 + dx] >= centre for dy, dx in offsets]
    )
    ones = bits.sum(axis=0)
    transitions = (bits != np.roll(bits, 1, axis=0)).sum(axis=0)
    return np.where(transitions <= 2, ones, LBP_BINS - 1)


def tile_features(
    rgb: np.ndarray, ids: np.ndarray, n_tiles: int, constancy: bool | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:data:`TILE_FEATURES` (n_tiles, 18) and mean RGB (n_tiles, 3) of every tile of an
    (H, W, 3) uint8 image whose pixels carry tile ``ids`` (-1: none); one pass of
    ``np.bincount`` per statistic. Empty tiles are NaN. With ``constancy`` (default
    :data:`TILE_COLOUR_CONSTANCY`) the c1c2c3 statistics are taken after the near-range
    patches' colour constancy (:func:`furrow.features.colour.colour_constancy`), the light
    estimated over all the keyframe's tiled ground."""
    rows = np.flatnonzero((ids >= 0).any(axis=1))
    if rows.size == 0:
        return np.full((n_tiles, len(TILE_FEATURES)), np.nan), np.zeros((n_tiles, 3), np.uint8)
    r0, r1 = max(0, rows[0] - 1), min(ids.shape[0], rows[-1] + 2)
    img = np.asarray(rgb[r0:r1], np.float64)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    tid = ids[r0:r1]
    m = tid >= 0
    g = tid[m]
    n = np.bincount(g, minlength=n_tiles).astype(float)
    on = TILE_COLOUR_CONSTANCY if constancy is None else constancy
    c = c1c2c3(colour_constancy(img, m) if on else img)[m]
    grey = img @ _LUMA / 255.0
    gy, gx = np.gradient(grey)
    grad = np.hypot(gx, gy)[m]
    gv = grey[m]

    def mean(x: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.bincount(g, x, n_tiles) / n

    cols = []
    for k in range(3):
        mu = mean(c[:, k])
        cols += [mu, np.maximum(mean(c[:, k] ** 2) - mu**2, 0.0)]
    g_sd = np.sqrt(np.maximum(mean(gv**2) - mean(gv) ** 2, 0.0))
    gm = mean(grad)
    g_sd_grad = np.sqrt(np.maximum(mean(grad**2) - gm**2, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        cols += [gm / g_sd, g_sd_grad / g_sd]
    # LBP over pixels whose 3x3 neighbourhood lies in one tile
    code = _lbp_codes(grey)
    centre = tid[1:-1, 1:-1]
    same = centre >= 0
    hh, ww = tid.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            same &= tid[1 + dy : hh - 1 + dy, 1 + dx : ww - 1 + dx] == centre
    counts = (
        np.bincount(centre[same] * LBP_BINS + code[same], minlength=n_tiles * LBP_BINS)
        .reshape(n_tiles, LBP_BINS)
        .astype(float)
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        lbp = counts / counts.sum(axis=1, keepdims=True)
    feats = np.column_stack([*cols, lbp])
    rgb_mean = np.stack([mean(img[..., k][m]) for k in range(3)], axis=1)
    return feats, np.nan_to_num(rgb_mean).round().clip(0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------- geometry
def fit_ground_plane(p_body: np.ndarray) -> tuple[np.ndarray, int]:
    """(a, b, c) of z = a x + b y + c (body frame, m) least-squares fitted to ground points
    (N, 3), twice, the second time without residuals over 3 robust sigmas (at least 2 cm);
    (0, 0, 0) (the body's ground plane) with fewer than :data:`MIN_PLANE_POINTS`. Returns the
    coefficients and the number of points used."""
    if len(p_body) < MIN_PLANE_POINTS:
        return np.zeros(3), 0
    A = np.column_stack([p_body[:, 0], p_body[:, 1], np.ones(len(p_body))])
    z = p_body[:, 2]
    keep = np.ones(len(z), bool)
    coef = np.zeros(3)
    for _ in range(2):
        coef = np.linalg.lstsq(A[keep], z[keep], rcond=None)[0]
        res = z - A @ coef
        sigma = max(1.4826 * np.median(np.abs(res[keep])), 0.02 / 3)
        keep = np.abs(res) <= 3 * sigma
        if keep.sum() < MIN_PLANE_POINTS:
            break
    return coef, int(keep.sum())


@dataclass(frozen=True)
class GroundSurface:
    """A keyframe's ground in its body frame: the plane z = a x + b y + c (``plane``) plus a
    height correction ``dz`` on cells of ``cell_m`` (cell (i, j) centred at
    (x0 + (i + 1/2) cell, y0 + (j + 1/2) cell), NaN where no stereo cell is near)."""

    plane: np.ndarray
    x0: float = 0.0
    y0: float = 0.0
    cell_m: float = SURFACE_CELL_M
    dz: np.ndarray = field(default_factory=lambda: np.full((1, 1), np.nan))

    def correction(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear correction (m) at body (x, y); NaN where a corner cell has none."""
        fi = (np.asarray(x, float) - self.x0) / self.cell_m - 0.5
        fj = (np.asarray(y, float) - self.y0) / self.cell_m - 0.5
        ni, nj = self.dz.shape
        i = np.floor(fi).astype(np.int64)
        j = np.floor(fj).astype(np.int64)
        a, b = fi - i, fj - j
        i0, i1 = np.clip(i, 0, ni - 1), np.clip(i + 1, 0, ni - 1)
        j0, j1 = np.clip(j, 0, nj - 1), np.clip(j + 1, 0, nj - 1)
        d = self.dz
        out = (
            d[i0, j0] * (1 - a) * (1 - b)
            + d[i1, j0] * a * (1 - b)
            + d[i0, j1] * (1 - a) * b
            + d[i1, j1] * a * b
        )
        outside = (fi < -0.5) | (fi > ni - 0.5) | (fj < -0.5) | (fj > nj - 0.5)
        return np.where(outside, np.nan, out)

    def height(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground height z (m, body frame) at (x, y), and whether the correction was there
        (else the plane's)."""
        a, b, c = self.plane
        corr = self.correction(x, y)
        has = np.isfinite(corr)
        return a * np.asarray(x) + b * np.asarray(y) + c + np.where(has, corr, 0.0), has

    def intersect(
        self, origin: np.ndarray, d: np.ndarray, t_max: float, step_m: float = 0.1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Parameter t (NaN: no hit) of the first crossing of the rays origin + t d (body
        frame; d (N, 3), any length) with the surface, marched in steps of ``step_m`` of
        horizontal travel out to ``t_max`` (in units of d) and refined linearly; and whether
        the hit's height had the correction."""
        d = np.asarray(d, float)
        n = len(d)
        if n == 0:
            return np.zeros(0), np.zeros(0, bool)
        horiz = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        n_steps = int(np.ceil(t_max * horiz.max() / step_m)) + 1
        ts = np.arange(n_steps)[None, :] * (step_m / horiz)[:, None]  # (N, S)
        px = origin[0] + ts * d[:, 0, None]
        py = origin[1] + ts * d[:, 1, None]
        pz = origin[2] + ts * d[:, 2, None]
        zg, _ = self.height(px, py)
        above = pz - zg
        below = (above <= 0) & (ts <= t_max)
        hit = below.any(axis=1)
        k = np.argmax(below, axis=1)
        k0 = np.maximum(k - 1, 0)
        r = np.arange(n)
        a0, a1 = above[r, k0], above[r, k]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(a0 > a1, a0 / (a0 - a1), 0.0)
        t = ts[r, k0] + frac * (ts[r, k] - ts[r, k0])
        t = np.where(hit & (k > 0), t, np.nan)
        p = origin + np.nan_to_num(t)[:, None] * d
        _, has = self.height(p[:, 0], p[:, 1])
        return t, has & np.isfinite(t)


def ground_surface(
    p_body: np.ndarray, plane: np.ndarray, extent_m: float, cell_m: float = SURFACE_CELL_M
) -> GroundSurface:
    """The :class:`GroundSurface` of a keyframe from its stereo points ``p_body`` (N, 3) (body
    frame, any range) and its ground ``plane`` (a, b, c): per cell of ``cell_m`` over
    x in [0, ``extent_m``], y in [-``extent_m``, ``extent_m``] the median of the points'
    heights over the plane (those within :data:`SURFACE_MAX_RESID_M`; a cell of fewer than
    :data:`SURFACE_MIN_POINTS` has none), then each cell the mean of the medians of itself
    and its 8 neighbours that have one (NaN if none has)."""
    n_i = max(1, int(np.ceil(extent_m / cell_m)))
    n_j = 2 * n_i
    x0, y0 = 0.0, -n_i * cell_m
    p = np.asarray(p_body, float).reshape(-1, 3)
    res = p[:, 2] - (plane[0] * p[:, 0] + plane[1] * p[:, 1] + plane[2])
    i = np.floor((p[:, 0] - x0) / cell_m).astype(np.int64)
    j = np.floor((p[:, 1] - y0) / cell_m).astype(np.int64)
    ok = (np.abs(res) <= SURFACE_MAX_RESID_M) & (i >= 0) & (i < n_i) & (j >= 0) & (j < n_j)
    med, count = group_median(i[ok] * n_j + j[ok], res[ok], n_i * n_j)
    med = np.where(count >= SURFACE_MIN_POINTS, med, np.nan).reshape(n_i, n_j)
    dz = _neighbour_mean(med)
    for _ in range(SURFACE_FILL_PASSES):  # holes: the mean of the neighbours that have one
        dz = np.where(np.isfinite(dz), dz, _neighbour_mean(dz))
    return GroundSurface(np.asarray(plane, float), x0, y0, float(cell_m), dz)


def _neighbour_mean(v: np.ndarray) -> np.ndarray:
    """Each cell's mean over itself and its 8 neighbours of the finite values (NaN if none)."""
    n_i, n_j = v.shape
    has = np.isfinite(v)
    val = np.pad(np.where(has, v, 0.0), 1)
    wgt = np.pad(has.astype(float), 1)
    num = np.zeros((n_i, n_j))
    den = np.zeros((n_i, n_j))
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            num += val[di : di + n_i, dj : dj + n_j]
            den += wgt[di : di + n_i, dj : dj + n_j]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def group_median(
    group: np.ndarray, values: np.ndarray, n_groups: int
) -> tuple[np.ndarray, np.ndarray]:
    """Median (lower median for even counts) of ``values`` per group (0..n_groups-1; NaN for
    an empty group), and the counts."""
    order = np.lexsort((values, group))
    g, v = group[order], values[order]
    counts = np.bincount(g, minlength=n_groups)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    med = np.full(n_groups, np.nan)
    has = counts > 0
    med[has] = v[start[has] + (counts[has] - 1) // 2]
    return med, counts


@dataclass
class KeyframeTiles:
    """What :func:`tile_keyframe` finds in one keyframe (tiles kept, their views, DEM points)."""

    tile: np.ndarray  # layout tile id of each kept tile
    features: np.ndarray
    xyz_m: np.ndarray
    range_m: np.ndarray
    view_angle_rad: np.ndarray
    source: np.ndarray
    rgb: np.ndarray
    view_tile: np.ndarray  # index into the kept tiles
    view_ij: np.ndarray
    view_range_m: np.ndarray
    view_angle_rad_cell: np.ndarray
    view_rgb: np.ndarray
    dem_xyz_m: np.ndarray
    plane_body: np.ndarray


def tile_keyframe(
    left: np.ndarray,
    right: np.ndarray,
    calib: StereoCalibration,
    T_world_body: np.ndarray,
    T_body_cam: np.ndarray,
    layout: TileLayout,
    *,
    far_range_m: float,
    stereo_range_m: float,
    clearance_m: float,
    cell_m: float,
    ids: np.ndarray | None = None,
    far_stereo: bool = True,
) -> KeyframeTiles:
    """Tiles of one keyframe on the ground, with features and views (module docstring).

    ``T_world_body`` (4, 4) is the keyframe's pose, ``T_body_cam`` the left optical frame in
    the body, ``clearance_m`` the undercarriage height (ground points lie below it in the
    body frame), ``cell_m`` the world grid of the views. ``far_stereo`` False puts the tiles
    beyond ``stereo_range_m`` on the fitted plane alone (the placement before issue 25)."""
    ids = layout.id_image() if ids is None else ids
    n_t = layout.n_tiles
    fx, fy, cx, cy = calib.fx, calib.fy, calib.cx, calib.cy
    R_bc, c_b = T_body_cam[:3, :3], T_body_cam[:3, 3]
    T_wc = T_world_body @ T_body_cam
    first_row = int(layout.band_v[0, 0]) if len(layout.band_v) else 0
    _, d_max = ground_view(calib, T_body_cam, stereo_range_m)
    # one SGBM match: 3-D points with their pixels
    match_m = max(far_range_m, stereo_range_m) if far_stereo else stereo_range_m
    p_cam, _ = disparity_points(
        left, right, calib, match_m, stride=1, first_row=first_row, max_disparity_px=d_max
    )
    k = max(1, int(calib.width) // 320)
    u_pt = np.rint(p_cam[:, 0] * fx / p_cam[:, 2] + cx).astype(np.int64)
    v_pt = np.rint(p_cam[:, 1] * fy / p_cam[:, 2] + cy).astype(np.int64)
    inside = (u_pt >= 0) & (u_pt < calib.width) & (v_pt >= 0) & (v_pt < calib.height)
    p_body = p_cam @ R_bc.T + c_b
    near_pt = p_cam[:, 2] <= stereo_range_m  # the depth the plane and the stereo tiles use
    ground = inside & near_pt & (p_body[:, 2] < clearance_m)
    plane, _ = fit_ground_plane(p_body[ground])
    surface = ground_surface(p_body[inside] if far_stereo else np.zeros((0, 3)), plane, far_range_m)
    n_b = np.array([-plane[0], -plane[1], 1.0])
    n_b /= np.linalg.norm(n_b)
    # stereo depth per tile: median depth of its matched pixels
    tid_pt = np.where(
        inside & near_pt, ids[v_pt.clip(0, calib.height - 1), u_pt.clip(0, calib.width - 1)], -1
    )
    has_t = tid_pt >= 0
    z_med, n_pts = group_median(tid_pt[has_t], p_cam[has_t, 2], n_t)
    tile_h = np.repeat(layout.band_v[:, 1] - layout.band_v[:, 0], len(layout.col_u))
    matched_px = tile_h * layout.tile_px / float(k * k)
    uc, vc = layout.centres_px()
    d_cam = np.column_stack([(uc - cx) / fx, (vc - cy) / fy, np.ones(n_t)])  # depth-1 rays
    d_body = d_cam @ R_bc.T
    use_stereo = (n_pts >= MIN_STEREO_SHARE * matched_px) & np.isfinite(z_med)
    p_st = c_b + d_body * np.nan_to_num(z_med)[:, None]
    obstacle = use_stereo & (p_st[:, 2] >= clearance_m)
    # the ray's first crossing of the ground surface (the plane where it has no correction)
    t_max = 1.5 * far_range_m / max(float(np.hypot(d_body[:, 0], d_body[:, 1]).min()), 1e-3)
    t_pl, on_surface = surface.intersect(c_b, d_body, t_max)
    p_pl = c_b + d_body * t_pl[:, None]
    p_tile = np.where(use_stereo[:, None], p_st, p_pl)
    rng = np.hypot(p_tile[:, 0] - c_b[0], p_tile[:, 1] - c_b[1])
    ok = ~obstacle & np.isfinite(rng) & (rng <= far_range_m) & (use_stereo | (t_pl > 0))
    feats, rgb_mean = tile_features(left, ids, n_t)
    ok &= np.isfinite(feats).all(axis=1)
    keep = np.flatnonzero(ok)
    d_unit = d_body / np.linalg.norm(d_body, axis=1, keepdims=True)
    angle = np.arcsin(np.clip(np.abs(d_unit @ n_b), 0.0, 1.0))
    xyz_w = p_tile[keep] @ T_world_body[:3, :3].T + T_world_body[:3, 3]
    # views: world cells whose centre on the keyframe's ground plane projects into a kept tile
    cam_w = T_wc[:3, 3]
    i0, i1 = (
        np.floor((cam_w[:2] - far_range_m) / cell_m).astype(np.int64),
        np.floor((cam_w[:2] + far_range_m) / cell_m).astype(np.int64),
    )
    I, J = np.meshgrid(np.arange(i0[0], i1[0] + 1), np.arange(i0[1], i1[1] + 1), indexing="ij")
    I, J = I.ravel(), J.ravel()
    xw, yw = (I + 0.5) * cell_m, (J + 0.5) * cell_m
    near = np.hypot(xw - cam_w[0], yw - cam_w[1]) <= far_range_m
    I, J, xw, yw = I[near], J[near], xw[near], yw[near]
    R_wb, t_wb = T_world_body[:3, :3], T_world_body[:3, 3]
    # body (x, y) of the cell centre at the world height of the body origin, then onto the ground
    pb = (np.column_stack([xw, yw, np.full(xw.size, t_wb[2])]) - t_wb) @ R_wb
    pb[:, 2] = surface.height(pb[:, 0], pb[:, 1])[0]
    pc = (pb - c_b) @ R_bc
    front = pc[:, 2] > 0.3
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(fx * pc[:, 0] / pc[:, 2] + cx + 0.5)
        v = np.floor(fy * pc[:, 1] / pc[:, 2] + cy + 0.5)
    inimg = front & (u >= 0) & (u < calib.width) & (v >= 0) & (v < calib.height)
    u, v = u[inimg].astype(np.int64), v[inimg].astype(np.int64)
    tid = ids[v, u]
    row_of = np.full(n_t, -1, np.int64)
    row_of[keep] = np.arange(keep.size)
    vt = np.where(tid >= 0, row_of[np.maximum(tid, 0)], -1)
    sel = vt >= 0
    pbv = pb[inimg][sel]
    ray = (pbv - c_b) / np.linalg.norm(pbv - c_b, axis=1, keepdims=True)
    v_angle = np.arcsin(np.clip(np.abs(ray @ n_b), 0.0, 1.0))
    v_rng = np.hypot(pbv[:, 0] - c_b[0], pbv[:, 1] - c_b[1])
    img = left if left.ndim == 3 else np.repeat(left[..., None], 3, axis=2)
    dem = p_body[ground][::2] @ R_wb.T + t_wb
    return KeyframeTiles(
        tile=keep,
        features=feats[keep],
        xyz_m=xyz_w,
        range_m=rng[keep],
        view_angle_rad=angle[keep],
        source=np.where(
            use_stereo[keep],
            SOURCE_STEREO,
            np.where(on_surface[keep], SOURCE_SURFACE, SOURCE_PLANE),
        ).astype(np.uint8),
        rgb=rgb_mean[keep],
        view_tile=vt[sel],
        view_ij=np.column_stack([I[inimg][sel], J[inimg][sel]]),
        view_range_m=v_rng.astype(np.float32),
        view_angle_rad_cell=v_angle.astype(np.float32),
        view_rgb=img[v[sel], u[sel], :3].astype(np.uint8),
        dem_xyz_m=dem.astype(np.float32),
        plane_body=plane,
    )


def tile_run(
    stereo: StereoSequence,
    T_world_body_at: Callable[[np.ndarray], np.ndarray],
    config: FurrowConfig,
    frame_indices: Sequence[int] | None = None,
    on_frame: Callable[[int, int], None] | None = None,
    far_stereo: bool = True,
) -> TileSet:
    """Tiles of a run's keyframes (one each ``map.far_range_spacing_m`` of travel unless
    ``frame_indices`` are given), on the ground through ``T_world_body_at(t_ns) -> (M, 4, 4)``
    (the smoothed poses). ``stats['seconds_per_keyframe']`` is the mean wall time per
    keyframe (match + features + projection, image decoding excluded).

    Raises:
        DataError: the stereo stream is empty.
    """
    mc = config.map
    if len(stereo) == 0:
        raise DataError(
            "far-range map: the stereo stream has no frame; record images to map far range"
        )
    T_body_cam = config.sensors.T_body_cam()
    calib = stereo.calibration
    if frame_indices is None:
        T_all = T_world_body_at(stereo.t_ns)
        frames = select_frames(stereo.t_ns, stereo.t_ns, T_all, mc.far_range_spacing_m)
    else:
        frames = np.asarray(list(frame_indices), np.int64)
    layout = tile_layout(calib, T_body_cam, mc.far_range_m, mc.far_range_tile_px)
    ids = layout.id_image()
    t_frames = stereo.t_ns[frames]
    T_wb = T_world_body_at(t_frames)
    parts: list[KeyframeTiles] = []
    spent = 0.0
    for k, i in enumerate(frames):
        left, right = stereo.pair(int(i))
        t0 = time.perf_counter()
        parts.append(
            tile_keyframe(
                left,
                right,
                calib,
                T_wb[k],
                T_body_cam,
                layout,
                far_range_m=mc.far_range_m,
                stereo_range_m=min(mc.far_range_stereo_m, mc.far_range_m),
                clearance_m=config.vehicle.undercarriage_height_m,
                cell_m=mc.cell_m,
                ids=ids,
                far_stereo=far_stereo,
            )
        )
        spent += time.perf_counter() - t0
        if on_frame:
            on_frame(k + 1, len(frames))
    if not parts:
        return TileSet.empty(mc.cell_m)
    n = np.array([p.tile.size for p in parts])
    base = np.concatenate([[0], np.cumsum(n)[:-1]])
    return TileSet(
        features=np.concatenate([p.features for p in parts]),
        xyz_m=np.concatenate([p.xyz_m for p in parts]),
        range_m=np.concatenate([p.range_m for p in parts]),
        view_angle_rad=np.concatenate([p.view_angle_rad for p in parts]),
        t_ns=np.repeat(t_frames, n),
        source=np.concatenate([p.source for p in parts]),
        rgb=np.concatenate([p.rgb for p in parts]),
        keyframe=np.repeat(np.arange(len(parts)), n),
        keyframe_t_ns=t_frames.astype(np.int64),
        view_tile=np.concatenate([p.view_tile + b for p, b in zip(parts, base, strict=True)]),
        view_ij=np.concatenate([p.view_ij for p in parts]),
        view_range_m=np.concatenate([p.view_range_m for p in parts]),
        view_cell_angle_rad=np.concatenate([p.view_angle_rad_cell for p in parts]),
        view_rgb=np.concatenate([p.view_rgb for p in parts]),
        dem_xyz_m=np.concatenate([p.dem_xyz_m for p in parts]),
        cell_m=float(mc.cell_m),
        stats={"seconds_per_keyframe": spent / len(parts), "n_keyframes": float(len(parts))},
    )
