"""``furrow demo``: the whole job on simulated data, from nothing to a terrain map.

0. simulate the ``reference`` preset (concrete, straight legs and U-turns, RTK GNSS; no
   images) and ``furrow calibrate`` the vehicle on it: the zero-condition rolling radii, the
   track and the drivetrain loss, the overlay every later stage uses (``calibration.yaml``);
1. simulate the single-terrain training runs and a short version of the ``mixed`` test route
   (dirt road then gravel, the turn, the stop and the undulation of the preset, with shorter
   segments) with stereo images. Each of the four training presets (``train-ploughed``,
   ``train-unploughed``, ``train-dirt-road``, ``train-gravel``) is driven twice, each run cut to
   ``train_duration_s`` (:func:`training_routes`): out as the preset (heading east) under a low
   sun, and back the other way (heading west) under a high one, each with its own seed, so its
   own sun azimuth, cloud cover, exposure and white balance: the model sees two lights and both
   directions of travel per class rather than one of each;
2. ``furrow batch`` the training runs (``furrow run`` on each, on a dask LocalCluster);
3. ``furrow train`` a colour+proprio_ext terrain model on their ``patches.csv``;
4. ``furrow run`` the test route with the model, and summarise it against the simulator's
   ground truth: slip per terrain, classification accuracy, ATE of VO vs the fused trajectory.

The simulations are tasks on the same cluster as the batch (the long test route first, so it
runs beside the training runs). Inside ``out`` the layout is::

    calibration.yaml     furrow calibrate on the reference run (+ calibration.html)
    sims/<run>/          furrow simulate output (run.mcap, ground_truth.csv, ...) + demo_sim.json
                         (<run>: mixed, train-<class> out, train-<class>-back)
    runs/<run>/          furrow run output of each training run, summary.csv beside them
    model/               the trained terrain model
    test/                furrow run output of the test route: report.html and the rest

A simulation whose ``demo_sim.json`` records the same route, seed, duration and resolution is
reused, and so is a training run whose ``metrics.json`` records the same config hash and input
checksum (``furrow batch``'s resume rule); the model and the test run are always redone.
"""

from __future__ import annotations

import json
import logging
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow import __version__
from furrow.config import FurrowConfig
from furrow.errors import FurrowError
from furrow.jobs.run import PipelineResult

__all__ = [
    "DemoResult",
    "DemoSettings",
    "TerrainSlip",
    "demo_route",
    "run_demo",
    "terrain_slip",
    "training_routes",
]

log = logging.getLogger(__name__)

TRAIN_ROUTES = ("train-ploughed", "train-unploughed", "train-dirt-road", "train-gravel")
"""The single-terrain training presets (furrow/sim/routes)."""
TEST_ROUTE = "mixed"
SIM_STAMP = "demo_sim.json"
BACK = "-back"
"""Suffix of a training preset's run driven the other way (:func:`training_routes`)."""
SUN_OUT_DEG, SUN_BACK_DEG = (15.0, 42.0), (42.0, 70.0)
"""Sun elevation spans of the out and back training runs: the two halves of the simulator's
span (``SimSettings.sun_elevation_deg``, 15-70 deg), so each class has a low and a high sun."""


@dataclass(frozen=True)
class DemoSettings:
    """How big the demo is. The defaults fit ``make demo`` in a few minutes on two cores.

    ``train_duration_s``: each training run is cut after this many seconds (2 s at rest, a
    1.7 s start, then 0.5 m/s: 16 s give about 6.5 m, 9 patches of 0.7 m); ``train_passes``:
    runs per training preset (2: out and back, under two lights, :func:`training_routes`; 1:
    the preset alone, heading east under one light, the demo before issue 25, which had 24 s
    runs: 14 patches per class under one light); ``test_segments_m``:
    lengths of the test route's dirt-road and gravel segments (the preset has 30 and 20 m);
    ``resolution``: stereo image size (the VO and the ground patches work at 320x240 with the
    simulated Bumblebee XB3's 0.24 m baseline; 640x480 has four times the pixels to render;
    at 256x192 the VO's ATE grew from 0.01 to 0.19 m on the test route); ``image_format``: JPEG
    (quality 95) rather than PNG, whose encoding took 6 of the 17 s of a 24 s simulation at
    320x240; ``realism``: False simulates every run without the realism effects of issue 14
    (``SimSettings.realism``: r0 = r, nominal stereo rig, no drivetrain losses);
    ``calibrate``: False skips the reference run and its calibration (travel reduction then
    carries the uncalibrated 2 % prior).
    """

    train_duration_s: float = 16.0
    train_passes: int = 2
    test_segments_m: tuple[float, float] = (12.0, 10.0)
    resolution: tuple[int, int] = (320, 240)
    image_format: str = "jpeg"
    seed: int = 0
    workers: int = 2
    features: str = "colour+colour_inv+proprio_ext"
    realism: bool = True
    calibrate: bool = True


