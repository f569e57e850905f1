"""The far-range map as GeoTIFF raster layers a farm GIS opens, and its class regions as GeoJSON.

Layers (:data:`LAYERS`), one file each, every one with its units, nodata and meaning in its
tags and band description:

* ``map_class.tif``: uint8 class index, nodata 255, class names in the tags
  (``class_<i>``, ``class_names``) and a colour table (tab10 by class index, as the plots);
* ``map_confidence.tif``: float32 maximum posterior probability 0-1, nodata NaN;
* ``map_rgb.tif``: RGBA uint8 orthophoto, alpha 0 where unseen;
* ``map_dem.tif``: float32 ground height (m, the run's world z), nodata NaN, stereo cells only;
* ``map_slip.tif`` / ``map_fr.tif``: float32 trafficability, the cell's class's mean travel
  reduction (fraction) and motion resistance coefficient over the run's patches of that class
  (NaN where the class was never felt); written only with a patch table.

CRS: with a geodetic origin (the run's GNSS origin, else ``map.geodetic_origin_lla`` with
``map.local_yaw_deg``, :func:`furrow.mapping.export.resolve_origin`) the layers are on a
north-up grid in the origin's UTM zone (WGS84 / UTM, EPSG 326zz north, 327zz south; zone
from the longitude, without the Norway/Svalbard exceptions) with the map's cell size: each
output pixel centre goes UTM -> WGS84 -> local ENU -> world frame and takes the nearest map
cell's value (nearest for every layer: classes stay classes, and the DEM keeps its stereo-only
support). Without one the grid is the world frame itself in local metres (x east, y north,
no CRS) and a note says so.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.errors import DataError, WriterError
from furrow.farrange import FarRangeMap
from furrow.io.atomic import atomic_path
from furrow.io.geodesy import enu_to_lla, lla_to_enu

__all__ = [
    "LAYERS",
    "RasterFiles",
    "RasterGrid",
    "class_tables",
    "far_range_features",
    "raster_grid",
    "utm_epsg",
    "write_far_range_rasters",
]

log = logging.getLogger(__name__)

LAYERS = ("class", "confidence", "rgb", "dem", "slip", "fr")
"""Layer names; the file of layer L is ``map_L.tif``."""
CLASS_NODATA = 255
TAB10 = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
"""matplotlib's tab10 as uint8 RGB: the class colours of ``plots.class_style``."""
LONLAT_DECIMALS = 8
LOCAL_DECIMALS = 4


def utm_epsg(lat_deg: float, lon_deg: float) -> int:
    """EPSG code of the WGS84 / UTM zone holding (lat, lon): 326zz north, 327zz south, zone
    floor((lon + 180) / 6) + 1 (1-60; no Norway/Svalbard exceptions)."""
    if not (abs(lat_deg) <= 90 and abs(lon_deg) <= 180):
        raise DataError(f"geodetic origin ({lat_deg}, {lon_deg}) is not a latitude/longitude")
    zone = int(math.floor((lon_deg + 180.0) / 6.0)) % 60 + 1
    return (32600 if lat_deg >= 0 else 32700) + zone


@dataclass(frozen=True)
class RasterGrid:
    """The output grid: ``shape`` (rows, cols), the rasterio ``transform`` (pixel -> CRS
    coordinates, north up), ``crs`` ("EPSG:326zz" or None for local metres) and, per output
    pixel, the map cell it shows (``src_ix``, ``src_iy``; ``valid`` False outside the map)."""

    shape: tuple[int, int]
    transform: Any
    crs: str | None
    src_ix: np.ndarray
    src_iy: np.ndarray
    valid: np.ndarray
    origin_lla: tuple[float, float, float] | None = None
    local_yaw_deg: float = 0.0

    def sample(self, grid: np.ndarray, fill: Any) -> np.ndarray:
        """(rows, cols[, ...]) values of a map grid [ix, iy, ...] on the output pixels."""
        out = np.full(self.shape + grid.shape[2:], fill, dtype=grid.dtype)
        out[self.valid] = grid[self.src_ix[self.valid], self.src_iy[self.valid]]
        return out


def _yaw_matrix(yaw_deg: float) -> np.ndarray:
    y = math.radians(yaw_deg)
    return np.array([[math.cos(y), -math.sin(y)], [math.sin(y), math.cos(y)]])


