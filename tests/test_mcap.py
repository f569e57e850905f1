"""results.mcap: the run's results in Foxglove's schemas on the log's clock, read back with the
``mcap`` reader (and its protobuf decoder) on the demo's test-route output."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
import simruns
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from furrow.errors import ReaderError
from furrow.io.geodesy import lla_to_enu
from furrow.io.trajectory import read_tum
from furrow.mapping.mcap import IMAGE_TOPIC, LAYOUT_FILE, TOPICS, write_results_mcap

pytestmark = pytest.mark.slow


@pytest.fixture(scope="session")
def demo(tmp_path_factory):
    return simruns.demo(tmp_path_factory)


def _summary(path):
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    counts = s.statistics.channel_message_counts
    return {
        c.topic: (s.schemas[c.schema_id].name, counts.get(c.id, 0)) for c in s.channels.values()
    }


def _messages(path, topic):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        if topic == "/furrow/state":
            return [(m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages([topic])]
        return [(m.log_time, d) for _, _, m, d in reader.iter_decoded_messages(topics=[topic])]


def _ns(stamp) -> int:
    return stamp.seconds * 1_000_000_000 + stamp.nanos


def test_results_mcap_holds_every_channel_in_its_foxglove_schema(demo):
    out = demo.test.out_dir
    topics = _summary(out / "results.mcap")
    states = pd.read_csv(out / "states.csv")
    patches = pd.read_csv(out / "patches.csv")
    n_kf = len(states)
    expect = {
        "/tf": n_kf,
        "/furrow/pose": n_kf,
        "/furrow/fix": n_kf,  # the simulated run has GNSS: georeferenced
        "/furrow/state": n_kf,
        "/furrow/patches": len(patches),
        "/furrow/paths/fused": 1,
        "/furrow/paths/vo": 1,
        "/furrow/paths/wheel": 1,
        "/furrow/paths/reference": 1,
        "/furrow/terrain": 1,
        "/furrow/map": 1,
    }
    assert {t: n for t, (_, n) in topics.items()} == expect
    for t, (schema, _) in topics.items():
        assert schema == TOPICS[t], t
    assert IMAGE_TOPIC not in topics  # only with --with-source


def test_poses_are_on_the_logs_clock_and_fixes_on_the_geojson_path(demo):
    out = demo.test.out_dir
    fused = read_tum(out / "trajectory_tum.txt")
    poses = _messages(out / "results.mcap", "/furrow/pose")
    t_log = np.array([t for t, _ in poses])
    t_msg = np.array([_ns(m.timestamp) for _, m in poses])
    # TUM keeps nanoseconds to 9 decimals: the same integers
    assert np.array_equal(t_log, fused.t_ns) and np.array_equal(t_msg, fused.t_ns)
    p = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in poses])
    assert np.abs(p - fused.position_xyz_m).max() < 1e-9

    geo = json.loads((out / "terrain_map.geojson").read_text())
    origin = geo["furrow"]["geodetic_origin_lla"]
    path = np.concatenate(
        [f["geometry"]["coordinates"] for f in geo["features"] if f["id"].startswith("segment-")]
    )
    fixes = _messages(out / "results.mcap", "/furrow/fix")
    lla = np.array([[m.latitude, m.longitude, m.altitude] for _, m in fixes])
    e_fix = lla_to_enu(lla, origin)[:, :2]
    alt = np.full(len(path), lla[0, 2])
    e_geo = lla_to_enu(np.column_stack([path[:, 1], path[:, 0], alt]), origin)[:, :2]
    d = np.linalg.norm(e_fix[:, None, :] - e_geo[None, :, :], axis=2)
    # every fix on a vertex of the GeoJSON path within 1 mm (the GeoJSON rounds to 8 decimal
    # places); the path has a few more vertices, where one label's segment hands over to the next
    assert d.min(axis=1).max() < 1e-3
    assert len(path) - len(lla) <= len(geo["features"])
    # the fix covariance is the fused position's (world = ENU for a run with GNSS)
    states = pd.read_csv(out / "states.csv")
    cov = np.array([m.position_covariance for _, m in fixes])
    assert np.allclose(cov[:, 0], states["pos_cov_xx_m2"]) and (cov[:, 0] > 0).all()
    assert np.allclose(cov[:, 1], states["pos_cov_xy_m2"])
    assert {m.position_covariance_type for _, m in fixes} == {3}  # KNOWN


def test_state_patches_and_map_carry_the_results(demo):
    out = demo.test.out_dir
    states = pd.read_csv(out / "states.csv")
    msgs = _messages(out / "results.mcap", "/furrow/state")
    tr = np.array([m["travel_reduction"] for _, m in msgs])
    assert np.allclose(tr, states["travel_reduction"])
    hi = np.array([m["travel_reduction_hi2"] for _, m in msgs])
    assert np.allclose(hi - tr, 2 * states["travel_reduction_std"])
    assert np.allclose([m["roll_deg"] for _, m in msgs], np.degrees(states["roll_rad"]))
    labels = [None if pd.isna(v) else v for v in states["predicted_label"]]
    assert [m["label"] for _, m in msgs] == labels

    patches = pd.read_csv(out / "patches.csv")
    ups = _messages(out / "results.mcap", "/furrow/patches")
    assert [t for t, _ in ups] == patches["t_end_ns"].tolist()
    ent = [u.entities[0] for _, u in ups]
    assert [e.id for e in ent] == [f"patch-{i}" for i in patches["patch_id"]]
    first = ent[0]
    assert first.texts[0].text.startswith(str(patches["predicted_label"].iat[0]))
    assert abs(first.cubes[0].pose.position.x - patches["centre_x_m"].iat[0]) < 1e-9

    ((_, cloud),) = _messages(out / "results.mcap", "/furrow/terrain")
    names = [f.name for f in cloud.fields]
    assert names[:3] == ["x", "y", "z"] and {"red", "label", "slip", "f_r"} <= set(names)
    meta = json.loads((out / "terrain_map.meta.json").read_text())
    assert len(cloud.data) == meta["n_points"] * cloud.point_stride

    ((_, grid),) = _messages(out / "results.mcap", "/furrow/map")
    import rasterio

    with rasterio.open(out / "map_class.tif") as src:
        cls = src.read(1)
    assert grid.column_count == cls.shape[1]
    assert len(grid.data) == cls.size * grid.cell_stride
    rows = np.frombuffer(grid.data, np.dtype([("class", "u1"), ("confidence", "<f4")]))
    assert np.array_equal(rows["class"].reshape(cls.shape), cls[::-1])  # row 0 at the south


def test_layout_names_only_topics_the_file_holds(demo):
    out = demo.test.out_dir
    held = set(_summary(out / "results.mcap"))
    layout = json.loads((out / LAYOUT_FILE).read_text())
    named: set[str] = set()

    def walk(x):
        if isinstance(x, dict):
            for k, v in x.items():
                if isinstance(k, str) and k.startswith("/"):
                    named.add(k)
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
        elif isinstance(x, str) and x.startswith("/"):
            named.add(x.split(".", 1)[0])

    walk(layout["configById"])
    assert named and named <= held, named - held
    assert {"3D!furrow", "map!furrow", "Plot!furrow"} <= set(layout["configById"])


def test_export_with_source_copies_the_left_images(demo, tmp_path):
    out = demo.test.out_dir
    target = tmp_path / "with_source.mcap"
    files = write_results_mcap(out, with_source=True, path=target)
    from furrow.io import read_run

    run = read_run(json.loads((out / "metrics.json").read_text())["input"])
    assert files.counts[IMAGE_TOPIC] == len(run.stereo)
    imgs = _messages(target, IMAGE_TOPIC)
    assert [t for t, _ in imgs] == run.stereo.t_ns.tolist()
    assert imgs[0][1].format == "jpeg" and imgs[0][1].data[:2] == b"\xff\xd8"
    layout = json.loads((tmp_path / LAYOUT_FILE).read_text())
    assert layout["configById"]["Image!furrow"]["imageMode"]["imageTopic"] == IMAGE_TOPIC


def test_export_refuses_a_folder_that_is_no_run_output_and_a_gone_source(demo, tmp_path):
    with pytest.raises(ReaderError, match=rf"{tmp_path}: not a furrow run output"):
        write_results_mcap(tmp_path)
    copy = tmp_path / "out"
    shutil.copytree(demo.test.out_dir, copy)
    m = json.loads((copy / "metrics.json").read_text())
    m["input"] = str(tmp_path / "gone.mcap")
    (copy / "metrics.json").write_text(json.dumps(m))
    before = (copy / "results.mcap").read_bytes()
    with pytest.raises(ReaderError, match=r"gone.mcap is gone"):
        write_results_mcap(copy, with_source=True)
    assert (copy / "results.mcap").read_bytes() == before  # nothing written over


def test_the_readmes_notebook_example_runs_on_the_demos_output(demo, capsys):
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme[readme.index("## Results in Foxglove and in a notebook") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert 'furrow.load("demo/test")' in code
    scope: dict = {}
    exec(code.replace('"demo/test"', repr(str(demo.test.out_dir))), scope)
    res = scope["res"]
    assert scope["classes"].shape == res.raster("class").shape
    assert len(res.states) == len(res.trajectory) == res.metrics["key_figures"]["keyframes"]
    assert "travel_reduction" in capsys.readouterr().out


def test_load_refuses_a_folder_that_is_no_run_output(tmp_path):
    import furrow

    with pytest.raises(ReaderError, match=rf"^{tmp_path}: not a furrow run output"):
        furrow.load(tmp_path)
    with pytest.raises(ReaderError, match="not a furrow run output"):
        furrow.load(tmp_path / "missing")


def test_export_mcap_cli_refuses_a_folder_in_one_line(tmp_path, capsys, monkeypatch):
    from test_cli_errors import run_cli

    code, out, err = run_cli(["export", "mcap", str(tmp_path)], capsys, monkeypatch)
    assert code == 1 and err.strip().count("\n") == 0, err
    assert f"{tmp_path}: not a furrow run output" in err
