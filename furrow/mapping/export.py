"""One call for the pipeline: write the terrain map files of a run into a folder."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.config import MapConfig
from furrow.mapping.geojson import GeoJsonMap, write_geojson
from furrow.mapping.layers import GroundPoints, MapLayers
from furrow.mapping.ply import PlyMap, write_ply

__all__ = ["PLY_NAME", "TerrainMapFiles", "resolve_origin", "write_terrain_map"]

log = logging.getLogger(__name__)

PLY_NAME = "terrain_map.ply"


def resolve_origin(
    run_origin_lla: Sequence[float] | None, config: MapConfig
) -> tuple[tuple[float, float, float] | None, float]:
    """The geodetic origin and local yaw (deg) of the world frame: the run's own GNSS origin
    (the world frame is then ENU, yaw 0) when it has one, else ``map.geodetic_origin_lla``
    with ``map.local_yaw_deg``, else (None, 0)."""
    if run_origin_lla is not None:
        origin = tuple(float(v) for v in run_origin_lla)
        if config.geodetic_origin_lla is not None and not np.allclose(
            origin, config.geodetic_origin_lla
        ):
            log.info(
                "map.geodetic_origin_lla %s ignored: the run's GNSS origin %s defines the frame",
                config.geodetic_origin_lla,
                origin,
            )
        return origin, 0.0  # type: ignore[return-value]
    if config.geodetic_origin_lla is not None:
        return tuple(config.geodetic_origin_lla), float(config.local_yaw_deg)
    return None, 0.0


@dataclass(frozen=True)
class TerrainMapFiles:
    """What :func:`write_terrain_map` wrote: the PLY (None without ground points), the
    GeoJSON, the origin used, and notes for the report (e.g. why the map is local)."""

    ply: PlyMap | None
    geojson: GeoJsonMap
    origin_lla: tuple[float, float, float] | None
    notes: list[str] = field(default_factory=list)
    rasters: Any = None  # furrow.mapping.farrange.RasterFiles of the far-range map, or None

    @property
    def paths(self) -> list[Path]:
        """Every file written."""
        out = [self.geojson.path]
        if self.ply is not None:
            out += [self.ply.path, self.ply.sidecar]
        if self.rasters is not None:
            out += list(self.rasters.paths.values())
        return out


def write_terrain_map(
    folder: str | Path,
    layers: MapLayers,
    *,
    patches: pd.DataFrame | None = None,
    points: GroundPoints | None = None,
    config: MapConfig | None = None,
    run_origin_lla: Sequence[float] | None = None,
    patch_size_m: tuple[float, float] = (0.7, 0.7),
    far_range: Any = None,
) -> TerrainMapFiles:
    """Write ``terrain_map.ply`` (+ ``terrain_map.meta.json``) from the ground points,
    voxel-downsampled at ``config.voxel_size_m`` with label votes, and ``terrain_map.geojson``
    (WGS84) or ``terrain_map_local_enu.geojson`` (no origin) from the path and the patches.

    Args:
        folder: an existing output folder (the pipeline's temporary one).
        layers: the keyframe path with labels and layers (world frame).
        patches: the patch table (:data:`furrow.mapping.layers.PATCH_COLUMNS`) or None.
        points: stitched ground points with their layer values
            (:func:`furrow.mapping.layers.ground_points_from_layers`), or None (no camera).
        config: the ``map`` section of the configuration (defaults when None).
        run_origin_lla: the run's GNSS origin (``run.gnss.origin_lla``) or None.
        patch_size_m: footprint (length, width) for patch tables without length_m / width_m
            (``(config.patches.length_m, config.patches.width_m)``).
        far_range: a :class:`furrow.farrange.FarRangeMap` or None: its ``map_*.tif`` layers
            (:func:`furrow.mapping.farrange.write_far_range_rasters`, with ``patches`` for the
            trafficability layers) and its class regions in the GeoJSON.

    Raises:
        DataError: inconsistent inputs (labels outside the class names, bad patch table).
        WriterError: a file cannot be written.
    """
    cfg = config or MapConfig()
    folder = Path(folder)
    notes: list[str] = []
    origin, yaw = resolve_origin(run_origin_lla, cfg)
    if origin is None:
        notes.append(
            "No geodetic origin (no GNSS, no map.geodetic_origin_lla): the GeoJSON is in local "
            "metres (terrain_map_local_enu.geojson), not WGS84."
        )
    rasters, regions = None, []
    if far_range is not None:
        from furrow.mapping.farrange import far_range_features, write_far_range_rasters

        rasters = write_far_range_rasters(
            folder, far_range, origin_lla=origin, local_yaw_deg=yaw, patches=patches
        )
        notes += rasters.notes
        regions = far_range_features(far_range, origin, yaw, rasters.grid)
    geo = write_geojson(
        folder,
        layers,
        patches,
        origin,
        local_yaw_deg=yaw,
        patch_size_m=patch_size_m,
        extra_features=regions,
    )
    ply = None
    if points is not None and len(points):
        ply = write_ply(
            folder / PLY_NAME, points, layers.class_names, voxel_size_m=cfg.voxel_size_m
        )
    else:
        notes.append("No stereo ground points: no terrain_map.ply was written.")
        log.warning("%s: no ground points, so no %s", folder, PLY_NAME)
    return TerrainMapFiles(ply=ply, geojson=geo, origin_lla=origin, notes=notes, rasters=rasters)