def raster_grid(
    fmap: FarRangeMap,
    origin_lla: Sequence[float] | None = None,
    local_yaw_deg: float = 0.0,
) -> RasterGrid:
    """The north-up output grid of ``fmap``: local world metres without ``origin_lla``, else
    the origin's UTM zone (module docstring), with the map's cell size."""
    from rasterio.transform import from_origin

    nx, ny = fmap.shape
    c = fmap.cell_m
    ox, oy = fmap.origin_xy_m
    if origin_lla is None:
        transform = from_origin(ox - c / 2, oy + (ny - 0.5) * c, c, c)
        cols, rows = np.meshgrid(np.arange(nx), np.arange(ny))
        return RasterGrid(
            (ny, nx), transform, None, cols, ny - 1 - rows, np.ones((ny, nx), bool), None, 0.0
        )
    from pyproj import Transformer

    origin = tuple(float(v) for v in origin_lla)
    epsg = utm_epsg(origin[0], origin[1])
    to_utm = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
    from_utm = Transformer.from_crs(f"EPSG:{epsg}", "EPSG:4326", always_xy=True)
    R = _yaw_matrix(local_yaw_deg)
    # the map's outline (cell edges) in UTM
    ex = ox + c * np.array([-0.5, nx - 0.5])
    ey = oy + c * np.array([-0.5, ny - 0.5])
    s = np.linspace(0, 1, 9)
    edge = np.concatenate(
        [
            np.column_stack([ex[0] + s * (ex[1] - ex[0]), np.full(s.size, ey[0])]),
            np.column_stack([ex[0] + s * (ex[1] - ex[0]), np.full(s.size, ey[1])]),
            np.column_stack([np.full(s.size, ex[0]), ey[0] + s * (ey[1] - ey[0])]),
            np.column_stack([np.full(s.size, ex[1]), ey[0] + s * (ey[1] - ey[0])]),
        ]
    )
    enu = np.column_stack([edge @ R.T, np.zeros(len(edge))])
    lla = enu_to_lla(enu, np.asarray(origin))
    E, N = to_utm.transform(lla[:, 1], lla[:, 0])
    e0, e1 = math.floor(np.min(E) / c) * c, math.ceil(np.max(E) / c) * c
    n0, n1 = math.floor(np.min(N) / c) * c, math.ceil(np.max(N) / c) * c
    cols, rows = int(round((e1 - e0) / c)), int(round((n1 - n0) / c))
    transform = from_origin(e0, n1, c, c)
    cc, rr = np.meshgrid(np.arange(cols), np.arange(rows))
    pe, pn = e0 + (cc.ravel() + 0.5) * c, n1 - (rr.ravel() + 0.5) * c
    lon, lat = from_utm.transform(pe, pn)
    enu = lla_to_enu(np.column_stack([lat, lon, np.full(lat.size, origin[2])]), np.asarray(origin))
    world = enu[:, :2] @ R  # R^T applied row-wise: ENU -> world
    ix, iy, ok = fmap.cell_of(world)
    return RasterGrid(
        (rows, cols),
        transform,
        f"EPSG:{epsg}",
        np.where(ok, ix, 0).reshape(rows, cols),
        np.where(ok, iy, 0).reshape(rows, cols),
        ok.reshape(rows, cols),
        origin,
        float(local_yaw_deg),
    )


def class_tables(
    patches: pd.DataFrame, class_names: Sequence[str], column: str | None = None
) -> dict[str, np.ndarray]:
    """Per class (in ``class_names`` order): mean ``slip_mean`` (travel reduction, fraction)
    and ``fr`` (motion resistance coefficient) over the patches labelled with it in
    ``column`` (default ``predicted_label``, else ``label``); NaN for a class never felt."""
    if column is None:
        column = "predicted_label" if "predicted_label" in patches.columns else "label"
    out = {}
    lab = (
        patches[column].fillna("").astype(str)
        if column in patches.columns
        else pd.Series([""] * len(patches))
    )
    for key, col in (("slip", "slip_mean"), ("fr", "fr")):
        vals = np.full(len(class_names), np.nan)
        if col in patches.columns:
            v = pd.to_numeric(patches[col], errors="coerce")
            for k, name in enumerate(class_names):
                s = v[(lab == name).to_numpy()]
                s = s[np.isfinite(s)]
                if len(s):
                    vals[k] = float(s.mean())
        out[key] = vals
    return out


@dataclass(frozen=True)
class RasterFiles:
    """What :func:`write_far_range_rasters` wrote: layer name -> path, the grid and notes."""

    paths: dict[str, Path]
    grid: RasterGrid
    notes: list[str] = field(default_factory=list)

    @property
    def crs(self) -> str | None:
        return self.grid.crs


