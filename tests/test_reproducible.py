"""Reproducibility: the same input and config twice, in this process and in a fresh one
(another hash seed), give byte-identical CSV, TUM, PLY, GeoJSON and GeoTIFF outputs; only the
stage timings of metrics.json may differ."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import pytest

from furrow.jobs.run import run_pipeline

pytestmark = pytest.mark.slow

COMPARED = (".csv", ".txt", ".ply", ".geojson", ".json", ".tif", ".mcap")


@pytest.fixture(scope="module")
def stereo_sim(tmp_path_factory):
    from furrow.jobs.simulate import simulate

    root = tmp_path_factory.mktemp("repro")
    return simulate("mixed", 5, root / "mixed", duration_s=8.0, resolution=(320, 240)).out_dir


def _digest(folder):
    out = {}
    for p in sorted(folder.iterdir()):
        if p.suffix not in COMPARED:
            continue
        if p.name == "metrics.json":
            m = json.loads(p.read_text())
            m.pop("timing_s", None)
            for key in ("time_s", "time_per_keyframe_s", "vo_time_per_keyframe_s"):
                m.get("far_range", {}).pop(key, None)  # the far-range stage's timings
            out[p.name] = m
        else:
            out[p.name] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def test_same_input_same_bytes(stereo_sim, tmp_path):
    a = tmp_path / "a"
    run_pipeline(stereo_sim / "run.mcap", a)
    b = tmp_path / "b"
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    proc = subprocess.run(
        [sys.executable, "-m", "furrow.cli", "run", str(stereo_sim / "run.mcap"), "--out", str(b)],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    da, db = _digest(a), _digest(b)
    assert {"patches.csv", "states.csv", "trajectory_tum.txt", "terrain_map.ply"} <= set(da)
    assert any(n.endswith(".geojson") for n in da)
    assert sorted(da) == sorted(db)
    for name in da:
        assert da[name] == db[name], name