def training_routes(passes: int = 2) -> dict[str, Any]:
    """The training runs, name -> :class:`furrow.sim.Route`: each preset of
    :data:`TRAIN_ROUTES` as it is (heading east, sun elevation in :data:`SUN_OUT_DEG`) and,
    with ``passes`` = 2, the same preset driven the other way (``<preset>-back``:
    ``start_heading_deg`` 180, sun in :data:`SUN_BACK_DEG`). The light's azimuth, cloud cover,
    exposure and white balance are drawn from each run's seed (furrow.sim.render.Lighting).
    With ``passes`` = 1 the presets are returned unchanged (the simulator's whole sun span).

    Raises:
        FurrowError: ``passes`` is not 1 or 2.
    """
    from furrow.sim import load_route

    if passes not in (1, 2):
        raise FurrowError(f"demo: train_passes is {passes}; give 1 (out) or 2 (out and back)")
    out: dict[str, Any] = {}
    for name in TRAIN_ROUTES:
        route = load_route(name)
        if passes == 1:
            out[name] = route
            continue
        for suffix, heading, sun in (("", 0.0, SUN_OUT_DEG), (BACK, 180.0, SUN_BACK_DEG)):
            out[name + suffix] = route.model_copy(
                update={
                    "name": name + suffix,
                    "start_heading_deg": route.start_heading_deg + heading,
                    "settings": route.settings.model_copy(update={"sun_elevation_deg": sun}),
                    "description": route.description
                    + (" (driven the other way)" if suffix else ""),
                }
            )
    return out


def demo_route(settings: DemoSettings | None = None):
    """The ``mixed`` preset with its dirt-road and gravel segments shortened to
    ``settings.test_segments_m`` (the turns, the undulation and the stop at 1/2 of the dirt
    road kept), as a :class:`furrow.sim.Route`."""
    from furrow.sim import load_route

    s = settings or DemoSettings()
    route = load_route(TEST_ROUTE)
    if len(route.segments) != len(s.test_segments_m):
        raise FurrowError(
            f"demo: the {TEST_ROUTE} preset has {len(route.segments)} segments, the settings "
            f"give {len(s.test_segments_m)} lengths"
        )
    segs = [
        seg.model_copy(update={"length_m": float(length)})
        for seg, length in zip(route.segments, s.test_segments_m, strict=True)
    ]
    stops = [st.model_copy(update={"at_m": segs[0].length_m / 2}) for st in route.stops[:1]]
    return route.model_copy(
        update={
            "segments": segs,
            "stops": stops,
            "description": f"{route.description} (shortened for the demo)",
        }
    )


@dataclass(frozen=True)
class TerrainSlip:
    """Slip on one terrain class of the test route (fractions; 0.01 = 1 %): the mean over the
    patches the model put in the class, the std over those patches, their number, the true
    mean over the same patches, and the estimated and true mean over the patches whose true
    class it is."""

    terrain: str
    mean: float
    std: float
    patches: int
    true_mean: float
    mean_by_truth: float
    true_mean_by_truth: float
    patches_by_truth: int


