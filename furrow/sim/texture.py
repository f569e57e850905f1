"""Ground textures: one periodic albedo tile per terrain class, with a mip pyramid.

A tile is a function of world ground coordinates (x, y) only, so features stay put on the
ground from frame to frame and between the two cameras. It is built from the class's
appearance (catalogue): base colour, medium-scale mottling, fine grain, and scattered
elements found with cellular (Worley) noise - stones and pebbles (shaded domes), flat spots
(dry leaves), clods (cells with dark cracks). Element relief is shaded for the run's sun
direction. The pyramid (2 x 2 box filter per level) lets the renderer pick the level that
matches each pixel's ground footprint, so distant ground does not alias.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from furrow.sim.catalogue import Appearance, Element
from furrow.sim.terrain import remap_points, spectral_tile

__all__ = ["TextureTile", "make_texture"]

AMBIENT = 0.45
"""Share of diffuse sky light in the shading (the rest is the sun, Lambertian)."""
LUMA = np.array([0.299, 0.587, 0.114], np.float32)
"""Rec. 601 luminance weights (the grey right camera)."""


@dataclass(frozen=True)
class TextureTile:
    """Mip pyramid of a periodic tile packed in one atlas image per channel set:
    ``rgb`` (H, W, 3) and ``grey`` (H, W) float32 luminance. Level l has ``sizes[l]``
    texels a side of ``texel_m * 2**l`` metres, at rows ``row_off[l]`` and columns
    ``col_off[l]`` of the atlas (image rows are the tile's ix, columns its iy), followed by a
    one-texel gutter holding its wrapped first row and column, so that bilinear lookups at
    [0, size) never leave the level."""

    texel_m: float
    sizes: np.ndarray
    row_off: np.ndarray
    col_off: np.ndarray
    rgb: np.ndarray
    grey: np.ndarray

    @property
    def levels(self) -> int:
        return int(self.sizes.size)

    @property
    def period_m(self) -> float:
        return float(self.sizes[0] * self.texel_m)


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    u = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _shade(
    nx: np.ndarray, ny: np.ndarray, nz: np.ndarray, sun: np.ndarray, ambient: float = AMBIENT
) -> np.ndarray:
    """Lambertian shading relative to flat ground (1.0 on a flat surface), with the diffuse
    share ``ambient`` of the light."""
    lam = np.maximum(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0)
    return (ambient + (1 - ambient) * lam) / (ambient + (1 - ambient) * sun[2])


def _worley(rng: np.random.Generator, el: Element, n: int, texel: float) -> tuple[np.ndarray, ...]:
    """Nearest element per texel: normalised distance q (< 1 inside), unit offset from the
    element centre (ux, uy), the gap between the nearest and second-nearest centres (m, for
    cracks) and the element's cell id. Periodic over the tile."""
    period = n * texel
    nc = max(1, int(round(period / el.cell_m)))
    cs = np.float32(period / nc)
    m = nc * nc
    jx = rng.uniform(0.15, 0.85, m).astype(np.float32)
    jy = rng.uniform(0.15, 0.85, m).astype(np.float32)
    present = rng.uniform(size=m) < el.fill
    e = max(el.elongation, 1.0)
    radius = rng.uniform(el.radius_m[0], el.radius_m[1], m)
    inv_r = (1.0 / np.minimum(radius, float(cs) / e)).astype(np.float32)
    inv_r[~present] = 0.0  # q = 0 * dist: flagged below via the presence test
    angle = rng.uniform(0, np.pi, m)
    ca, sa = np.cos(angle).astype(np.float32), np.sin(angle).astype(np.float32)
    coords = (np.arange(n, dtype=np.float32) + 0.5) * np.float32(texel)
    cx = np.floor(coords / cs).astype(np.int64)
    lx = coords - cx.astype(np.float32) * cs  # position inside the cell, per axis
    shape = (n, n)
    best_q = np.full(shape, np.inf, np.float32)
    best_d1 = np.full(shape, np.inf, np.float32)
    best_d2 = np.full(shape, np.inf, np.float32)
    best_id = np.zeros(shape, np.int64)
    ux = np.zeros(shape, np.float32)
    uy = np.zeros(shape, np.float32)
    for ox in (-1, 0, 1):
        ix = (cx + ox) % nc
        for oy in (-1, 0, 1):
            iy = (cx + oy) % nc
            k = ix[:, None] * nc + iy[None, :]
            dx = lx[:, None] - (ox + jx[k]) * cs
            dy = lx[None, :] - (oy + jy[k]) * cs
            dist = np.hypot(dx, dy)
            closer = dist < best_d1
            np.copyto(best_d2, np.where(closer, best_d1, np.minimum(best_d2, dist)))
            np.copyto(best_d1, dist, where=closer)
            c, s = ca[k], sa[k]
            q = np.hypot((dx * c + dy * s) / e, dy * c - dx * s) * inv_r[k]
            q[~present[k]] = np.inf
            better = q < best_q
            np.copyto(best_q, q, where=better)
            np.copyto(best_id, k, where=better)
            inv = 1.0 / np.maximum(dist, 1e-6)
            np.copyto(ux, dx * inv, where=better)
            np.copyto(uy, dy * inv, where=better)
    return best_q, ux, uy, best_d2 - best_d1, best_id, nc


def make_texture(
    appearance: Appearance,
    rng: np.random.Generator,
    texel_m: float,
    n: int,
    sun_dir: np.ndarray,
    ambient: float = AMBIENT,
    with_bare: bool = False,
) -> TextureTile | tuple[TextureTile, TextureTile]:
    """Build class ``appearance``'s periodic tile (n x n texels of ``texel_m``; n a power of
    two) lit by the unit vector ``sun_dir`` (world, towards the sun) with the diffuse share
    ``ambient`` (overcast: the elements' relief shading flattens), with its mip pyramid.
    ``with_bare``: also the same tile without its scattered elements (stones, spots; clods
    stay), for ground where they thin out (the same random draws: the first tile is the one
    made without it)."""
    base = np.asarray(appearance.base_rgb, np.float32)
    mottle = spectral_tile(rng, n, texel_m, 2.0, 0.05, min(0.6, n * texel_m / 2))
    grain = spectral_tile(rng, n, texel_m, 0.5, 2.5 * texel_m, 0.05)
    chroma = spectral_tile(rng, n, texel_m, 2.0, 0.08, min(0.6, n * texel_m / 2))
    bright = (1.0 + 0.5 * appearance.variation * mottle) * (1.0 + appearance.grain * grain)
    tint = np.array([1.0, 0.0, -1.0], np.float32) * appearance.hue_variation
    rgb = base[None, None, :] * bright[..., None] * (1.0 + chroma[..., None] * tint)
    # the shadows in cracks and around stones come from the direct sun: they weaken with the
    # diffuse share (1 for the clear sky of AMBIENT, 0 overcast)
    direct = (1.0 - ambient) / (1.0 - AMBIENT)
    bare = None
    for el in appearance.elements:
        if with_bare and bare is None and el.kind != "clods":
            bare = rgb.copy()
        q, ux, uy, gap, cell_id, nc = _worley(rng, el, n, texel_m)
        # per-element jitter: mostly brightness, a little chroma
        jitter = rng.standard_normal((nc * nc, 1)).astype(np.float32) * el.rgb_jitter
        jitter = jitter + rng.standard_normal((nc * nc, 3)).astype(np.float32) * (
            0.15 * el.rgb_jitter
        )
        col = np.asarray(el.rgb, np.float32)[None, None, :] + jitter[cell_id]
        if el.kind == "clods":
            # every cell is a clod; cracks where the two nearest centres are nearly equidistant
            crack = 1.0 - _smoothstep(0.0, 2.5 * texel_m, gap)
            hump = np.sqrt(np.clip(1.0 - (q / max(q.max(), 1e-6)) ** 2, 0.0, 1.0))
            qn = np.clip(q * 0.5, 0.0, 0.999)
            shade = _shade(ux * qn, uy * qn, np.sqrt(1 - qn**2), sun_dir, ambient)
            shade = 1.0 + el.relief * (shade - 1.0)
            mix = 0.6 + 0.4 * hump
            rgb = (rgb * (1 - mix[..., None]) + col * mix[..., None]) * shade[..., None]
            rgb *= (1.0 - 0.45 * el.relief * direct * crack)[..., None]
            if bare is not None:
                bare = rgb.copy()  # clods are the ground itself: in the bare tile too
            continue
        r_m = float(np.mean(el.radius_m))
        alpha = np.clip((1.0 - q) * r_m / texel_m + 0.5, 0.0, 1.0)
        qc = np.clip(q, 0.0, 0.999)
        if el.kind == "stones":
            shade = _shade(ux * qc, uy * qc, np.sqrt(1.0 - qc**2), sun_dir, ambient)
            shade = 1.0 + el.relief * (shade - 1.0)
            ring = _smoothstep(1.35, 1.0, q) * (1.0 - alpha)  # contact shadow around it
            rgb *= (1.0 - 0.25 * el.relief * direct * ring)[..., None]
            col = col * shade[..., None]
        rgb = rgb * (1 - alpha[..., None]) + col * alpha[..., None]
    tile = _pyramid(texel_m, rgb)
    if not with_bare:
        return tile
    return tile, (tile if bare is None else _pyramid(texel_m, bare))


def _pyramid(texel_m: float, rgb: np.ndarray) -> TextureTile:
    rgb = np.clip(rgb, 0, 255).astype(np.float32)
    levels = [rgb]
    while levels[-1].shape[0] > 4:
        a = levels[-1]
        levels.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))
    return _atlas(float(texel_m), levels)


