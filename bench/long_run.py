"""Long runs: `furrow run` on a 5-minute and a 30-minute simulated run (320x240 stereo).

Each run is simulated first (a boustrophedon over a 30 m field, rows of dirt road and gravel
joined by U-turns, so the terrain stays small however long the run), then the main job runs
in a fresh process that records, for every pipeline stage, its wall time and its peak
resident set (the kernel's high-water mark VmHWM, reset at each stage start through
/proc/self/clear_refs). Prints per run: wall time per minute of log, peak RSS per stage and
overall; then the 30-minute run's ratios to the 5-minute one (the goal: peak RSS <= 1.5x, wall
time per minute of log within 20 %).

Usage: .venv/bin/python bench/long_run.py [--minutes 5,30] [--resolution 320x240]
       [--out DIR] [--seed 1] [--reuse]
(--reuse: print from the results-<N>min.json of earlier invocations in --out, e.g. after
running the lengths in parallel, one invocation each; --quick: --minutes 0.1,0.2 at 160x120.)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import parse_args

ROW_M = 30.0
SPEED_M_S = 0.5


def field_route(minutes: float) -> dict:
    """Rows of ROW_M m (alternating dirt road and gravel), U-turns of 1.5 m radius between
    them, long enough for ``minutes`` at SPEED_M_S."""
    need_m = minutes * 60 * SPEED_M_S + 10
    uturn = 3.1416 * 1.5
    segments, k, total = [], 0, 0.0
    while total < need_m:
        terrain = "dirt_road" if k % 2 == 0 else "gravel"
        segments.append({"terrain": terrain, "length_m": ROW_M, "turn_deg": 0.0})
        segments.append(
            {"terrain": terrain, "length_m": uturn, "turn_deg": 180.0 if k % 2 == 0 else -180.0}
        )
        total += ROW_M + uturn
        k += 1
    return {
        "name": f"field-{minutes:g}min",
        "description": "boustrophedon rows for the long-run bench",
        "segments": segments,
        "speed_m_s": SPEED_M_S,
    }


DRIVER = r"""
import json, resource, sys, time
from pathlib import Path

def cpu_s():
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime

def hwm_kb():
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return 0

def reset_hwm():
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass

stages, order, current = {}, [], [None]
t_stage = [time.perf_counter()]
c_stage = [cpu_s()]

def close(stage):
    stages[stage] = {"peak_rss_mb": hwm_kb() / 1024, "wall_s": time.perf_counter() - t_stage[0],
                     "cpu_s": cpu_s() - c_stage[0]}

def progress(stage, done, total):
    if stage != current[0]:
        if current[0] is not None:
            close(current[0])
        current[0] = stage
        order.append(stage)
        reset_hwm()
        t_stage[0] = time.perf_counter()
        c_stage[0] = cpu_s()

t0, c0 = time.perf_counter(), cpu_s()
from furrow.jobs.run import run_pipeline
res = run_pipeline(sys.argv[1], sys.argv[2], progress=progress)
if current[0] is not None:
    close(current[0])
wall, cpu = time.perf_counter() - t0, cpu_s() - c0
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "timing_s": res.timing_s, "stages": stages,
                  "order": order,
                  "peak_rss_mb_process": max(s["peak_rss_mb"] for s in stages.values()),
                  "key": res.key_figures()}))
"""


def simulate(minutes: float, out: Path, resolution: str, seed: int) -> tuple[Path, float]:
    from furrow.jobs.simulate import parse_resolution
    from furrow.jobs.simulate import simulate as sim

    t0 = time.perf_counter()
    res = sim(
        field_route(minutes),
        seed,
        out,
        duration_s=minutes * 60,
        resolution=parse_resolution(resolution),
        image_format="jpeg",
    )
    return res.out_dir / "run.mcap", time.perf_counter() - t0


def run_main_job(bag: Path, out: Path) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", DRIVER, str(bag), str(out)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    if proc.returncode != 0:
        raise SystemExit(f"furrow run failed on {bag}:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", default="5,30", help="run lengths in minutes, comma-separated")
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--out", type=Path, default=None, help="keep the sims and outputs here")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--reuse", action="store_true", help="take results.json of earlier runs in --out"
    )
    args = parse_args(ap, {"minutes": "0.1,0.2", "resolution": "160x120"})
    root = args.out or Path(tempfile.mkdtemp(prefix="furrow-long-run-"))
    lengths = [float(x) for x in args.minutes.split(",")]
    results: dict[float, dict] = {}
    for minutes in lengths:
        sim_dir = root / f"sim-{minutes:g}min"
        bag = sim_dir / "run.mcap"
        if bag.is_file():
            t_sim = float("nan")
        else:
            bag, t_sim = simulate(minutes, sim_dir, args.resolution, args.seed)
        saved = root / f"results-{minutes:g}min.json"
        if args.reuse and saved.is_file():
            r = json.loads(saved.read_text())
        else:
            r = run_main_job(bag, root / f"out-{minutes:g}min")
            r["minutes"], r["simulate_s"] = minutes, t_sim
            saved.write_text(json.dumps(r, indent=1))
        t_sim = r.get("simulate_s", t_sim)
        results[minutes] = r
        per_min = r["wall_s"] / minutes
        print(
            f"\n=== {minutes:g}-minute run ({args.resolution}; simulated in {t_sim:.0f} s) ===\n"
            f"furrow run: {r['wall_s']:.1f} s = {per_min:.2f} s per minute of log "
            f"(CPU {r.get('cpu_s', float('nan')) / minutes:.2f} s per minute); "
            f"peak RSS {r['peak_rss_mb_process']:.0f} MB; "
            f"{r['key'].get('keyframes', 0)} keyframes, {r['key'].get('distance_m', 0):.0f} m",
            flush=True,
        )
        print(f"{'stage':>10} {'wall s':>8} {'s/min':>7} {'CPU s/min':>9} {'peak RSS MB':>12}")
        for stage in r["order"]:
            st = r["stages"][stage]
            print(
                f"{stage:>10} {st['wall_s']:8.1f} {st['wall_s'] / minutes:7.2f} "
                f"{st.get('cpu_s', float('nan')) / minutes:9.2f} {st['peak_rss_mb']:12.0f}",
                flush=True,
            )
    if len(lengths) >= 2:
        a, b = results[min(lengths)], results[max(lengths)]
        rss = b["peak_rss_mb_process"] / a["peak_rss_mb_process"]
        pa, pb = a["wall_s"] / a["minutes"], b["wall_s"] / b["minutes"]
        print(
            f"\n{max(lengths):g} min vs {min(lengths):g} min: peak RSS {rss:.2f}x (goal <= 1.5x), "
            f"wall time per minute of log {pb:.2f} vs {pa:.2f} s ({100 * (pb / pa - 1):+.1f} %, "
            "goal within 20 %)"
        )
        if "cpu_s" in a and "cpu_s" in b:  # CPU time is what the load of other jobs leaves alone
            ca, cb = a["cpu_s"] / a["minutes"], b["cpu_s"] / b["minutes"]
            print(
                f"CPU time per minute of log {cb:.2f} vs {ca:.2f} s ({100 * (cb / ca - 1):+.1f} %)"
            )
        for stage in a["order"]:
            if stage in b["stages"]:
                ra = b["stages"][stage]["peak_rss_mb"] / a["stages"][stage]["peak_rss_mb"]
                print(f"  {stage:>10}: peak RSS {ra:.2f}x")
    la = os.getloadavg()
    print(f"load average (1/5/15 min): {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}; kept in {root}")


if __name__ == "__main__":
    main()
