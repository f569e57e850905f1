"""`furrow run` on the real KITTI excerpt (stereo only, no wheels, no IMU, no labels): the
VO-only graph, the stitched road points and every output that needs only stereo and poses,
with the ones that need wheels or an IMU left out with a note."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from furrow.config import FurrowConfig
from furrow.features.dem import dem_agreement, ground_dem
from furrow.jobs.run import run_pipeline

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def kitti_run(data_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("kitti") / "out"
    return run_pipeline(data_root / "kitti_stereo_seq1", out, FurrowConfig())


def test_kitti_run_writes_the_outputs_with_notes(kitti_run):
    out = kitti_run.out_dir
    for name in (
        "trajectory_tum.txt",
        "vo_tum.txt",
        "states.csv",
        "patches.csv",
        "terrain_map.ply",
        "metrics.json",
        "report.html",
        "config.yaml",
    ):
        assert (out / name).is_file(), name
    assert not (out / "wheel_tum.txt").exists()
    m = json.loads((out / "metrics.json").read_text())
    notes = " ".join(m["notes"])
    assert "no wheel encoders or wheel odometry" in notes and "no IMU" in notes
    assert "kitti input" in notes  # the KITTI rig's camera mounting
    assert {"wheel encoders", "IMU"} <= set(m["sensors"]["missing"])
    key = m["key_figures"]
    assert not any(k.startswith("travel_reduction") for k in key)
    assert key["keyframes"] == 51 and 59.0 < key["distance_m"] < 61.0
    # the VO-only ATE against KITTI's poses: a few cm over 60 m (0.034 m when written)
    assert key["ate_fused_m"] < 0.1, key
    # uncalibrated: the VO estimated the rig's disparity offset itself (0.19 px on KITTI)
    assert m["vo"]["disparity_offset"] == "estimated on this run"
    assert 0.1 < m["vo"]["disparity_offset_px"] < 0.3
    head = (out / "report.html").read_text().split("<h2", 2)[:2]
    assert "nan" not in " ".join(head).lower()
    assert "Slip scale calibrated" not in (out / "report.html").read_text()
    states = pd.read_csv(out / "states.csv")
    assert len(states) == 51 and states["slip"].isna().all()
    assert np.all(np.abs(states["speed_m_s"] - 11.97) < 0.5)  # 1.2 m per 0.1 s frame
    patches = pd.read_csv(out / "patches.csv")
    assert "slip_mean" not in patches.columns
    # the road ahead is seen from 6 m: every patch after the first few has colour features
    assert patches["valid_colour"].iloc[10:].all()


def test_kitti_ground_points_are_the_road_and_their_dem_agrees(kitti_run):
    import open3d as o3d

    ply = o3d.t.io.read_point_cloud(str(kitti_run.out_dir / "terrain_map.ply"))
    xyz = ply.point.positions.numpy().astype(np.float64)
    assert len(xyz) > 50_000
    traj = np.loadtxt(kitti_run.out_dir / "trajectory_tum.txt")
    # the road: within a few metres of the path sideways, near the path's height
    side = np.interp(xyz[:, 0], traj[:, 1], traj[:, 2])
    height = np.interp(xyz[:, 0], traj[:, 1], traj[:, 3])
    assert np.percentile(np.abs(xyz[:, 1] - side), 95) < 8.0
    assert np.percentile(np.abs(xyz[:, 2] - height), 95) < 0.5
    cell = FurrowConfig().map.cell_m
    agree = dem_agreement(xyz, cell)
    assert agree["median_abs_dev_m"] <= 0.05, agree
    assert agree["cells"] > 1000


def test_ground_dem_is_the_median_per_cell():
    xyz = np.array(
        [[0.1, 0.1, 1.0], [0.2, 0.1, 3.0], [0.1, 0.2, 2.0], [0.3, 0.1, 5.0], [-0.1, 0.1, 7.0]]
    )
    dem = ground_dem(xyz, 0.25)
    cells = {tuple(ij): (z, c) for ij, z, c in zip(dem.ij, dem.z_m, dem.count, strict=True)}
    assert cells == {(0, 0): (2.0, 3), (1, 0): (5.0, 1), (-1, 0): (7.0, 1)}
    agree = dem_agreement(xyz, 0.25, min_points=3)
    assert agree["median_abs_dev_m"] == 1.0 and agree["points"] == 3 and agree["cells"] == 1


def test_kitti_run_writes_the_dem_and_rgb_rasters_that_agree_with_the_points(kitti_run):
    """Stereo only, no labels: the far-range map has appearance and height but no classes, so
    map_rgb.tif and map_dem.tif are written (local metres, no CRS: KITTI has no GNSS) and the
    class layers are not; the DEM raster agrees with the stitched points (median <= 5 cm)."""
    import rasterio

    from furrow.mapping.ply import read_ply

    out = kitti_run.out_dir
    assert (out / "map_rgb.tif").is_file() and (out / "map_dem.tif").is_file()
    assert not (out / "map_class.tif").exists()
    m = json.loads((out / "metrics.json").read_text())
    assert m["far_range"]["written"] and not m["far_range"]["classified"]
    assert m["far_range"]["area_ratio"] > 20
    pts, _ = read_ply(out / "terrain_map.ply")
    with rasterio.open(out / "map_dem.tif") as dem:
        assert dem.crs is None and dem.res == (0.25, 0.25)
        assert np.isnan(dem.nodata) and dem.tags()["units"].startswith("m")
        z = dem.read(1)
        rows, cols = rasterio.transform.rowcol(dem.transform, pts.xyz_m[:, 0], pts.xyz_m[:, 1])
    rows, cols = np.asarray(rows), np.asarray(cols)
    inside = (rows >= 0) & (rows < z.shape[0]) & (cols >= 0) & (cols < z.shape[1])
    dz = z[rows[inside], cols[inside]] - pts.xyz_m[inside, 2]
    dz = dz[np.isfinite(dz)]
    assert dz.size > 0.5 * len(pts.xyz_m)
    assert np.median(np.abs(dz)) <= 0.05  # 0.013 m when written
    with rasterio.open(out / "map_rgb.tif") as rgb:
        assert rgb.count == 4 and rgb.dtypes[0] == "uint8"
        alpha = rgb.read(4)
    assert (alpha == 255).sum() * 0.25**2 > 20 * m["far_range"]["path_strip_area_m2"] * 0.5


def test_furrow_map_remakes_the_far_range_layers_of_an_output_folder(kitti_run, tmp_path):
    """``furrow map OUT_DIR`` on a copy of the KITTI output: the layers again, metrics.json's
    far_range rewritten, every other file untouched."""
    import shutil
    import subprocess
    import sys

    out = tmp_path / "copy"
    shutil.copytree(kitti_run.out_dir, out)
    for name in ("map_rgb.tif", "map_dem.tif"):
        (out / name).unlink()
    before = (out / "states.csv").read_bytes()
    proc = subprocess.run(
        [sys.executable, "-m", "furrow.cli", "map", str(out)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "far-range map:" in proc.stdout and "x the path strip" in proc.stdout
    assert (out / "map_rgb.tif").is_file() and (out / "map_dem.tif").is_file()
    m = json.loads((out / "metrics.json").read_text())
    assert m["far_range"]["rasters"] == ["map_dem.tif", "map_rgb.tif"]
    assert (out / "states.csv").read_bytes() == before
