"""Simulated runs shared by the end-to-end tests (test_pipeline_e2e, test_batch_e2e,
test_studies_sim, test_demo): each is made once per pytest process, whichever test asks first.

A session fixture defined in several test modules is instantiated once per module; the cache
here makes them share one copy. Everything lands under one ``tmp_path_factory`` folder.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from furrow.jobs.demo import DemoResult, DemoSettings, run_demo

CONTRACT = (
    "config.yaml",
    "trajectory_tum.txt",
    "vo_tum.txt",
    "wheel_tum.txt",
    "states.csv",
    "patches.csv",
    "terrain_map.ply",
    "terrain_map.geojson",
    "metrics.json",
    "report.html",
    "results.mcap",
    "foxglove_layout.json",
)
"""The files DESIGN.md's output contract promises in every ``furrow run`` folder (with VO)."""

# realism off: the estimator's latent rolling radius lands with the rest of issue 14
TEST_DEMO = DemoSettings(train_duration_s=10.0, test_segments_m=(8.0, 7.0), realism=False)
"""The demo, smaller: each training preset out and back (as the demo) but about 3.6 m (5
patches) per training run, so 10 patches per class under two lights, 15 m (21 patches) of test
route;
without the simulator's realism effects (issue 14), for the slip and f_r figures against the
truth until the estimator calibrates the rolling radius and the drivetrain losses."""

TERRAINS = ("dirt_road", "unploughed", "gravel", "ploughed")
"""The catalogue's slip order (0.21, 0.29, 0.41, 0.57 %)."""
SEEDS_PER_TERRAIN = 6

_cache: dict[str, object] = {}


def realism_off(route):
    """``route`` (preset name, file, mapping or Route) as a Route simulated without the
    realism effects of issue 14 (``settings.realism: false``)."""
    from furrow.sim import load_route

    r = load_route(route)
    return r.without_realism()


def appearance_off(route):
    """``route`` (preset name, file, mapping or Route) as a Route rendered with the look of
    before issue 16 (``settings.appearance: false``: no cloud, white balance, soil or
    element patches, colour drift; sun 35-65 deg), for figures measured on that look (VO
    covariance consistency, colour accuracy on few runs); the other realism effects stay."""
    from furrow.sim import load_route

    r = load_route(route)
    return r.model_copy(update={"settings": r.settings.model_copy(update={"appearance": False})})


def demo(tmp_path_factory) -> DemoResult:
    """The test-sized demo: 4 training sims + the mixed test route with stereo, the training
    runs' ``furrow run`` outputs, a colour+proprio model and the test route's output."""
    if "demo" not in _cache:
        # FURROW_TEST_DEMO_DIR: keep the demo folder between sessions while iterating on the
        # tests (the demo reuses its simulations and training runs; unset in CI)
        keep = os.environ.get("FURROW_TEST_DEMO_DIR")
        out = Path(keep) if keep else tmp_path_factory.mktemp("demo")
        _cache["demo"] = run_demo(out, settings=TEST_DEMO)
    return _cache["demo"]  # type: ignore[return-value]


def _simulate_no_images(args: tuple[str, int, Path]) -> Path:
    from furrow.jobs.simulate import simulate

    route, seed, folder = args
    # realism off: the estimator's latent rolling radius lands with the rest of issue 14
    return simulate(realism_off(route), seed, folder, images=False).out_dir


def proprio_sims(tmp_path_factory) -> dict[str, Path]:
    """Full single-terrain training routes (20 m) without images, ``SEEDS_PER_TERRAIN`` per
    terrain with a different seed for every run, as ``<terrain>-<k>`` folders written by
    ``furrow simulate`` (two processes)."""
    if "proprio" not in _cache:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        root = tmp_path_factory.mktemp("proprio_sims")
        jobs = {
            f"{terrain}-{k}": (f"train-{terrain.replace('_', '-')}", 100 + 10 * i + k)
            for i, terrain in enumerate(TERRAINS)
            for k in range(SEEDS_PER_TERRAIN)
        }
        args = [(route, seed, root / name) for name, (route, seed) in jobs.items()]
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(2, mp_context=ctx) as pool:
            _cache["proprio"] = dict(zip(jobs, pool.map(_simulate_no_images, args), strict=True))
    return _cache["proprio"]  # type: ignore[return-value]


def high_slip_sim(tmp_path_factory) -> Path:
    """The ``high-slip`` preset without images: dirt road, soft ploughed soil (8 % slip) with a
    5 deg climb in its middle, dirt road (36 m)."""
    if "high_slip" not in _cache:
        from furrow.jobs.simulate import simulate

        root = tmp_path_factory.mktemp("high_slip")
        # realism off: the estimator's latent rolling radius lands with the rest of issue 14
        route = realism_off("high-slip")
        _cache["high_slip"] = simulate(route, 7, root / "high-slip", images=False).out_dir
    return _cache["high_slip"]  # type: ignore[return-value]


def furrow_cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """``furrow ARGS`` in a subprocess (the real console entry point), output captured."""
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(
        [sys.executable, "-m", "furrow.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