def _atlas(texel_m: float, levels: list[np.ndarray]) -> TextureTile:
    """Pack mip levels into one atlas: level 0 at the top left, the others stacked in a
    column to its right, each with a one-texel wrap-around gutter."""
    sizes = np.array([lv.shape[0] for lv in levels], np.int64)
    n0 = int(sizes[0])
    row_off = np.zeros(sizes.size, np.int64)
    col_off = np.zeros(sizes.size, np.int64)
    if sizes.size > 1:
        col_off[1:] = n0 + 1
        row_off[1:] = np.concatenate([[0], np.cumsum(sizes[1:-1] + 1)])
    width = n0 + 1 + (int(sizes[1]) + 1 if sizes.size > 1 else 0)
    height = max(n0 + 1, int((sizes[1:] + 1).sum()))
    rgb = np.zeros((height, width, 3), np.float32)
    for lv, r0, c0 in zip(levels, row_off, col_off, strict=True):
        n = lv.shape[0]
        rgb[r0 : r0 + n + 1, c0 : c0 + n + 1] = np.pad(lv, ((0, 1), (0, 1), (0, 0)), mode="wrap")
    grey = np.ascontiguousarray(rgb @ LUMA)
    return TextureTile(texel_m, sizes, row_off, col_off, rgb, grey)


