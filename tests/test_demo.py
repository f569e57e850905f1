"""`furrow demo`: simulate, batch, train, run the test route, summarise (test-sized here)."""

from __future__ import annotations

import html
import json
import re

import numpy as np
import pytest
import simruns
from test_cli_errors import run_cli

from furrow.config import FurrowConfig, config_hash
from furrow.errors import FurrowError
from furrow.io import input_checksum
from furrow.jobs.demo import (
    BACK,
    SIM_STAMP,
    SUN_BACK_DEG,
    SUN_OUT_DEG,
    TRAIN_ROUTES,
    DemoSettings,
    _sim_cached,
    demo_route,
    training_routes,
)
from furrow.sim import Route
from furrow.sim.render import Lighting
from furrow.sim.seeding import stream


@pytest.fixture(scope="session")
def demo(tmp_path_factory):
    return simruns.demo(tmp_path_factory)


def test_demo_route_is_the_mixed_preset_shortened():
    r = demo_route(DemoSettings(test_segments_m=(8.0, 7.0)))
    assert [(s.terrain, s.length_m) for s in r.segments] == [("dirt_road", 8.0), ("gravel", 7.0)]
    assert [s.turn_deg for s in r.segments] == [15.0, -10.0]  # the preset's turns
    assert [(s.at_m, s.duration_s) for s in r.stops] == [(4.0, 3.0)]


def test_training_routes_drive_each_preset_out_and_back_under_a_low_and_a_high_sun():
    routes = training_routes(2)
    assert list(routes) == [n + sfx for n in TRAIN_ROUTES for sfx in ("", BACK)]
    for name in TRAIN_ROUTES:
        out, back = routes[name], routes[name + BACK]
        assert out.segments == back.segments and out.name == name
        assert (out.start_heading_deg, back.start_heading_deg) == (0.0, 180.0)
        assert out.settings.sun_elevation_deg == SUN_OUT_DEG
        assert back.settings.sun_elevation_deg == SUN_BACK_DEG
    # with the simulator's appearance on (the demo's default), the lights the demo's seeds draw:
    # each class under a low and a high sun and two white balances
    for k, name in enumerate(TRAIN_ROUTES):
        out, back = (
            Lighting.random(stream(DemoSettings().seed + 1 + 2 * k + i, "light"), r.settings)
            for i, r in enumerate((routes[name], routes[name + BACK]))
        )
        el = [np.degrees(np.arcsin(light.sun_dir[2])) for light in (out, back)]
        assert SUN_OUT_DEG[0] <= el[0] <= SUN_OUT_DEG[1] <= el[1] <= SUN_BACK_DEG[1]
        assert out.rgb_gain != back.rgb_gain
    # one run per preset, as before issue 25: the presets themselves
    assert {n: r.start_heading_deg for n, r in training_routes(1).items()} == dict.fromkeys(
        TRAIN_ROUTES, 0.0
    )
    with pytest.raises(FurrowError, match="train_passes"):
        training_routes(3)


@pytest.mark.slow
def test_demo_writes_the_contract_and_sensible_figures(demo):
    missing = [f for f in simruns.CONTRACT if not (demo.test.out_dir / f).is_file()]
    assert not missing
    assert demo.report == demo.out_dir / "test" / "report.html"
    assert demo.accuracy is not None and demo.accuracy >= 0.8
    assert demo.ate_m["fused"] < demo.ate_m["vo"] and demo.ate_m["fused"] < demo.ate_m["wheel"]
    terrains = {s.terrain for s in demo.slip}
    assert {"dirt_road", "gravel"} <= terrains
    text = demo.summary()
    for needle in ("slip (travel reduction) per terrain", "classification:", "ATE", "report:"):
        assert needle in text
    assert str(demo.report) in text
    assert (demo.out_dir / "runs" / "summary.csv").is_file()
    assert (demo.model_dir / "model.json").is_file()
    # calibrated on the simulated reference run: r0 per side within 0.05 % of the truth
    c, t = demo.calibration, demo.calibration_truth
    assert c.calibrated and (demo.out_dir / "calibration.yaml").is_file()
    assert abs(c.rolling_radius_left_m / t.r0_left_m - 1) < 5e-4
    assert abs(c.rolling_radius_right_m / t.r0_right_m - 1) < 5e-4
    assert "calibrated on the reference run" in text
    assert demo.test.metrics["calibrated"] is True
    stages = set(demo.timing_s)
    assert {"furrow train", "furrow run test", "total"} <= stages
    # the far-range map: its rasters, the training runs' tiles with the model, its accuracy
    for layer in ("class", "confidence", "rgb", "dem", "slip", "fr"):
        assert (demo.test.out_dir / f"map_{layer}.tif").is_file(), layer
    assert (demo.model_dir / "far_range_samples.npz").is_file()
    far = demo.test.metrics["far_range"]
    assert far["training_tiles"] > 0 and far["area_ratio"] >= 20
    assert "far-range map:" in text and "accuracy off the path" in text
    assert far["accuracy_by_range"]["0-5"]["accuracy"] >= 0.7


