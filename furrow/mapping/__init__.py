"""Terrain map layers and exports: PLY point cloud, GeoJSON, report page (and, in
:mod:`furrow.mapping.plots`, the figures; import it explicitly, it pulls in matplotlib)."""

from furrow.mapping.export import PLY_NAME, TerrainMapFiles, resolve_origin, write_terrain_map
from furrow.mapping.geojson import (
    LOCAL_GEOJSON_NAME,
    WGS84_GEOJSON_NAME,
    GeoJsonMap,
    patch_corners,
    terrain_geojson,
    write_geojson,
)
from furrow.mapping.layers import (
    PATCH_COLUMNS,
    GroundPoints,
    MapLayers,
    encode_labels,
    ground_points_from_layers,
    label_runs,
    run_vertices,
    validate_patches,
)
from furrow.mapping.ply import (
    PlyMap,
    majority_label,
    read_ply,
    sidecar_path,
    voxel_downsample,
    write_ply,
)
from furrow.mapping.report import overview_rows, render_report, write_report

__all__ = [
    "LOCAL_GEOJSON_NAME",
    "PATCH_COLUMNS",
    "PLY_NAME",
    "WGS84_GEOJSON_NAME",
    "GeoJsonMap",
    "GroundPoints",
    "MapLayers",
    "PlyMap",
    "TerrainMapFiles",
    "encode_labels",
    "ground_points_from_layers",
    "label_runs",
    "majority_label",
    "overview_rows",
    "patch_corners",
    "read_ply",
    "render_report",
    "resolve_origin",
    "run_vertices",
    "sidecar_path",
    "terrain_geojson",
    "validate_patches",
    "voxel_downsample",
    "write_geojson",
    "write_ply",
    "write_report",
    "write_terrain_map",
]
