"""`furrow run` end to end through the CLI: values against the simulator's ground truth, the
terrain map files read back, the real Husky bag, and a run killed half-way.

The simulated data is the test-sized demo (tests/simruns.py): a colour+proprio model trained on
four short single-terrain runs, and a short version of the mixed route (dirt road, then
gravel) that `furrow run` processes here with that model.
"""

from __future__ import annotations

import hashlib
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import simruns

from furrow.io.ground_truth import read_ground_truth

pytestmark = pytest.mark.slow

SIM_ORIGIN_LLA = (40.059833, 18.347494, 80.0)  # SimSettings.gnss_origin_lla


@pytest.fixture(scope="session")
def demo(tmp_path_factory):
    return simruns.demo(tmp_path_factory)


@pytest.fixture(scope="session")
def mixed_out(demo, tmp_path_factory) -> Path:
    """`furrow run` on the simulated mixed route with the trained model, through the CLI."""
    out = tmp_path_factory.mktemp("e2e") / "mixed"
    proc = simruns.furrow_cli(
        "run", str(demo.sims["mixed"]), "--model", str(demo.model_dir), "--out", str(out)
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"report: {out / 'report.html'}" in proc.stdout
    return out


@pytest.fixture(scope="session")
def patches(mixed_out) -> pd.DataFrame:
    return pd.read_csv(mixed_out / "patches.csv")


def test_output_contract(mixed_out):
    missing = [f for f in simruns.CONTRACT if not (mixed_out / f).is_file()]
    assert not missing
    assert not list(mixed_out.parent.glob(".mixed.*")), "temporary folders left behind"


def test_fused_ate_against_ground_truth_with_evo(demo, mixed_out):
    """APE (SE(3) Umeyama alignment, translation RMSE) by evo against the simulator's
    ground_truth.csv interpolated at the keyframe times: fused < 5 cm and better than VO and
    the wheels alone; the figure in metrics.json is the same."""
    from evo.core import metrics, trajectory
    from evo.tools import file_interface

    gt = read_ground_truth(demo.sims["mixed"] / "ground_truth.csv")
    ate = {}
    for name, file in (("fused", "trajectory_tum.txt"), ("vo", "vo_tum.txt")):
        est = file_interface.read_tum_trajectory_file(str(mixed_out / file))
        t = est.timestamps
        t_gt = gt.t_ns * 1e-9
        inside = (t >= t_gt[0]) & (t <= t_gt[-1])
        est.reduce_to_ids(np.flatnonzero(inside))
        xyz = np.column_stack([np.interp(est.timestamps, t_gt, c) for c in gt.position_xyz_m.T])
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(xyz), 1))
        ref = trajectory.PoseTrajectory3D(xyz, quat, est.timestamps)
        est.align(ref, correct_scale=False)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        ate[name] = ape.get_statistic(metrics.StatisticsType.rmse)
    m = json.loads((mixed_out / "metrics.json").read_text())["truth"]
    print(f"ATE evo: fused {ate['fused']:.4f} m, VO {ate['vo']:.4f} m; metrics.json {m}")
    assert ate["fused"] < 0.05
    assert ate["fused"] < ate["vo"] and ate["fused"] < m["ate_wheel_m"]
    assert m["ate_fused_m"] == pytest.approx(ate["fused"], rel=0.05, abs=1e-3)


def test_slip_per_terrain_segment_near_truth(demo, patches):
    """Mean estimated slip over the patches of each true terrain against the true slip over
    the same time spans (from ground_truth.csv). The bound is 0.3 % absolute: 1 cm RTK noise
    plus 1 cm drift over segments of 7-8 m limit the travel reduction to about 0.2 %."""
    gt = read_ground_truth(demo.sims["mixed"] / "ground_truth.csv")
    for terrain, g in patches.groupby("label"):
        inside = np.zeros(gt.t_ns.size, bool)
        for a, b in zip(g["t_start_ns"], g["t_end_ns"], strict=True):
            inside |= (gt.t_ns >= a) & (gt.t_ns < b)
        true, est = gt.slip[inside].mean(), g["slip_mean"].mean()
        print(f"{terrain}: {len(g)} patches, slip {100 * est:.3f} % vs true {100 * true:.3f} %")
        assert len(g) >= 8
        assert abs(est - true) < 0.003
    assert set(patches["label"]) == {"dirt_road", "gravel"}