def stack_tiles(tiles: list[TextureTile]) -> tuple[TextureTile, np.ndarray]:
    """One atlas holding several tiles of the same layout one below the other, and the row
    at which each starts (pass it per pixel to :func:`sample_texture` as ``row_base``)."""
    first = tiles[0]
    for tl in tiles[1:]:
        if tl.texel_m != first.texel_m or not np.array_equal(tl.sizes, first.sizes):
            raise ValueError("stacked tiles need the same texel size and level sizes")
    h = first.rgb.shape[0]
    stacked = TextureTile(
        first.texel_m,
        first.sizes,
        first.row_off,
        first.col_off,
        np.concatenate([tl.rgb for tl in tiles], axis=0),
        np.concatenate([tl.grey for tl in tiles], axis=0),
    )
    return stacked, np.arange(len(tiles), dtype=np.float32) * np.float32(h)


def sample_texture(
    tile: TextureTile,
    x: np.ndarray,
    y: np.ndarray,
    level: np.ndarray,
    grey: bool = False,
    row_base: np.ndarray | None = None,
) -> np.ndarray:
    """Colour of ``tile`` at world points: (N, 3) RGB or, with ``grey``, (N,) luminance,
    float32, trilinear at mip ``level`` (float, 0 = finest): bilinear in the two nearest
    levels (OpenCV remap on the atlas), blended by the fractional level. ``row_base`` (per
    point) selects a tile in a :func:`stack_tiles` atlas."""
    f32 = np.float32
    top = tile.levels - 1
    lv = np.clip(np.asarray(level, f32), 0.0, float(top))
    l0 = np.minimum(lv.astype(np.int32), max(top - 1, 0))
    frac = lv - l0
    img = tile.grey if grey else tile.rgb
    sizes = tile.sizes.astype(f32)
    scale = (1.0 / (tile.texel_m * 2.0 ** np.arange(tile.levels))).astype(f32)
    row_off, col_off = tile.row_off.astype(f32), tile.col_off.astype(f32)
    x = np.asarray(x, f32)
    y = np.asarray(y, f32)
    out = None
    for k in (0, 1) if top > 0 else (0,):
        lk = (l0 + k).astype(np.intp)
        s, n = np.take(scale, lk), np.take(sizes, lk)
        inv_n = f32(1.0) / n
        u = x * s - f32(0.5)
        u -= np.floor(u * inv_n) * n  # wrap into [0, n)
        v = y * s - f32(0.5)
        v -= np.floor(v * inv_n) * n
        u += np.take(row_off, lk)
        if row_base is not None:
            u += row_base
        v += np.take(col_off, lk)
        col = _remap(img, u, v)
        if out is None:
            out = col
        else:
            out += (col - out) * (frac if grey else frac[:, None])
    return out


def _remap(img: np.ndarray, rows: np.ndarray, cols: np.ndarray, wrap: bool = False) -> np.ndarray:
    """Bilinear samples of ``img`` at fractional (row, column) positions: (N,) or (N, C)."""
    return remap_points(img, rows, cols, wrap)


def sample_periodic(img: np.ndarray, cell_m: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a periodic (n, n[, C]) float32 image [ix, iy] whose texel centres
    are at (i + 0.5) ``cell_m``, at world x, y."""
    inv = np.float32(1.0 / cell_m)
    u = np.asarray(x, np.float32) * inv - np.float32(0.5)
    v = np.asarray(y, np.float32) * inv - np.float32(0.5)
    return _remap(img, u, v, wrap=True)


def texel_for(footprint_m: float) -> tuple[float, int]:
    """Texel size and tile size for a finest pixel footprint: texels no coarser than twice
    the nearest pixel, 5 mm to 2 cm, and a tile of about 5 m (a power of two)."""
    texel = float(np.clip(2.0 * footprint_m, 0.005, 0.02))
    n = 1 << int(math.ceil(math.log2(5.12 / texel - 1e-9)))
    return texel, n
