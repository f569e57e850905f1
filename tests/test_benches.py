"""Every script in bench/ runs in its quick mode (``--quick``: the smallest size, one seed,
cached inputs) and prints its figures (STYLE.md habit 12), so that no bench stops working
unnoticed and a README figure can always be reproduced with the command beside it.

Each bench runs as a subprocess, as a user runs it. TMPDIR points at one folder for the whole
session, so the benches' caches (bench/_common.py's ``cache_dir``) and their temporary folders
land there and a bench reuses what an earlier one simulated (bench/far_range_model.py the runs
of bench/far_range.py). A new script in bench/ fails here until it has a ``--quick`` mode and
its figure lines are listed in :data:`FIGURES`. Times are printed by ``--durations``, never
asserted on (habit 10).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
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
            rf"simulated, appearance after \(4 classes\)\s+\d+\s+kfold\s+{NUM}",
            rf"simulated, appearance after \(4 classes\)\s+\d+\s+grouped\s+{NUM}",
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
            rf"cal_rtk: MAE {NUM} pp",
            rf"truth within 2 sigma for {NUM} %",
            rf"train-ploughed\s+fr_net {NUM}",
        ),
    ),
    "classify_images.py": (
        True,
        (
            rf"colour_ext \(30 features\)\s+{NUM}\s+{NUM}",
            rf"colour_ext - LBP texture histogram\s+{NUM}",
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
            rf"paper set, compensation none, a_z low-pass 0 Hz\s+{NUM}",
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
    "vo_sim.py": (
        False,
        (rf"translation {NUM} % \(target", rf"NEES of the relative motions: mean {NUM}"),
    ),
}


@pytest.fixture(scope="session")
def bench_tmp(tmp_path_factory) -> Path:
    """One temporary folder (TMPDIR) for every bench of the session: their shared cache."""
    return tmp_path_factory.mktemp("bench")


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
def test_bench_quick_mode(script: str, bench_tmp: Path, request):
    """``bench/<script> --quick`` leaves with 0 and prints its figures."""
    assert script in FIGURES, f"bench/{script}: list its figure lines in FIGURES"
    needs_data, patterns = FIGURES[script]
    env = {
        **os.environ,
        "TMPDIR": str(bench_tmp),
        "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]),
        # the figures of a quick run are not timings to trust; one OpenMP thread keeps
        # scikit-learn's gradient boosting from spinning against the benches' other processes
        # (a far-range model fit took 35 s instead of 1 s on a loaded 2-core machine)
        "OMP_NUM_THREADS": "1",
        "COLUMNS": "200",
    }
    if needs_data:
        env["FURROW_DATA"] = str(request.getfixturevalue("data_root"))  # skips without it
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(BENCH / script), "--quick"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    out = proc.stdout
    tail = f"\n--- stdout ---\n{out[-3000:]}\n--- stderr ---\n{proc.stderr[-3000:]}"
    assert proc.returncode == 0, f"bench/{script} --quick left with {proc.returncode}{tail}"
    missing = [p for p in patterns if not re.search(p, out)]
    assert not missing, f"bench/{script} --quick did not print {missing}{tail}"
    print(f"bench/{script} --quick: {time.perf_counter() - t0:.1f} s")