@dataclass
class DemoResult:
    """Everything the demo produced, its figures and its time per stage (wall seconds)."""

    out_dir: Path
    sims: dict[str, Path]
    training_runs: dict[str, Path]
    model_dir: Path
    test: PipelineResult
    slip: list[TerrainSlip]
    accuracy: float | None
    ate_m: dict[str, float]
    timing_s: dict[str, float] = field(default_factory=dict)
    reused: list[str] = field(default_factory=list)
    calibration: Any = None  # furrow.config.CalibrationConfig, or None (not calibrated)
    calibration_truth: Any = None  # furrow.sim.simulate.SimTruth of the reference run

    @property
    def report(self) -> Path:
        """The test run's report.html."""
        return self.test.files["report"]

    def _calibration_line(self) -> str:
        c, t = self.calibration, self.calibration_truth
        if c is None:
            return "not calibrated: travel reduction carries the 2 % rolling-radius prior"
        line = (
            f"calibrated on the reference run (RTK): r0 left {1000 * c.rolling_radius_left_m:.2f} "
            f"mm, right {1000 * c.rolling_radius_right_m:.2f} mm"
        )
        if t is not None:
            line += f" (true {1000 * t.r0_left_m:.2f} / {1000 * t.r0_right_m:.2f} mm)"
        return line

    def summary(self) -> str:
        """The few lines ``furrow demo`` prints."""
        m = self.test.metrics
        k = m["key_figures"]
        lines = [
            f"test route: {k['distance_m']:.1f} m, {k['patches']} patches; trained on "
            f"{len(self.training_runs)} simulated runs ({', '.join(self.training_runs)})",
            self._calibration_line(),
            "slip (travel reduction) per terrain, on the patches the model gave it:",
        ]
        for s in self.slip:
            lines.append(
                f"  {s.terrain:<11} {100 * s.mean:6.3f} % +- {100 * s.std:.3f} % (std over "
                f"{s.patches} patches; true slip there {100 * s.true_mean:.3f} %)"
            )
        tr, sd = k.get("travel_reduction"), k.get("travel_reduction_std")
        if tr is not None:
            stat, sd_sys = k.get("travel_reduction_std_stat"), k.get("travel_reduction_std_sys")
            split = ""
            if stat is not None and sd_sys is not None:
                how = "calibrated" if k.get("calibrated") else "uncalibrated"
                split = f"; {how}: {100 * stat:.3f} % statistical, {100 * sd_sys:.3f} % systematic"
            lines.append(
                f"  whole run   {100 * tr:6.3f} % +- {100 * (sd or 0):.3f} % (the graph's sigma of "
                f"the travel-weighted mean{split})"
            )
        if self.accuracy is not None:
            n = m.get("classification", {}).get("patches", 0)
            lines.append(f"classification: {100 * self.accuracy:.1f} % of {n} patches correct")
        far = m.get("far_range", {})
        if far.get("written"):
            lines.append(far_range_line(far))
        ate = ", ".join(f"{name} {v:.3f} m" for name, v in self.ate_m.items())
        lines.append(f"ATE against the ground truth (SE(3)-aligned RMSE): {ate}")
        lines.append(f"total {self.timing_s.get('total', float('nan')):.0f} s")
        lines.append(f"report: {self.report}")
        return "\n".join(lines)


def far_range_line(far: dict[str, Any]) -> str:
    """One line on a run's far-range map (``metrics.json["far_range"]``)."""
    line = f"far-range map: {far['mapped_area_m2']:.0f} m2"
    if far.get("area_ratio"):
        line += f", {far['area_ratio']:.0f}x the path strip"
    acc = far.get("accuracy_by_range")
    if acc:
        parts = [
            f"{b} m {100 * v['accuracy']:.1f} % ({v['cells']} cells)"
            for b, v in acc.items()
            if v["accuracy"] is not None
        ]
        line += "; accuracy off the path against the truth raster: " + ", ".join(parts)
    return line


def _sim_key(
    route, seed: int, duration_s: float | None, resolution: tuple[int, int], image_format: str
) -> dict:
    return {
        "furrow_version": __version__,
        "route": route.model_dump(mode="json"),
        "seed": int(seed),
        "duration_s": duration_s,
        "resolution": [int(v) for v in resolution],
        "image_format": image_format,
    }