def test_slip_per_route_segment_on_the_high_slip_route(tmp_path_factory, tmp_path):
    """`furrow run` (no model, no images) on the high-slip route: on each of its five segments
    (dirt road, soft ploughed soil flat / 5 deg climb / flat, dirt road) the mean estimated
    slip of the patches inside it is within 5 % (relative) or 0.3 % (absolute) of the truth."""
    import yaml

    sim = simruns.high_slip_sim(tmp_path_factory)
    out = tmp_path / "high-slip"
    proc = simruns.furrow_cli("run", str(sim), "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    p = pd.read_csv(out / "patches.csv")
    gt = read_ground_truth(sim / "ground_truth.csv")
    route = yaml.safe_load((sim / "route.yaml").read_text())
    ends = np.cumsum([s["length_m"] for s in route["segments"]])
    starts = ends - [s["length_m"] for s in route["segments"]]
    truths = []
    for seg, a, b in zip(route["segments"], starts, ends, strict=True):
        g = p[(p["distance_start_m"] >= a + 0.35) & (p["distance_end_m"] <= b - 0.35)]
        inside = np.zeros(gt.t_ns.size, bool)
        for t0, t1 in zip(g["t_start_ns"], g["t_end_ns"], strict=True):
            inside |= (gt.t_ns >= t0) & (gt.t_ns < t1)
        true, est = gt.slip[inside].mean(), g["slip_mean"].mean()
        print(
            f"{seg['terrain']} {seg.get('grade_deg', 0)} deg, {len(g)} patches: slip "
            f"{100 * est:.3f} % vs true {100 * true:.3f} %"
        )
        assert len(g) >= 5 and set(g["label"]) == {seg["terrain"]}
        assert abs(est - true) < max(0.003, 0.05 * true)
        truths.append(true)
    assert truths[2] > truths[1] + 0.01  # the climb's draught shows in the slip


def test_labels_of_most_patches_correct(patches):
    known = patches["label"].notna()
    acc = float((patches.loc[known, "predicted_label"] == patches.loc[known, "label"]).mean())
    print(f"patch accuracy {100 * acc:.1f} % of {int(known.sum())}")
    assert known.sum() >= 18
    assert acc >= 0.8


def _enu_from_lonlat(lon: float, lat: float) -> tuple[float, float]:
    """East/north metres of (lon, lat) from the simulator's origin (WGS84 radii of curvature
    at the origin; exact to well under a millimetre over tens of metres)."""
    a, e2 = 6378137.0, 6.69437999014e-3
    lat0, lon0 = math.radians(SIM_ORIGIN_LLA[0]), math.radians(SIM_ORIGIN_LLA[1])
    w = 1 - e2 * math.sin(lat0) ** 2
    n_radius, m_radius = a / math.sqrt(w), a * (1 - e2) / w**1.5
    east = (math.radians(lon) - lon0) * (n_radius + SIM_ORIGIN_LLA[2]) * math.cos(lat0)
    north = (math.radians(lat) - lat0) * (m_radius + SIM_ORIGIN_LLA[2])
    return east, north


def test_geojson_is_valid_wgs84_with_one_polygon_per_patch(mixed_out, patches):
    doc = json.loads((mixed_out / "terrain_map.geojson").read_text())
    assert doc["type"] == "FeatureCollection"
    polygons = {}
    lines = 0
    for f in doc["features"]:
        assert f["type"] == "Feature" and isinstance(f["properties"], dict)
        geom = f["geometry"]
        coords = np.array(
            geom["coordinates"][0] if geom["type"] == "Polygon" else geom["coordinates"]
        )
        assert coords.ndim == 2 and coords.shape[1] == 2
        assert np.all(np.abs(coords[:, 0]) <= 180) and np.all(np.abs(coords[:, 1]) <= 90)
        assert np.all(np.abs(coords[:, 1] - SIM_ORIGIN_LLA[0]) < 1e-3)  # within ~100 m
        assert np.all(np.abs(coords[:, 0] - SIM_ORIGIN_LLA[1]) < 1e-3)
        if geom["type"] == "Polygon":
            ring = coords
            assert len(ring) >= 4 and np.array_equal(ring[0], ring[-1])
            x, y = ring[:, 0], ring[:, 1]
            assert np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0  # RFC 7946: exterior CCW
            if f["properties"]["feature_type"] == "far_range_region":
                continue  # the far-range class regions, tested below
            polygons[f["properties"]["patch_id"]] = ring
        else:
            assert geom["type"] == "LineString"
            lines += 1
    assert lines >= 1
    assert sorted(polygons) == sorted(patches["patch_id"].tolist())
    # each footprint sits where the patch table puts it (its corners' mean in local metres)
    for _, row in patches.iterrows():
        e, n = zip(*(_enu_from_lonlat(*c) for c in polygons[row["patch_id"]][:-1]), strict=True)
        assert np.mean(e) == pytest.approx(row["centre_x_m"], abs=0.02)
        assert np.mean(n) == pytest.approx(row["centre_y_m"], abs=0.02)


def test_ply_reads_back_in_open3d_with_every_attribute(mixed_out, patches):
    import open3d as o3d

    pc = o3d.t.io.read_point_cloud(str(mixed_out / "terrain_map.ply"))
    names = set(pc.point)
    assert {"positions", "colors", "label", "slip", "f_r", "az_rms_m_s2", "t_s"} <= names
    xyz = pc.point["positions"].numpy()
    n = len(xyz)
    assert n > 1000
    for name in ("colors", "label", "slip", "f_r", "az_rms_m_s2", "t_s"):
        assert len(pc.point[name].numpy()) == n
    label = pc.point["label"].numpy().ravel()
    meta = json.loads((mixed_out / "terrain_map.meta.json").read_text())
    assert set(np.unique(label)) <= {int(k) for k in meta["class_names"]}
    slip = pc.point["slip"].numpy().ravel()
    assert np.nanmax(np.abs(slip)) < 0.2
    # the points lie on the ground along the driven path; those on it carry its layers (the
    # camera also sees ground beside and beyond the path, which stays unlabelled)
    c = patches[["centre_x_m", "centre_y_m"]].to_numpy()
    d = np.min(np.linalg.norm(xyz[:, None, :2] - c[None], axis=2), axis=1)
    assert np.median(d) < 1.5
    on_path = d < 0.5
    assert on_path.sum() > 1000
    assert np.mean(label[on_path] >= 0) > 0.95 and np.isfinite(slip[on_path]).mean() > 0.95
    assert np.isfinite(pc.point["t_s"].numpy().ravel()[on_path]).mean() > 0.95


def _digest(folder: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir() if p.is_file()
    }


def test_killed_run_leaves_the_previous_output_intact(demo, mixed_out, tmp_path):
    """SIGKILL `furrow run` once its temporary folder holds the smoothed trajectory (half way:
    the map and report stages are still to come): the earlier output is untouched; the next
    output into the same folder clears the dead run's temporary folder."""
    import shutil

    from furrow.io.atomic import atomic_output_dir

    prev = tmp_path / "out"
    shutil.copytree(mixed_out, prev)
    before = _digest(prev)
    cmd = [sys.executable, "-m", "furrow.cli", "-q", "run", str(demo.sims["mixed"])]
    cmd += ["--model", str(demo.model_dir), "--out", str(prev)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            tmps = list(tmp_path.glob(f".out.tmp-{proc.pid}.*"))
            if tmps and (tmps[0] / "trajectory_tum.txt").is_file():
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert _digest(prev) == before
    assert list(tmp_path.glob(f".out.tmp-{proc.pid}.*")), "the killed run left no temp folder"
    with pytest.raises(RuntimeError), atomic_output_dir(prev):
        raise RuntimeError("a failing run")
    assert _digest(prev) == before
    assert not list(tmp_path.glob(".out.tmp-*"))


HUSKY_CONFIG = """\
# husky_outdoor_ros1.bag: IMU mounted y-up (bench/graph_husky.py); its GNSS altitude wanders
sensors:
  imu_rpy_deg: [90.0, 0.0, -90.0]
graph:
  gnss_vertical_sigma_min_m: 50.0
"""


def test_husky_bag_without_camera(data_root, tmp_path):
    """The real Husky bag (IMU, wheel odometry, GNSS; no camera, no encoders): smoothed
    trajectory, states.csv with slip from GNSS, the path in WGS84, report.html."""
    cfg = tmp_path / "husky.yaml"
    cfg.write_text(HUSKY_CONFIG)
    out = tmp_path / "husky"
    bag = data_root / "rosbags" / "husky_outdoor_ros1.bag"
    proc = simruns.furrow_cli("run", str(bag), "--out", str(out), "-c", str(cfg))
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    k = m["key_figures"]
    # bench/graph_husky.py: travel reduction 3.86 +- 0.19 % (statistical) with half the fixes
    # held out and white fixes (graph.gnss_bias off); this run, every fix, the default's
    # consumer GNSS bias: 5.3 +- 0.8 % (white: 4.1 +- 0.14 %); uncalibrated, its total sigma
    # carries the rolling-radius prior (2 %), and the run says so
    assert 0.02 < k["travel_reduction"] < 0.06 and 0 < k["travel_reduction_std_stat"] < 0.01
    assert k["travel_reduction_std"] >= 0.005 and k["travel_reduction_std_sys"] > 0.015
    assert m["calibrated"] is False and k["calibrated"] is False
    assert m["calibration_sha256"] is None
    assert 330 < k["distance_m"] < 420  # GNSS path about 394 m, wheel odometry 359 m
    assert any("odometry" in n for n in m["notes"])
    # graph.gnss_bias auto: SBAS_FIX on every fix, but a reported horizontal sigma of 1.13 m,
    # a consumer receiver's; the graph carries a consumer GNSS bias, and the report says so
    assert m["gnss_receiver"]["class"] == m["gnss_receiver"]["bias_model"] == "consumer"
    assert "status SBAS_FIX on 100 % of 989 fixes" in m["gnss_receiver"]["reason"]
    assert m["gnss_receiver"]["note"] in m["notes"]
    traj = np.loadtxt(out / "trajectory_tum.txt")
    states = pd.read_csv(out / "states.csv")
    assert len(traj) == len(states) == k["keyframes"] > 1000
    assert np.isfinite(states[["slip", "slip_std"]].to_numpy()).all()
    tr = states[["travel_reduction", "travel_reduction_std_stat", "travel_reduction_std_sys"]]
    assert np.isfinite(tr.to_numpy()).all()
    np.testing.assert_allclose(states["slip_eq22"], states["slip"], atol=1e-12)  # r0 prior = r
    # travel reduction S = 1 - V / (omega r) < 1; per keyframe it swings by tens of percent
    # on this bag (consumer GNSS at 2.5 Hz, skid-steer turns), the run's mean is a few percent
    assert states["slip"].between(-1, 1).all() and (states["slip_std"] > 0).all()
    assert states["slip"].abs().median() < 0.15
    # smooth: no jump between keyframes faster than the Husky's 1 m/s top speed
    step = np.linalg.norm(np.diff(traj[:, 1:3], axis=0), axis=1) / np.diff(traj[:, 0])
    assert np.quantile(step, 0.999) < 2.0
    doc = json.loads((out / "terrain_map.geojson").read_text())
    path = [f for f in doc["features"] if f["geometry"]["type"] == "LineString"]
    assert path
    lonlat = np.concatenate([np.array(f["geometry"]["coordinates"]) for f in path])
    # Cambridge, MA: the bag's fixes
    assert np.all(np.abs(lonlat[:, 0] + 71.147) < 0.01) and np.all(
        np.abs(lonlat[:, 1] - 42.376) < 0.01
    )
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64") >= 3
    assert "GNSS receiver class consumer" in html
    # results.mcap: the fused path as LocationFixes for Foxglove's Map panel, on the bag's clock
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(out / "results.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        fixes = [(m.log_time, d) for _, _, m, d in reader.iter_decoded_messages(["/furrow/fix"])]
    assert [t for t, _ in fixes] == states["t_ns"].tolist()
    ll = np.array([[d.latitude, d.longitude] for _, d in fixes])
    assert np.all(np.abs(ll - [42.376, -71.147]) < 0.01)
    assert all(d.position_covariance[0] > 0 for _, d in fixes)


def test_run_without_imu_keeps_the_path_patches(tmp_path):
    """Wheels and GNSS only: the proprioceptive features need an IMU, so patches.csv holds
    the path's patches with the graph's slip (and the truth), and metrics.json says why."""
    import dataclasses

    from furrow.io.bagwriter import write_run
    from furrow.io.ground_truth import write_ground_truth
    from furrow.jobs.run import run_pipeline
    from furrow.sim import build_run

    sim = build_run("train-gravel", 3, duration_s=15.0, images=False)
    run = dataclasses.replace(sim.run, imu=None)
    folder = tmp_path / "no-imu"
    folder.mkdir()
    write_run(run, folder / "run.mcap", fmt="mcap", config=sim.config)
    write_ground_truth(run.ground_truth, folder / "ground_truth.csv")
    res = run_pipeline(folder, tmp_path / "out")
    assert any("no proprioceptive features" in n for n in res.metrics["notes"])
    p = pd.read_csv(res.files["patches"])
    assert len(p) == res.key_figures()["patches"] >= 8
    assert np.isfinite(p[["slip_mean", "slip_true", "centre_x_m", "centre_y_m"]]).all().all()
    assert set(p["label"]) == {"gravel"} and not p["valid_proprio"].any()
    doc = json.loads((tmp_path / "out" / "terrain_map.geojson").read_text())
    assert sum(f["geometry"]["type"] == "Polygon" for f in doc["features"]) == len(p)


def test_far_range_rasters_read_back_and_agree_with_the_ply_and_geojson(mixed_out):
    """The far-range layers of a run with GNSS: UTM (the simulator's origin lies in zone 34N),
    north-up, 0.25 m, their nodata; metrics.json's accuracy_by_range against the truth raster;
    and on the felt ground the class raster, the PLY's labels and the GeoJSON's patch labels
    are one and the same (the patch footprints take the near-range label)."""
    import rasterio

    from furrow.mapping.ply import read_ply

    m = json.loads((mixed_out / "metrics.json").read_text())
    far = m["far_range"]
    assert far["written"] and far["classified"]
    assert set(far["accuracy_by_range"]) == {"0-5", "5-10", "10-20"}
    assert far["area_ratio"] >= 20 and far["cells_off_path"] > 0
    assert far["dem_median_abs_m"] < 0.05
    files = {
        k: mixed_out / f"map_{k}.tif" for k in ("class", "confidence", "rgb", "dem", "slip", "fr")
    }
    for name, path in files.items():
        with rasterio.open(path) as r:
            assert r.crs.to_epsg() == 32634, name
            assert r.res == (0.25, 0.25) and r.transform.b == 0 and r.transform.d == 0, name
            assert r.tags()["units"] and r.tags()["nodata"], name
    with rasterio.open(files["class"]) as r:
        assert r.nodata == 255 and r.dtypes[0] == "uint8"
        cls = r.read(1)
        names = r.tags()["class_names"].split(",")
        to_utm = r.transform
    assert set(names) == set(far["class_names"])
    with rasterio.open(files["confidence"]) as r:
        conf = r.read(1)
    seen = cls != 255
    assert np.isnan(conf[~seen]).all() and ((conf[seen] >= 0) & (conf[seen] <= 1)).all()
    # the PLY's labelled points near the path centre line against the class raster
    from pyproj import Transformer

    from furrow.io.geodesy import enu_to_lla

    pts, ply_names = read_ply(mixed_out / "terrain_map.ply")
    lab = np.asarray(pts.label)
    patches = pd.read_csv(mixed_out / "patches.csv")
    cx, cy = patches["centre_x_m"].to_numpy(), patches["centre_y_m"].to_numpy()
    lla = enu_to_lla(np.column_stack([cx, cy, np.zeros_like(cx)]), np.asarray(SIM_ORIGIN_LLA))
    e, n = Transformer.from_crs("EPSG:4326", "EPSG:32634", always_xy=True).transform(
        lla[:, 1], lla[:, 0]
    )
    rows, cols = rasterio.transform.rowcol(to_utm, e, n)
    at_centre = cls[np.asarray(rows), np.asarray(cols)]
    raster_label = np.array([names[k] if k != 255 else "" for k in at_centre], dtype=object)
    pred = patches["predicted_label"].fillna("").astype(str).to_numpy(object)
    known = pred != ""
    assert (raster_label[known] == pred[known]).mean() >= 0.95
    # the GeoJSON's patch features carry the same labels, and it holds the class regions
    doc = json.loads((mixed_out / "terrain_map.geojson").read_text())
    kinds = [f["properties"]["feature_type"] for f in doc["features"]]
    assert "far_range_region" in kinds
    geo_patch = {
        f["properties"].get("patch_id"): f["properties"].get("predicted_label")
        for f in doc["features"]
        if f["properties"]["feature_type"] == "patch"
    }
    for pid, p in zip(patches["patch_id"], pred, strict=True):
        if p and pid in geo_patch:
            assert geo_patch[pid] == p
    # the PLY labels on the path strip agree with the raster (nearest voxels to the centres)
    if lab.size and ply_names:
        from scipy.spatial import cKDTree

        tree = cKDTree(pts.xyz_m[:, :2])
        _, j = tree.query(np.column_stack([cx, cy]))
        ply_lab = np.array([ply_names[k] if k >= 0 else "" for k in lab[j]], dtype=object)
        both = known & (ply_lab != "")
        assert (ply_lab[both] == raster_label[both]).mean() >= 0.9
