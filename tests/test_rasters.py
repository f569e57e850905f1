"""GeoTIFF layers and GeoJSON class regions of the far-range map (furrow.mapping.farrange)."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import pytest
import rasterio
from pyproj import Transformer
from rasterio.features import rasterize

from furrow.farrange import FarRangeMap
from furrow.io.geodesy import enu_to_lla
from furrow.mapping.farrange import (
    CLASS_NODATA,
    far_range_features,
    utm_epsg,
    write_far_range_rasters,
)

ORIGIN = (41.1, 16.9, 120.0)


def _map(cell_m: float = 0.5) -> FarRangeMap:
    """40 x 24 cells from (-5, -3): class a on ix 5-19, b on 20-34 (iy 3-19), a hole of b
    in a, unseen elsewhere."""
    nx, ny = 40, 24
    lab = np.full((nx, ny), -1, np.int16)
    lab[5:20, 3:20] = 0
    lab[20:35, 3:20] = 1
    lab[10:13, 8:11] = 1
    conf = np.where(lab >= 0, 0.6 + 0.3 * (lab == 1), np.nan).astype(np.float32)
    seen = lab >= 0
    proba = np.zeros((nx, ny, 2), np.float32)
    rgb = np.zeros((nx, ny, 3), np.uint8)
    rgb[seen] = (90, 80, 70)
    dem = np.where(seen, 0.1, np.nan).astype(np.float32)
    return FarRangeMap(
        np.array([-5.0, -3.0]),
        cell_m,
        ["dirt_road", "gravel"],
        proba,
        lab,
        conf,
        seen.astype(np.int32),
        np.where(seen, 4.0, np.nan).astype(np.float32),
        np.zeros((nx, ny), bool),
        rgb,
        seen,
        dem,
    )


def _patches() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "predicted_label": ["dirt_road", "gravel", "gravel"],
            "slip_mean": [0.02, 0.05, 0.07],
            "fr": [0.08, 0.12, 0.14],
        }
    )


def test_utm_zone_of_an_origin():
    assert utm_epsg(41.1, 16.9) == 32633
    assert utm_epsg(-33.9, 18.4) == 32734
    assert utm_epsg(51.5, -0.1) == 32630


def test_georeferenced_layers_read_back_in_utm(tmp_path):
    fm = _map()
    out = write_far_range_rasters(tmp_path, fm, origin_lla=ORIGIN, patches=_patches())
    assert out.crs == "EPSG:32633" and not out.notes
    assert set(out.paths) == {"class", "confidence", "rgb", "dem", "slip", "fr"}
    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32633", always_xy=True)
    # interior cell centres (away from class edges): ENU -> LLA -> UTM -> pixel
    pts = np.array([[0.0, 2.0], [-1.5, 6.0], [7.0, 3.0], [11.0, 5.0], [0.5, 1.5]])
    ix, iy, _ = fm.cell_of(pts)
    lla = enu_to_lla(np.column_stack([pts, np.zeros(len(pts))]), np.asarray(ORIGIN))
    e, n = to_utm.transform(lla[:, 1], lla[:, 0])
    with rasterio.open(out.paths["class"]) as src:
        assert src.crs.to_epsg() == 32633
        assert src.transform.a == pytest.approx(0.5) and src.transform.e == pytest.approx(-0.5)
        assert src.nodata == CLASS_NODATA
        assert src.tags()["class_1"] == "gravel" and src.tags()["units"] == "class index"
        assert src.colormap(1)[0][:3] == (31, 119, 180)
        cls = src.read(1)
        rows, cols = rasterio.transform.rowcol(src.transform, e, n)
        assert list(cls[rows, cols]) == list(fm.label[ix, iy])
        # unseen corner of the grid is nodata
        assert cls[0, 0] == CLASS_NODATA
    with rasterio.open(out.paths["confidence"]) as src:
        c = src.read(1)
        assert np.isnan(src.nodata) and src.dtypes[0] == "float32"
        assert np.allclose(c[rows, cols], fm.confidence[ix, iy])
        assert "probability" in src.tags()["units"] and src.descriptions[0]
    with rasterio.open(out.paths["slip"]) as src:
        s = src.read(1)
        expect = np.where(fm.label[ix, iy] == 0, 0.02, 0.06)
        assert np.allclose(s[rows, cols], expect)
    with rasterio.open(out.paths["fr"]) as src:
        assert np.allclose(src.read(1)[rows, cols], np.where(fm.label[ix, iy] == 0, 0.08, 0.13))
    with rasterio.open(out.paths["rgb"]) as src:
        assert src.count == 4
        a = src.read(4)
        assert set(np.unique(a)) == {0, 255} and list(src.read(1)[rows, cols]) == [90] * 5
    with rasterio.open(out.paths["dem"]) as src:
        d = src.read(1)
        assert np.allclose(d[rows, cols], 0.1) and np.isnan(d[0, 0])
        assert src.tags()["units"].startswith("m")


def test_local_layers_are_the_grid_itself(tmp_path):
    fm = _map()
    out = write_far_range_rasters(tmp_path, fm)
    assert out.crs is None and any("local metres" in n for n in out.notes)
    assert "slip" not in out.paths
    with rasterio.open(out.paths["class"]) as src:
        assert src.crs is None
        assert src.transform.c == pytest.approx(-5.25)  # west edge of cell 0
        assert src.transform.f == pytest.approx(-3.0 + 23.5 * 0.5)  # north edge of the top row
        cls = src.read(1)
    expect = np.where(fm.label >= 0, fm.label, CLASS_NODATA).T[::-1]  # rows: north first
    assert np.array_equal(cls, expect)


@pytest.mark.parametrize("origin", [None, ORIGIN])
def test_geojson_regions_cover_the_class_cells(origin, tmp_path):
    fm = _map()
    feats = far_range_features(fm, origin)
    assert {f["properties"]["label"] for f in feats} == {"dirt_road", "gravel"}
    # 3 regions: dirt_road (with a hole), gravel, and the gravel island in the hole
    assert len(feats) == 3
    for f in feats:
        p = f["properties"]
        assert p["feature_type"] == "far_range_region"
        assert p["area_m2"] == pytest.approx(p["n_cells"] * 0.25)
    # the regions count the class raster's pixels (on the UTM grid: resampled cells)
    out = write_far_range_rasters(tmp_path, fm, origin_lla=origin)
    with rasterio.open(out.paths["class"]) as src:
        cls, transform, shape = src.read(1), src.transform, src.shape
    n_cells = {k: int((cls == k).sum()) for k in (0, 1)}
    if origin is None:
        assert n_cells == {k: int((fm.label == k).sum()) for k in (0, 1)}
    for k in (0, 1):
        got = sum(f["properties"]["n_cells"] for f in feats if f["properties"]["class_index"] == k)
        assert got == n_cells[k]
    island = min(feats, key=lambda f: f["properties"]["n_cells"])
    assert island["properties"]["confidence_mean"] == pytest.approx(0.9)
    if origin is None:
        # rasterised back on the local grid, the polygons are the class cells exactly
        back = rasterize(
            [(f["geometry"], f["properties"]["class_index"] + 1) for f in feats],
            out_shape=shape,
            transform=transform,
            fill=0,
        )
        assert np.array_equal(back, np.where(cls == CLASS_NODATA, 0, cls.astype(int) + 1))
    else:
        lon, lat = np.array(feats[0]["geometry"]["coordinates"][0]).T
        assert np.all(np.abs(lon - ORIGIN[1]) < 1e-3) and np.all(np.abs(lat - ORIGIN[0]) < 1e-3)
        ring = np.array(feats[0]["geometry"]["coordinates"][0])
        x, y = ring[:, 0], ring[:, 1]
        assert np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0  # exterior counter-clockwise


def test_plot_of_the_far_range_map():
    from furrow.mapping.plots import plot_far_range_map

    fig = plot_far_range_map(_map(), np.array([[-4.0, -2.0], [10.0, 6.0]]))
    assert fig.axes[0].get_title() == "Far-range terrain map"


@pytest.mark.parametrize("origin", [None, ORIGIN])
def test_layers_are_written_without_a_gdal_complaint(origin, tmp_path, caplog):
    """GDAL's errors and warnings reach rasterio's loggers ("GDAL signalled an error: ..."):
    none while writing; the class raster's colour table reads back as its palette."""
    from PIL import Image

    fm = _map()
    with caplog.at_level(logging.DEBUG, logger="rasterio"):
        out = write_far_range_rasters(tmp_path, fm, origin_lla=origin, patches=_patches())
    said = [r.getMessage() for r in caplog.records if r.name.startswith("rasterio")]
    assert not [m for m in said if "GDAL signalled" in m or "error" in m.lower()], said
    with rasterio.open(out.paths["class"]) as src:
        assert src.colorinterp[0] == rasterio.enums.ColorInterp.palette
        cmap = src.colormap(1)
        assert cmap[0] == (31, 119, 180, 255) and cmap[1] == (255, 127, 14, 255)
        assert cmap[CLASS_NODATA] == (0, 0, 0, 0)
    with Image.open(out.paths["class"]) as im:
        assert im.tag_v2[262] == 3  # TIFF PhotometricInterpretation: palette colour