def _write(
    path: Path,
    grid: RasterGrid,
    bands: np.ndarray,
    dtype: str,
    nodata: float | None,
    tags: Mapping[str, str],
    descriptions: Sequence[str],
    colormap: dict[int, tuple[int, int, int, int]] | None = None,
    photometric: str | None = None,
) -> Path:
    import rasterio

    bands = np.asarray(bands)
    if bands.ndim == 2:
        bands = bands[None]
    profile: dict[str, Any] = {
        "driver": "GTiff",
        "width": grid.shape[1],
        "height": grid.shape[0],
        "count": bands.shape[0],
        "dtype": dtype,
        "transform": grid.transform,
        "compress": "deflate",
    }
    if grid.crs is not None:
        profile["crs"] = grid.crs
    if nodata is not None:
        profile["nodata"] = nodata
    if photometric:
        profile["photometric"] = photometric
        if bands.shape[0] == 4:
            profile["alpha"] = "YES"  # GTiff creation option: band 4 is alpha
    try:
        with atomic_path(path) as tmp:
            with rasterio.open(tmp, "w", **profile) as dst:
                if colormap is not None:
                    # before the pixels: write_colormap also sets the band's palette
                    # interpretation, a TIFF tag that libtiff refuses to change once data is
                    # written ("Cannot modify tag PhotometricInterpretation while writing")
                    dst.write_colormap(1, colormap)
                dst.write(bands.astype(dtype))
                dst.update_tags(**tags)
                for i, d in enumerate(descriptions, start=1):
                    dst.set_band_description(i, d)
    except rasterio.errors.RasterioError as err:
        raise WriterError(f"{path}: cannot write the GeoTIFF ({err})") from err
    return path


def _class_layers(
    folder: Path, grid: RasterGrid, fmap: FarRangeMap, label: np.ndarray, common: dict
) -> dict[str, Path]:
    """``map_class.tif`` and ``map_confidence.tif`` of a classified map."""
    names = list(fmap.class_names)
    cls = np.where(label >= 0, label, CLASS_NODATA).astype(np.uint8)
    paths: dict[str, Path] = {}
    ctab = {k: (*TAB10[k % 10], 255) for k in range(len(names))}
    ctab[CLASS_NODATA] = (0, 0, 0, 0)
    paths["class"] = _write(
        folder / "map_class.tif",
        grid,
        cls,
        "uint8",
        CLASS_NODATA,
        {
            **common,
            "layer": "terrain class",
            "units": "class index",
            "nodata": str(CLASS_NODATA),
            "class_names": ",".join(names),
            **{f"class_{k}": n for k, n in enumerate(names)},
        },
        ["terrain class index (class_<i> tags name it; 255 = unseen)"],
        colormap=ctab,
    )
    conf = grid.sample(fmap.confidence.astype(np.float32), np.float32(np.nan))
    paths["confidence"] = _write(
        folder / "map_confidence.tif",
        grid,
        conf,
        "float32",
        float("nan"),
        {
            **common,
            "layer": "confidence",
            "units": "probability 0-1 (max posterior)",
            "nodata": "NaN",
        },
        ["maximum posterior class probability (0-1; NaN = unseen)"],
    )
    return paths


def write_far_range_rasters(
    folder: str | Path,
    fmap: FarRangeMap,
    *,
    origin_lla: Sequence[float] | None = None,
    local_yaw_deg: float = 0.0,
    patches: pd.DataFrame | None = None,
    column: str | None = None,
) -> RasterFiles:
    """Write the ``map_*.tif`` layers of ``fmap`` into ``folder`` (module docstring); the
    slip and f_r layers only with ``patches`` (their class means, :func:`class_tables`).

    Raises:
        WriterError: the folder does not exist or a file cannot be written.
    """
    folder = Path(folder)
    grid = raster_grid(fmap, origin_lla, local_yaw_deg)
    notes: list[str] = []
    if grid.crs is None:
        notes.append(
            "No geodetic origin: the map_*.tif layers are in local metres of the run's world "
            "frame (x east, y north) without a CRS; set map.geodetic_origin_lla to georeference."
        )
    common = {"crs_note": grid.crs or "local world metres, no CRS", "cell_m": f"{fmap.cell_m}"}
    names = list(fmap.class_names)
    label = grid.sample(fmap.label.astype(np.int16), -1)
    paths: dict[str, Path] = {}
    if fmap.classified:
        paths.update(_class_layers(folder, grid, fmap, label, common))
    else:
        notes.append("Far-range map without classes: only map_rgb.tif and map_dem.tif written.")
    rgb = grid.sample(fmap.rgb, np.uint8(0))
    alpha = np.where(grid.sample(fmap.rgb_valid, False), 255, 0).astype(np.uint8)
    paths["rgb"] = _write(
        folder / "map_rgb.tif",
        grid,
        np.concatenate([np.moveaxis(rgb, 2, 0), alpha[None]]),
        "uint8",
        None,
        {**common, "layer": "orthophoto", "units": "8-bit RGB", "nodata": "alpha 0"},
        ["red", "green", "blue", "alpha (0 = unseen)"],
        photometric="RGB",
    )
    dem = grid.sample(fmap.dem_m.astype(np.float32), np.float32(np.nan))
    paths["dem"] = _write(
        folder / "map_dem.tif",
        grid,
        dem,
        "float32",
        float("nan"),
        {
            **common,
            "layer": "ground height",
            "units": "m (world z of the run)",
            "nodata": "NaN",
            "source": "median of stereo ground point heights per cell",
        },
        ["ground height (m; NaN = no stereo point)"],
    )
    if patches is not None and len(patches) and fmap.classified:
        tab = class_tables(patches, names, column)
        for key, what, units in (
            ("slip", "travel reduction", "fraction (0.05 = 5 %)"),
            ("fr", "motion resistance coefficient", "dimensionless (f_r)"),
        ):
            values = np.where(label >= 0, tab[key][np.maximum(label, 0)], np.nan).astype(np.float32)
            paths[key] = _write(
                folder / f"map_{key}.tif",
                grid,
                values,
                "float32",
                float("nan"),
                {
                    **common,
                    "layer": what,
                    "units": units,
                    "nodata": "NaN",
                    "source": "mean over the run's patches of the cell's class",
                },
                [f"predicted {what} ({units}; NaN = unseen or class never felt)"],
            )
    elif fmap.classified:
        notes.append("No patch table: map_slip.tif and map_fr.tif were not written.")
    return RasterFiles(paths, grid, notes)


