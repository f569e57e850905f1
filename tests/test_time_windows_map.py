"""Time windows (``patch_kind = "time"``) on the map: GeoJSON Points, not footprints, and
points in the report's top view."""

from __future__ import annotations

import json

import numpy as np
from test_mapping import ORIGIN, make_layers, make_patches

from furrow.mapping.geojson import write_geojson
from furrow.mapping.plots import report_figures


def _with_windows(layers):
    patches = make_patches(layers)
    kind = np.full(len(patches), "travel", dtype=object)
    kind[[1, 2]] = "time"
    patches["patch_kind"] = kind
    return patches


def test_geojson_draws_time_windows_as_points(tmp_path):
    layers = make_layers()
    patches = _with_windows(layers)
    out = write_geojson(tmp_path, layers, patches, ORIGIN)
    feats = [f for f in json.loads(out.path.read_text())["features"]]
    rows = [f for f in feats if f["properties"]["feature_type"] == "patch"]
    assert len(rows) == len(patches)
    kinds = [f["geometry"]["type"] for f in rows]
    assert kinds[1] == kinds[2] == "Point" and kinds.count("Point") == 2
    assert set(kinds) == {"Point", "Polygon"}
    poly = np.array(rows[0]["geometry"]["coordinates"][0])
    assert poly.shape == (5, 2)
    lon, lat = rows[1]["geometry"]["coordinates"]
    assert abs(lat - ORIGIN[0]) < 0.01 and abs(lon - ORIGIN[1]) < 0.01
    assert rows[1]["properties"]["patch_kind"] == "time"


def test_report_top_view_takes_the_windows():
    layers = make_layers()
    plain = report_figures(layers, patches=make_patches(layers))
    marked = report_figures(layers, patches=_with_windows(layers))
    key = next(k for k in plain if k.startswith("Terrain map"))
    assert marked[key] != plain[key]  # the windows are drawn
