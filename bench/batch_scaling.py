"""Throughput of ``furrow batch`` with 1 and with 2 dask workers on the same 8 simulated runs.

The runs (simulated first, not timed) are the four single-terrain training presets, two seeds
each, with stereo images (VO, stitched ground points, colour features: the full pipeline) cut
to ``--duration`` seconds. Each measurement processes all of them into a fresh output root,
so nothing is skipped. Two figures per worker count:

- cold: :func:`furrow.jobs.batch.run_batch` as ``furrow batch`` calls it, starting and closing its
  own LocalCluster (worker start-up and the first imports in each worker included);
- warm: the same call on a cluster started beforehand whose workers have imported the
  pipeline (a season of hundreds of runs amortises the start-up; this is the steady rate).

Measurements alternate 1 and 2 workers (``--repeats`` rounds) so that a change of the machine's
load (it is shared) hits both; the load average is printed beside each. Throughput is runs per
minute of wall time; the ratio is 2-worker over 1-worker throughput within a round.

Run: ``.venv/bin/python bench/batch_scaling.py [--runs 8] [--duration 20] [--repeats 1]
[--resolution 320x240]`` (``--quick``: one run of 6 s at 160x120: every path, no scaling)
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from _common import parse_args

from furrow.jobs.batch import local_cluster, run_batch

ROUTES = ("train-ploughed", "train-unploughed", "train-dirt-road", "train-gravel")


def load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def _simulate(args: tuple[str, int, Path, float, bool, tuple[int, int]]) -> Path:
    from furrow.jobs.simulate import simulate

    route, seed, folder, duration, images, resolution = args
    if (folder / "run.mcap").is_file():  # kept by an earlier --keep run
        return folder
    simulate(route, seed, folder, duration, resolution, images=images, image_format="jpeg")
    return folder


def _warm_up() -> None:
    import furrow.jobs.run  # noqa: F401
    from furrow.estimation import vo  # noqa: F401
    from furrow.graph import api  # noqa: F401
    from furrow.mapping import plots  # noqa: F401


def measure(sims: list[Path], out: Path, workers: int, warm: bool) -> tuple[float, int]:
    """Wall seconds of one batch over ``sims`` into ``out``, and the number that failed."""
    if not warm:
        t0 = time.perf_counter()
        res = run_batch(sims, out, workers=workers)
        return time.perf_counter() - t0, res.n_failed
    from dask.distributed import Client

    with local_cluster(workers) as cluster, Client(cluster) as client:
        client.run(_warm_up)
        t0 = time.perf_counter()
        res = run_batch(sims, out, scheduler=cluster.scheduler_address)
        return time.perf_counter() - t0, res.n_failed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of each run")
    ap.add_argument("--repeats", type=int, default=1, help="rounds of 1- and 2-worker batches")
    ap.add_argument("--no-images", action="store_true", help="proprioception and GNSS only")
    ap.add_argument(
        "--keep", type=Path, default=None, help="keep everything here (simulations are reused)"
    )
    ap.add_argument("--resolution", default="320x240")
    # --quick: one run, so every path runs (cold and warm, 1 and 2 workers) but the ratios
    # say nothing about scaling
    args = parse_args(ap, {"runs": 1, "duration": 6.0, "resolution": "160x120"})
    resolution = tuple(int(v) for v in args.resolution.split("x"))
    root = args.keep or Path(tempfile.mkdtemp(prefix="furrow-bench-batch-"))
    root.mkdir(parents=True, exist_ok=True)
    jobs = [
        (ROUTES[i % len(ROUTES)], 500 + i, root / "sims" / f"run{i:02d}", args.duration)
        for i in range(args.runs)
    ]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(2) as pool:
        sims = list(pool.map(_simulate, [(*j, not args.no_images, resolution) for j in jobs]))
    images = "no images" if args.no_images else args.resolution
    print(
        f"{args.runs} runs of {args.duration:.0f} s ({images}) simulated in "
        f"{time.perf_counter() - t0:.0f} s; {os.cpu_count()} cores"
    )
    print(
        f"{'round':>5} {'mode':>5} {'workers':>7} {'wall s':>8} {'runs/min':>9} {'load 1/5/15':>15}"
    )
    rates: dict[tuple[int, str, int], float] = {}
    for r in range(args.repeats):
        for mode in ("cold", "warm"):
            for workers in (1, 2):
                before = load()
                out = root / f"out-{r}-{mode}-{workers}"
                shutil.rmtree(out, ignore_errors=True)  # nothing to skip
                wall, failed = measure(sims, out, workers, mode == "warm")
                if failed:
                    raise SystemExit(f"{failed} runs failed; see the log")
                rates[r, mode, workers] = 60 * len(sims) / wall
                print(
                    f"{r:>5} {mode:>5} {workers:>7} {wall:8.1f} {rates[r, mode, workers]:9.2f} "
                    f"{before:>15} -> {load()}"
                )
    for mode in ("cold", "warm"):
        ratios = [rates[r, mode, 2] / rates[r, mode, 1] for r in range(args.repeats)]
        print(
            f"{mode}: 2 workers / 1 worker throughput = "
            + ", ".join(f"{x:.2f}x" for x in ratios)
            + " (target >= 1.7x)"
        )
    if args.keep is None:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