@pytest.mark.slow
def test_demo_pages_read_as_a_user_would_want(demo):
    """calibration.html names the reference run simulated in memory (it has no file, so no
    checksum) and puts the legs table in the report's scrolling box with headings that wrap;
    report.html says once what the far-range model was fitted on."""
    cal = (demo.out_dir / "calibration.html").read_text()
    header = cal[cal.index("<header>") : cal.index("</header>")]
    assert "(None)" not in header
    assert "reference (simulated in memory: route reference, seed 0)" in header
    assert '<h3>Straight legs</h3><div class="scroll"><table' in cal
    heads = re.findall(r"<th>([^<]*)</th>", cal[cal.index("<h3>Straight legs</h3>") :])
    assert "start (s)" in heads and not [h for h in heads if "_" in h]
    page = demo.report.read_text()
    notes = page[page.index("<h2>Notes</h2>") :]
    notes = html.unescape(notes[: notes.index("</section>")])
    assert notes.count("Far-range model") == 1 and notes.count("tiles of the training runs") == 1
    assert re.search(r"fitted on the run's own \d+ labelled tiles \(\w+\) and \d+ tiles", notes)


@pytest.mark.slow
def test_demo_reuses_its_simulations_and_training_runs(demo):
    """A second `furrow demo --out` on the same folder would simulate nothing and skip the
    eight training runs (same config hash and input checksum, as `furrow batch` resumes)."""
    s = simruns.TEST_DEMO
    lights = {}
    for name, folder in demo.sims.items():
        key = json.loads((folder / SIM_STAMP).read_text())
        assert _sim_cached(folder, key), name
        assert not _sim_cached(folder, {**key, "resolution": [640, 480]})
        assert key["resolution"] == list(s.resolution)
        route = Route.model_validate(key["route"])
        lights[name] = (route, Lighting.random(stream(key["seed"], "light"), route.settings))
    # every class trained out and back, under two lights (the simulator's draw from each
    # run's seed; the test-sized demo runs without realism, so without issue 16's appearance:
    # sun direction and exposure differ, no white balance), none the test route's light
    assert len(demo.training_runs) == 2 * len(TRAIN_ROUTES)
    for name in TRAIN_ROUTES:
        (r_out, l_out), (r_back, l_back) = lights[name], lights[name + BACK]
        assert r_back.start_heading_deg - r_out.start_heading_deg == 180.0
        assert l_out.exposure != l_back.exposure
        assert not np.allclose(l_out.sun_dir, l_back.sun_dir, atol=0.05)
    exposures = [light.exposure for n, (_, light) in lights.items() if n != "mixed"]
    assert lights["mixed"][1].exposure not in exposures
    for folder in demo.training_runs.values():
        m = json.loads((folder / "metrics.json").read_text())
        # the training runs ran with the demo's calibration overlay
        assert m["config_hash"] == config_hash(FurrowConfig(calibration=demo.calibration))
        assert m["calibrated"] is True
        assert m["input_checksum"] == input_checksum(demo.sims[folder.name])


@pytest.mark.slow
def test_demo_cli_prints_the_summary(demo, tmp_path, capsys, monkeypatch):
    calls = []

    def fake_run_demo(out, config, on_stage=None):
        calls.append((out, config))
        return demo

    monkeypatch.setattr("furrow.jobs.demo.run_demo", fake_run_demo)
    code, out, err = run_cli(["demo", "--out", str(tmp_path)], capsys, monkeypatch)
    assert code == 0, err
    assert calls and calls[0][0] == tmp_path and isinstance(calls[0][1], FurrowConfig)
    assert out.strip() == demo.summary()
