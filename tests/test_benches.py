"""Every script in bench/ runs in its quick mode (``--quick``: the smallest size, one seed,
cached inputs) and prints its figures (STYLE.md habit 12), so that no bench stops working
unnoticed and a README figure can always be reproduced with the command beside it.

Each bench runs as a subprocess, as a user runs it. TMPDIR points at one folder for the whole
session, so the benches' caches (bench/_common.py's ``cache_dir``) and their temporary folders
land there and a bench reuses what an earlier one simulated (bench/far_range_model.py the runs
of bench/far_range.py). pytest runs one test at a time, which leaves one of the CI machine's
two cores idle beside a one-process bench; so the benches run two at a time (:data:`LANES`),
started when the first of these tests asks, the longest first, and each test waits for its
own. A new script in bench/ fails here until it has a ``--quick`` mode and
its figure lines are listed in :data:`FIGURES`. Each bench's time is printed (``-s``), never
asserted on (habit 10).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"
SCRIPTS = sorted(p.name for p in BENCH.glob("*.py") if not p.name.startswith("_"))

NUM = r"-?\d+\.\d+"
FIGURES: dict[str, tuple[bool, tuple[str, ...]]] = {
    # script: (needs FURROW_DATA, regular expressions of lines it must print)
    "appearance_sim.py": (
        False,
        (
            rf"simulated, appearance after \(4 classes\)\s+colour\s+\d+\s+{NUM}\s+{NUM}",
            rf"simulated, appearance after \(4 classes\)\s+colour_inv\s+\d+\s+{NUM}\s+{NUM}",
        ),
    ),
    "batch_scaling.py": (
        False,
        (
            rf"\n\s+0\s+cold\s+2\s+{NUM}\s+{NUM}",
            rf"cold: 2 workers / 1 worker throughput = {NUM}x",
            rf"warm: 2 workers / 1 worker throughput = {NUM}x",
        ),
    ),
    "calibration_sim.py": (
        False,
        (
            rf"r0 left: \|error\| max {NUM} %",
            rf"disparity offset: calibrated [+-]{NUM} px",
            rf"offset held at the calibration's: dirt-road [+-]{NUM} %",
            rf"cal_rtk: MAE {NUM} pp",
            rf"truth within 2 sigma for {NUM} %",
            rf"train-ploughed\s+fr_net {NUM}",
        ),
    ),
    "classify_images.py": (
        True,
        (
            rf"colour_ext \(30 features\)\s+{NUM}\s+{NUM}\s+{NUM}",
            rf"colour_inv \(\d+ features\)\s+{NUM}\s+{NUM}\s+{NUM}",
            rf"colour_ext - LBP texture histogram\s+-\s+{NUM}",
        ),
    ),
    "classify_sim.py": (
        False,
        (rf"colour\+proprio\s+{NUM} %\s+{NUM} \+-", r"all >= every single set: draw 0"),
    ),
    "classify_vulpi.py": (
        True,
        (
            rf"\n\s+proprio_ext\s+{NUM}\s+{NUM}\s+{NUM}",
            rf"\n\s+proprio_dist\s+{NUM}\s+{NUM}\s+{NUM}",
            rf"paper set, compensation none, a_z low-pass 0 Hz\s+{NUM}",
        ),
    ),
    "consistency_sim.py": (
        False,
        (
            rf"\nmixed\s+none\s+1\s+\d+\s+-\s+-\s+{NUM}\s+{NUM}",
            rf"\nmixed\s+rtk\s+1\s+\d+\s+{NUM}\s+{NUM}\s+{NUM}\s+{NUM}",
            r"cells meeting every target: \d+ of 2",
        ),
    ),
    "demo.py": (
        False,
        (
            rf"furrow run test\s+{NUM}",
            rf"classification: {NUM} % of \d+ patches correct",
            rf"ATE against the ground truth .*fused {NUM} m",
        ),
    ),
    "drivetrain_sim.py": (True, (rf"largest \|relative difference\|: {NUM} %",)),
    "eval_trajectory.py": (
        False,
        (rf"evo / furrow = {NUM}x", r"largest \|furrow - evo\| RMSE difference: \S+ m"),
    ),
    "far_range.py": (
        False,
        (rf"\n\s+1\s+(\s*{NUM}%|\s+n/a) \(\s*\d+\)", r"targets: 0-5 m (met|MISSED)"),
    ),
    "far_range_model.py": (False, (rf"pooled hgb range-aware: {NUM} % of \d+",)),
    "features_sim.py": (
        False,
        (
            rf"f_r \(extended\): {NUM} % of patches within 5 %",
            rf"slip: {NUM} % within 2 sigma",
            rf"feature extraction \(run_features\) {NUM} s",
        ),
    ),
    "gnss_husky.py": (True, (rf"nees2d_mean\s+{NUM}", rf"ate2d_fused_aligned_m\s+{NUM}")),
    "gnss_sim.py": (False, (rf"\nrtk\s+mixed\s+1\s+{NUM}",)),
    "graph_husky.py": (
        True,
        (rf"fused \(graph\)\s+{NUM}\s+{NUM}", rf"travel reduction over the run: {NUM} %"),
    ),
    "graph_scaling.py": (
        False,
        (
            rf"\n\s+1001\s+{NUM}\s+\d+\s+{NUM}",
            rf"optimisation \(both passes\)\s+{NUM} s = {NUM} x native LM",
            rf"VO scale estimated\s+{NUM} s",
        ),
    ),
    "graph_sim.py": (
        False,
        (
            rf"per-patch slip RMSE: fused {NUM}, naive {NUM}",
            rf"ATE fused {NUM} m, VO-only {NUM} m",
            rf"VO noise 1\.0 % of the step: ratio {NUM}",
        ),
    ),
    "load_compensation.py": (False, (rf"fr_paper\s+{NUM} %\s+\(seeds",)),
    "long_run.py": (
        False,
        (
            rf"furrow run: {NUM} s = {NUM} s per minute of log",
            rf"0\.2 min vs 0\.1 min: peak RSS {NUM}x",
        ),
    ),
    "mapping.py": (
        False,
        (rf"furrow voxel_downsample .*\s{NUM} s", rf"ratio furrow / open3d\s+{NUM}"),
    ),
    "pnp_compare.py": (
        True,
        (r"3\. whole VO", rf"\n\s+opencv\s+{NUM}\s+{NUM}\s+{NUM}\s+{NUM}\s+{NUM}\n"),
    ),
    "read_bags.py": (True, (rf"furrow read / baseline: {NUM}",)),
    "simulate.py": (
        False,
        (rf"\[png\]\s+simulate wall time\s+{NUM} s", rf"\[jpeg\]\s+bag size\s+{NUM} MB"),
    ),
    "vo_kitti.py": (
        True,
        (rf"translation {NUM} %", rf"throughput {NUM} pairs/s", rf"disparity > 35 px\s+{NUM}"),
    ),
    "vo_scale_sim.py": (
        False,
        (
            rf"train-ploughed\s+offset true {NUM} px\s+estimated {NUM} px\s+scale error {NUM} %",
            rf"scale error spread across terrains {NUM} %",
            rf"fraction of measured disparity, density \(1 = flat\): {NUM}",
        ),
    ),
    "vo_sim.py": (
        False,
        (rf"translation {NUM} % \(target", rf"NEES of the relative motions: mean {NUM}"),
    ),
}


LANES = 2
"""Benches running at once (the CI machine has two cores)."""
CHAINS = (("batch_scaling.py", "demo.py"), ("far_range.py", "far_range_model.py"))
"""Benches run one after the other: the two that start dask clusters (together they would
need twice the memory), and far_range_model.py after far_range.py, whose runs it reuses."""
LONGEST = ("classify_sim.py", "long_run.py", "calibration_sim.py", "features_sim.py")
"""Started right after the chains, so that the two lanes end together."""


@dataclass
class QuickRun:
    """One bench's ``--quick`` run: the finished process, its wall time and the load average
    (1 min) at its start and end."""

    proc: subprocess.CompletedProcess
    seconds: float
    load: tuple[float, float]


def _run(script: str, env: dict[str, str]) -> QuickRun:
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(BENCH / script), "--quick"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    return QuickRun(proc, time.perf_counter() - t0, (load0, os.getloadavg()[0]))


def _env(tmp: Path, data: Path | None) -> dict[str, str]:
    env = {
        **os.environ,
        "TMPDIR": str(tmp),
        "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]),
        # the figures of a quick run are not timings to trust; one OpenMP thread keeps
        # scikit-learn's gradient boosting from spinning against the other bench and the
        # benches' own workers (a far-range model fit took 35 s instead of 1 s on a loaded
        # 2-core machine); one BLAS thread does the same for OpenBLAS
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "COLUMNS": "200",
    }
    if data is not None:
        env["FURROW_DATA"] = str(data)
    return env


@pytest.fixture(scope="session")
def bench_tmp(tmp_path_factory) -> Path:
    """One temporary folder (TMPDIR) for every bench of the session: their shared cache."""
    return tmp_path_factory.mktemp("bench")


@pytest.fixture(scope="session")
def quick_runs(request, bench_tmp: Path):
    """The ``--quick`` runs of the benches this session selected, started at once in
    :data:`LANES` lanes (chains in order, the longest first): script -> Future[QuickRun]."""
    selected = {
        item.callspec.params["script"]
        for item in request.session.items
        if getattr(item, "originalname", "") == "test_bench_quick_mode"
    }
    data = None
    if any(FIGURES.get(s, (False,))[0] for s in selected):
        try:
            data = request.getfixturevalue("data_root")
        except pytest.skip.Exception:  # the real-data benches skip, the others run
            data = None
    runnable = {s for s in selected if s in FIGURES and (data is not None or not FIGURES[s][0])}
    chains = [[s for s in c if s in runnable] for c in CHAINS]
    chained = {s for c in chains for s in c}
    rest = sorted(
        runnable - chained,
        key=lambda s: (s not in LONGEST, LONGEST.index(s) if s in LONGEST else 0, s),
    )
    jobs = [c for c in chains if c] + [[s] for s in rest]
    futures: dict[str, Future] = {s: Future() for s in runnable}
    env = _env(bench_tmp, data)

    def run_chain(chain: list[str]) -> None:
        for script in chain:
            if futures[script].set_running_or_notify_cancel():
                try:
                    futures[script].set_result(_run(script, env))
                except Exception as err:  # a timeout: the test reports it
                    futures[script].set_exception(err)

    pool = ThreadPoolExecutor(LANES, thread_name_prefix="bench")
    for chain in jobs:
        pool.submit(run_chain, chain)
    yield futures
    for f in futures.values():
        f.cancel()  # those not started yet (an interrupted session)
    pool.shutdown(wait=True)


def _params():
    for script in SCRIPTS:
        needs_data = FIGURES.get(script, (False, ()))[0]
        marks = [pytest.mark.slow] + ([pytest.mark.realdata] if needs_data else [])
        yield pytest.param(script, marks=marks, id=script.removesuffix(".py"))


def test_every_bench_is_listed():
    """Each bench's figure lines are listed here, and nothing is listed that is gone."""
    assert sorted(FIGURES) == SCRIPTS, (
        "bench/ and tests/test_benches.py's FIGURES differ: give a new bench a --quick mode "
        "(bench/_common.py: parse_args) and list the lines it prints"
    )


@pytest.mark.parametrize("script", list(_params()))
def test_bench_quick_mode(script: str, request):
    """``bench/<script> --quick`` leaves with 0 and prints its figures."""
    assert script in FIGURES, f"bench/{script}: list its figure lines in FIGURES"
    needs_data, patterns = FIGURES[script]
    if needs_data:
        request.getfixturevalue("data_root")  # skips without the real data
    run = request.getfixturevalue("quick_runs")[script].result()
    proc, out = run.proc, run.proc.stdout
    tail = f"\n--- stdout ---\n{out[-3000:]}\n--- stderr ---\n{proc.stderr[-3000:]}"
    assert proc.returncode == 0, f"bench/{script} --quick left with {proc.returncode}{tail}"
    missing = [p for p in patterns if not re.search(p, out)]
    assert not missing, f"bench/{script} --quick did not print {missing}{tail}"
    print(
        f"bench/{script} --quick: {run.seconds:.1f} s, load {run.load[0]:.1f} -> {run.load[1]:.1f}"
    )