def _sim_cached(folder: Path, key: dict) -> bool:
    try:
        return (
            json.loads((folder / SIM_STAMP).read_text()) == key and (folder / "run.mcap").is_file()
        )
    except (OSError, ValueError):
        return False


def _simulate_task(route, key: dict, folder: Path, config: FurrowConfig) -> float:
    """One simulation (a dask task): write ``folder`` and its stamp; return the wall time."""
    from furrow.jobs.simulate import simulate

    t0 = time.perf_counter()
    res = key["resolution"]
    simulate(
        route,
        key["seed"],
        folder,
        key["duration_s"],
        (res[0], res[1]),
        image_format=key["image_format"],
        config=config,
    )
    (folder / SIM_STAMP).write_text(json.dumps(key, indent=1))
    return time.perf_counter() - t0


def run_demo(
    out: str | Path | None = None,
    config: FurrowConfig | None = None,
    *,
    settings: DemoSettings | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> DemoResult:
    """Simulate, batch-process the training runs, train, run the test route and summarise
    (see the module docstring). ``out`` defaults to a new temporary folder; ``on_stage``
    receives a one-line message as each stage ends.

    Raises:
        FurrowError: a simulation, a training run, the training or the test run failed.
    """
    from furrow.jobs.batch import run_batch
    from furrow.jobs.run import run_pipeline
    from furrow.jobs.train import train_model

    cfg = config or FurrowConfig()
    s = settings or DemoSettings()
    say = on_stage or (lambda msg: None)
    root = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="furrow-demo-"))
    root.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    timing: dict[str, float] = {}

    # the test route first: it is the longest simulation and runs beside the training runs
    train = training_routes(s.train_passes)
    routes = {TEST_ROUTE: demo_route(s)} | train
    if not s.realism:
        routes = {name: r.without_realism() for name, r in routes.items()}
    sims = {name: root / "sims" / name for name in routes}
    keys = {
        name: _sim_key(
            r,
            s.seed + i,
            None if name == TEST_ROUTE else s.train_duration_s,
            s.resolution,
            s.image_format,
        )
        for i, (name, r) in enumerate(routes.items())
    }
    reused = [n for n in routes if _sim_cached(sims[n], keys[n])]
    todo = [n for n in routes if n not in reused]
    calibration = calib_truth = None

    cluster = client = None
    futures: dict[str, Any] = {}
    try:
        if todo:
            from dask.distributed import Client

            from furrow.jobs.batch import local_cluster

            t0 = time.perf_counter()
            cluster = local_cluster(s.workers)
            client = Client(cluster)
            timing["cluster_start"] = time.perf_counter() - t0
            futures = {
                n: client.submit(_simulate_task, routes[n], keys[n], sims[n], cfg, pure=False)
                for n in todo
            }
        if s.calibrate:  # while the cluster renders
            t0 = time.perf_counter()
            calibration, calib_truth = _calibrate(root, cfg, s)
            cfg = cfg.model_copy(update={"calibration": calibration})
            timing["simulate + calibrate reference"] = time.perf_counter() - t0
            say(
                f"furrow calibrate: reference run -> {root / 'calibration.yaml'} (r0 "
                f"{1000 * calibration.rolling_radius_left_m:.2f} / "
                f"{1000 * calibration.rolling_radius_right_m:.2f} mm)"
            )
        for n in train:
            if n in futures:
                timing[f"simulate {n}"] = _result(futures[n], f"simulating {n}")
        timing["simulate (training runs, wall)"] = time.perf_counter() - t_start
        kept = [n for n in train if n not in futures]
        fresh = [n for n in train if n in futures]
        say(
            f"training runs in {root / 'sims'}: simulated {', '.join(fresh) or 'none'}"
            + (f"; reused {', '.join(kept)}" if kept else "")
        )

        t0 = time.perf_counter()
        batch = run_batch(
            [sims[n] for n in train],
            root / "runs",
            config=cfg,
            workers=s.workers,
            scheduler=cluster.scheduler_address if cluster is not None else None,
        )
        timing["furrow batch (training runs, wall)"] = time.perf_counter() - t0
        failed = [it for it in batch.items if it.status == "failed"]
        if failed:
            raise FurrowError(f"demo: training run {failed[0].run} failed: {failed[0].error}")
        for it in batch.items:
            if it.status == "skipped":
                reused.append(f"runs/{it.run}")
            else:
                timing[f"furrow run {it.run}"] = it.duration_s
        runs = {n: root / "runs" / n for n in train}
        say(f"furrow batch: {len(runs)} training runs in {root / 'runs'}")

        t0 = time.perf_counter()
        trained = train_model(list(runs.values()), root / "model", s.features, cfg)
        timing["furrow train"] = time.perf_counter() - t0
        counts = ", ".join(f"{k} {v}" for k, v in sorted(trained.class_counts.items()))
        say(f"furrow train: {trained.features} on {trained.n_patches} patches ({counts})")

        t0 = time.perf_counter()
        if TEST_ROUTE in futures:
            timing[f"simulate {TEST_ROUTE}"] = _result(futures[TEST_ROUTE], "simulating the test")
        timing["wait for the test simulation"] = time.perf_counter() - t0
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

    t0 = time.perf_counter()
    test = run_pipeline(sims[TEST_ROUTE], root / "test", cfg, trained.model_dir)
    timing["furrow run test"] = time.perf_counter() - t0
    for stage, sec in test.timing_s.items():
        timing[f"furrow run test: {stage}"] = sec
    timing["total"] = time.perf_counter() - t_start
    say(f"furrow run: {sims[TEST_ROUTE]} -> {test.out_dir}")

    truth = test.metrics.get("truth", {})
    return DemoResult(
        out_dir=root,
        sims=sims,
        training_runs=runs,
        model_dir=trained.model_dir,
        test=test,
        calibration=calibration,
        calibration_truth=calib_truth,
        slip=terrain_slip(pd.read_csv(test.files["patches"])),
        accuracy=test.metrics.get("classification", {}).get("accuracy"),
        ate_m={n: truth[f"ate_{n}_m"] for n in ("vo", "wheel", "fused") if f"ate_{n}_m" in truth},
        timing_s={k: round(v, 2) for k, v in timing.items()},
        reused=reused,
    )


