"""The terrain map as GeoJSON (RFC 7946): the path in label segments and the patch footprints.

With a geodetic origin (the run's GNSS origin, or ``map.geodetic_origin_lla``) the local world
frame is converted to WGS84 through ENU -> ECEF -> geodetic (:mod:`furrow.io.geodesy`) and
positions are ``[lon, lat]`` in degrees with 8 decimals (about 1 mm). Without one the same
features are written in local metres (4 decimals) to ``terrain_map_local_enu.geojson`` with a
warning and a ``crs_note`` member: RFC 7946 readers will take those numbers for degrees.

Features (one ``FeatureCollection``):

* ``feature_type = "path_segment"`` (id ``segment-<i>``): a LineString per run of
  consecutive keyframes with the same label; segments meet at the midpoint between the last
  keyframe of one label and the first of the next. Properties: ``segment_index, label,
  n_keyframes, t_start_ns, t_end_ns, duration_s, length_m, slip_mean, slip_std_mean, f_r_mean,
  az_rms_m_s2_mean, score_<class>_mean`` (null where unknown).
* ``feature_type = "patch"`` (id ``patch-<patch_id>``): one Polygon per patch (closed ring,
  exterior counter-clockwise) with every column of the patch table as properties; a time
  window (``patch_kind = "time"``: the vehicle stood or turned on the spot, so it covered no
  footprint) is a Point at its centre instead.

Altitude is not written (positions are 2-D); the antimeridian is not handled.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.errors import DataError
from furrow.io.atomic import atomic_write_text
from furrow.io.geodesy import enu_to_lla
from furrow.mapping.layers import (
    UNLABELLED,
    MapLayers,
    label_runs,
    run_vertices,
    validate_patches,
)

__all__ = [
    "GeoJsonMap",
    "LOCAL_GEOJSON_NAME",
    "WGS84_GEOJSON_NAME",
    "patch_corners",
    "terrain_geojson",
    "write_geojson",
]

log = logging.getLogger(__name__)

WGS84_GEOJSON_NAME = "terrain_map.geojson"
LOCAL_GEOJSON_NAME = "terrain_map_local_enu.geojson"
LONLAT_DECIMALS = 8
LOCAL_DECIMALS = 4


def patch_corners(patches: pd.DataFrame, length_m: float = 0.7, width_m: float = 0.7) -> np.ndarray:
    """(P, 4, 2) footprint corners (x, y) in the world frame, counter-clockwise, from each
    patch's centre and ``yaw_rad`` (from x, counter-clockwise), and its ``length_m`` (along)
    and ``width_m`` (across) columns, or the given size where the table has none (m)."""
    validate_patches(patches)
    n = len(patches)
    cx = patches["centre_x_m"].to_numpy(np.float64)
    cy = patches["centre_y_m"].to_numpy(np.float64)
    h = patches["yaw_rad"].to_numpy(np.float64)

    def size(col: str, default: float) -> np.ndarray:
        if col in patches.columns:
            return patches[col].to_numpy(np.float64)
        return np.full(n, float(default))

    half_l, half_w = 0.5 * size("length_m", length_m), 0.5 * size("width_m", width_m)
    # body-frame corners, counter-clockwise: front-right, front-left, rear-left, rear-right
    u = np.array([1.0, 1.0, -1.0, -1.0])[None, :] * half_l[:, None]
    v = np.array([-1.0, 1.0, 1.0, -1.0])[None, :] * half_w[:, None]
    c, s = np.cos(h)[:, None], np.sin(h)[:, None]
    return np.stack([cx[:, None] + c * u - s * v, cy[:, None] + s * u + c * v], axis=-1)


def _json_value(v: Any) -> Any:
    """A JSON-safe Python value: numpy scalars unwrapped, NaN/inf -> None."""
    if v is None or v is pd.NA or v is pd.NaT:
        return None
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, bool | int | str):
        return v
    if isinstance(v, pd.Timestamp):
        return v.isoformat()
    return str(v)


def _nanmean(a: np.ndarray | None, sl: slice) -> float | None:
    if a is None:
        return None
    seg = a[sl]
    seg = seg[np.isfinite(seg)]
    return float(seg.mean()) if seg.size else None


def _signed_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


class _Projector:
    """Local world frame (m) -> output positions: [lon, lat] deg, or local metres."""

    def __init__(self, origin_lla: Sequence[float] | None, yaw_deg: float) -> None:
        self.origin = None if origin_lla is None else np.asarray(origin_lla, dtype=np.float64)
        if self.origin is not None and (
            self.origin.shape != (3,)
            or not np.isfinite(self.origin).all()
            or abs(self.origin[0]) > 90
            or abs(self.origin[1]) > 180
        ):
            raise DataError(
                f"geodetic origin must be (lat_deg, lon_deg, alt_m) with |lat| <= 90 and "
                f"|lon| <= 180, got {origin_lla}; check map.geodetic_origin_lla"
            )
        y = math.radians(yaw_deg)
        self.R = np.array([[math.cos(y), -math.sin(y)], [math.sin(y), math.cos(y)]])

    @property
    def wgs84(self) -> bool:
        return self.origin is not None

    def __call__(self, xyz: np.ndarray) -> np.ndarray:
        xyz = np.atleast_2d(np.asarray(xyz, dtype=np.float64))
        if xyz.shape[1] == 2:
            xyz = np.column_stack([xyz, np.zeros(len(xyz))])
        enu = np.column_stack([xyz[:, :2] @ self.R.T, xyz[:, 2]])
        if self.origin is None:
            return np.round(enu[:, :2], LOCAL_DECIMALS)
        lla = enu_to_lla(enu, self.origin)
        return np.round(lla[:, [1, 0]], LONLAT_DECIMALS)


def _path_features(layers: MapLayers, project: _Projector) -> list[dict[str, Any]]:
    labels = layers.label if layers.label is not None else np.full(len(layers), UNLABELLED, object)
    xyz = layers.position_xyz_m
    features = []
    for i, (a, b) in enumerate(label_runs(labels)):
        verts = run_vertices(xyz, a, b)
        coords = project(verts)
        if len(verts) >= 2:
            geometry = {"type": "LineString", "coordinates": coords.tolist()}
        else:
            geometry = {"type": "Point", "coordinates": coords[0].tolist()}
        sl = slice(a, b)
        lab = labels[a]
        props: dict[str, Any] = {
            "feature_type": "path_segment",
            "segment_index": i,
            "label": None if lab == UNLABELLED else str(lab),
            "n_keyframes": b - a,
            "t_start_ns": int(layers.t_ns[a]),
            "t_end_ns": int(layers.t_ns[b - 1]),
            "duration_s": float(layers.t_ns[b - 1] - layers.t_ns[a]) * 1e-9,
            "length_m": float(np.linalg.norm(np.diff(verts, axis=0), axis=1).sum()),
            "slip_mean": _nanmean(layers.slip, sl),
            "slip_std_mean": _nanmean(layers.slip_std, sl),
            "f_r_mean": _nanmean(layers.f_r, sl),
            "az_rms_m_s2_mean": _nanmean(layers.az_rms_m_s2, sl),
        }
        if layers.scores is not None:
            for j, c in enumerate(layers.class_names):
                props[f"score_{c}_mean"] = _nanmean(layers.scores[:, j], sl)
        features.append(
            {"type": "Feature", "id": f"segment-{i}", "geometry": geometry, "properties": props}
        )
    return features


def _patch_features(
    patches: pd.DataFrame, project: _Projector, size_m: tuple[float, float]
) -> list[dict[str, Any]]:
    corners = patch_corners(patches, *size_m)  # (P, 4, 2)
    z = (
        patches["centre_z_m"].to_numpy(np.float64)
        if "centre_z_m" in patches.columns
        else np.zeros(len(patches))
    )
    z = np.nan_to_num(z)
    n = len(patches)
    xyz = np.concatenate([corners, np.repeat(z[:, None, None], 4, axis=1)], axis=2)
    flat = project(xyz.reshape(-1, 3)).reshape(n, 4, 2)
    rings = np.concatenate([flat, flat[:, :1]], axis=1)  # closed: first == last
    columns = list(patches.columns)
    records = patches.itertuples(index=False, name=None)
    if "patch_kind" in patches.columns:
        is_window = (patches["patch_kind"] == "time").to_numpy()
        centre = np.column_stack(
            [
                patches["centre_x_m"].to_numpy(np.float64),
                patches["centre_y_m"].to_numpy(np.float64),
                z,
            ]
        )
        point = project(centre)
    else:
        is_window = np.zeros(n, dtype=bool)
    features = []
    for k, (ring, row) in enumerate(zip(rings, records, strict=True)):
        if _signed_area(ring) < 0:  # keep the exterior counter-clockwise after projection
            ring = ring[::-1]
        props = {"feature_type": "patch"}
        props.update({c: _json_value(v) for c, v in zip(columns, row, strict=True)})
        geometry = (
            {"type": "Point", "coordinates": point[k].tolist()}
            if is_window[k]
            else {"type": "Polygon", "coordinates": [ring.tolist()]}
        )
        features.append(
            {
                "type": "Feature",
                "id": f"patch-{props['patch_id']}",
                "geometry": geometry,
                "properties": props,
            }
        )
    return features


def _bbox(features: list[dict[str, Any]]) -> list[float] | None:
    pts = []
    for f in features:
        g = f["geometry"]
        c = np.asarray(g["coordinates"][0] if g["type"] == "Polygon" else g["coordinates"])
        pts.append(c.reshape(-1, 2))
    if not pts:
        return None
    allp = np.concatenate(pts)
    return [*allp.min(axis=0).tolist(), *allp.max(axis=0).tolist()]


def terrain_geojson(
    layers: MapLayers,
    patches: pd.DataFrame | None = None,
    origin_lla: Sequence[float] | None = None,
    *,
    local_yaw_deg: float = 0.0,
    patch_size_m: tuple[float, float] = (0.7, 0.7),
    extra_features: Sequence[dict[str, Any]] = (),
) -> dict[str, Any]:
    """The terrain map as a GeoJSON FeatureCollection (a dict ready for ``json.dumps``).

    Args:
        layers: the keyframe path and its layers (world frame, m).
        patches: the patch table (see :data:`furrow.mapping.layers.PATCH_COLUMNS`) or None.
        origin_lla: geodetic origin (lat_deg, lon_deg, alt_m) of the world frame; None writes
            local metres.
        local_yaw_deg: angle from East to the world x axis, counter-clockwise (deg); 0 when
            the world frame is ENU (it is whenever the run has GNSS).
        patch_size_m: (length, width) of footprints whose table has no length_m / width_m.
        extra_features: GeoJSON features in the same coordinates, appended (the far-range
            class regions, :func:`furrow.mapping.farrange.far_range_features`).

    Raises:
        DataError: a bad origin or patch table.
    """
    project = _Projector(origin_lla, local_yaw_deg)
    features = _path_features(layers, project)
    if patches is not None and len(patches):
        features += _patch_features(patches, project, patch_size_m)
    features += list(extra_features)
    info: dict[str, Any] = {
        "class_names": list(layers.class_names),
        "geodetic_origin_lla": None if origin_lla is None else [float(v) for v in origin_lla],
        "local_yaw_deg": float(local_yaw_deg),
        "coordinates": "WGS84 [lon, lat] degrees" if project.wgs84 else "local ENU [x, y] metres",
    }
    doc: dict[str, Any] = {"type": "FeatureCollection", "name": "furrow terrain map"}
    if not project.wgs84:
        doc["crs_note"] = (
            "NOT WGS84: coordinates are local ENU metres (x east, y north) about the run's "
            "start; give map.geodetic_origin_lla (or a run with GNSS) for a geographic map"
        )
    bbox = _bbox(features)
    if bbox is not None:
        doc["bbox"] = bbox
    doc["furrow"] = info
    doc["features"] = features
    return doc


@dataclass(frozen=True)
class GeoJsonMap:
    """A written GeoJSON map: its path, whether it is WGS84, and its feature counts."""

    path: Path
    wgs84: bool
    n_path_segments: int
    n_patches: int


def write_geojson(
    folder: str | Path,
    layers: MapLayers,
    patches: pd.DataFrame | None = None,
    origin_lla: Sequence[float] | None = None,
    *,
    local_yaw_deg: float = 0.0,
    patch_size_m: tuple[float, float] = (0.7, 0.7),
    extra_features: Sequence[dict[str, Any]] = (),
) -> GeoJsonMap:
    """Write :func:`terrain_geojson` atomically into ``folder`` as ``terrain_map.geojson``
    (WGS84) or, without an origin, ``terrain_map_local_enu.geojson`` with a logged warning.

    Raises:
        DataError: a bad origin or patch table.
        WriterError: the folder does not exist.
    """
    doc = terrain_geojson(
        layers,
        patches,
        origin_lla,
        local_yaw_deg=local_yaw_deg,
        patch_size_m=patch_size_m,
        extra_features=extra_features,
    )
    name = WGS84_GEOJSON_NAME if origin_lla is not None else LOCAL_GEOJSON_NAME
    path = Path(folder) / name
    if origin_lla is None:
        log.warning(
            "%s: no geodetic origin (no GNSS, no map.geodetic_origin_lla): the map is in local "
            "metres, not WGS84",
            path,
        )
    atomic_write_text(path, json.dumps(doc, allow_nan=False, separators=(",", ":")) + "\n")
    kinds = [f["properties"]["feature_type"] for f in doc["features"]]
    return GeoJsonMap(
        path=path,
        wgs84=origin_lla is not None,
        n_path_segments=kinds.count("path_segment"),
        n_patches=kinds.count("patch"),
    )