def _ring_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def far_range_features(
    fmap: FarRangeMap,
    origin_lla: Sequence[float] | None = None,
    local_yaw_deg: float = 0.0,
    grid: RasterGrid | None = None,
) -> list[dict[str, Any]]:
    """GeoJSON features (``feature_type = "far_range_region"``, id ``farrange-<k>``): one
    Polygon per 4-connected region of one class on the raster grid, with ``label``,
    ``class_index``, ``n_cells``, ``area_m2`` and ``confidence_mean``. Positions are
    [lon, lat] (WGS84, 8 decimals) with an origin, else local world metres (4 decimals), as
    :mod:`furrow.mapping.geojson` writes them, so its writer can append them."""
    from rasterio.features import shapes
    from scipy import ndimage

    if not fmap.classified:
        return []
    grid = grid or raster_grid(fmap, origin_lla, local_yaw_deg)
    label = grid.sample(fmap.label.astype(np.int16), -1)
    conf = grid.sample(fmap.confidence.astype(np.float32), np.float32(np.nan))
    comp = np.zeros(label.shape, np.int32)
    comp_class: list[int] = []
    for k in range(len(fmap.class_names)):
        lab_k, n = ndimage.label(label == k)  # 4-connected, as shapes(connectivity=4)
        comp[lab_k > 0] = lab_k[lab_k > 0] + len(comp_class)
        comp_class += [k] * n
    n_comp = len(comp_class)
    if n_comp == 0:
        return []
    counts = np.bincount(comp.ravel(), minlength=n_comp + 1)
    csum = np.bincount(comp.ravel(), np.nan_to_num(conf).ravel(), n_comp + 1)
    project = None
    if grid.crs is not None:
        from pyproj import Transformer

        project = Transformer.from_crs(grid.crs, "EPSG:4326", always_xy=True)
    out = []
    for geom, value in shapes(comp, mask=comp > 0, connectivity=4, transform=grid.transform):
        j = int(value)
        rings = []
        for r_i, ring in enumerate(geom["coordinates"]):
            ring = np.asarray(ring, float)
            area = _ring_area(ring)
            if (r_i == 0 and area < 0) or (r_i > 0 and area > 0):
                ring = ring[::-1]  # RFC 7946: exterior counter-clockwise, holes clockwise
            if project is not None:
                lon, lat = project.transform(ring[:, 0], ring[:, 1])
                ring = np.round(np.column_stack([lon, lat]), LONLAT_DECIMALS)
            else:
                ring = np.round(ring, LOCAL_DECIMALS)
            rings.append(ring.tolist())
        k = comp_class[j - 1]
        out.append(
            {
                "type": "Feature",
                "id": f"farrange-{len(out)}",
                "geometry": {"type": "Polygon", "coordinates": rings},
                "properties": {
                    "feature_type": "far_range_region",
                    "label": fmap.class_names[k],
                    "class_index": k,
                    "n_cells": int(counts[j]),
                    "area_m2": float(counts[j] * fmap.cell_m**2),
                    "confidence_mean": float(csum[j] / counts[j]),
                },
            }
        )
    return out