def _calibrate(root: Path, cfg: FurrowConfig, s: DemoSettings):
    """Simulate the reference preset (no images) and calibrate on it; writes
    ``calibration.yaml`` and ``calibration.html`` in ``root``."""
    from furrow.jobs.calibrate import calibrate, write_calibration
    from furrow.sim import load_route
    from furrow.sim.simulate import build_run

    route = load_route("reference")
    if not s.realism:
        route = route.without_realism()
    sim = build_run(route, seed=s.seed, images=False, config=cfg)
    res = calibrate([sim.run], cfg)
    write_calibration(res, root / "calibration.yaml")
    return res.calibration, sim.truth


def _result(future, what: str) -> float:
    try:
        return future.result()
    except FurrowError as err:
        raise FurrowError(f"demo: {what}: {err}") from None


def terrain_slip(patches: pd.DataFrame) -> list[TerrainSlip]:
    """Per terrain class of a classified, ground-truthed patch table: see :class:`TerrainSlip`
    (classes by the predicted label, in order of mean slip)."""
    rows = []
    ok = patches[np.isfinite(patches["slip_mean"])]
    for c, g in ok.groupby("predicted_label"):
        t = ok[ok["label"] == c]
        rows.append(
            TerrainSlip(
                terrain=str(c),
                mean=float(g["slip_mean"].mean()),
                std=float(g["slip_mean"].std(ddof=1)) if len(g) > 1 else 0.0,
                patches=len(g),
                true_mean=float(g["slip_true"].mean()),
                mean_by_truth=float(t["slip_mean"].mean()) if len(t) else float("nan"),
                true_mean_by_truth=float(t["slip_true"].mean()) if len(t) else float("nan"),
                patches_by_truth=len(t),
            )
        )
    return sorted(rows, key=lambda r: r.mean)
