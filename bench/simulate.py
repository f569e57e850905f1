"""Time ``furrow simulate`` for a 60-s run at 640x480 and print the bag size.

Usage: python bench/simulate.py [--route mixed] [--duration 60] [--resolution 640x480]
       [--seed 0] [--formats png,jpeg] [--keep DIR] [--quick]

For each image format, prints the wall and CPU time of the whole simulation (models,
rendering, encoding, bag writing) and the bag size; then the same run without images (the
non-rendering share) and the machine load. PNG is furrow simulate's default (lossless),
JPEG (quality 95) its --image-format jpeg. Target (issue 3): <= 120 s for 60 s of mixed at
640x480 on the 2-core machine. ``--quick``: 4 s of train-dirt-road at 160x120.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from _common import parse_args


def _size_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--route", default="mixed")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--formats", default="png,jpeg", help="comma-separated: png, jpeg")
    ap.add_argument("--keep", default=None, help="write the runs here and keep them")
    args = parse_args(ap, {"route": "train-dirt-road", "duration": 4.0, "resolution": "160x120"})
    w, h = (int(v) for v in args.resolution.lower().split("x"))

    from furrow.jobs.simulate import simulate

    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="furrow-bench-sim-"))
    try:
        load0 = os.getloadavg()
        # warm-up (imports, scipy's filters) and the share that is not rendering
        simulate(args.route, args.seed, root / "warm", duration_s=2.0, images=False)
        t1 = time.perf_counter()
        simulate(args.route, args.seed, root / "noimg", duration_s=args.duration, images=False)
        wall_noimg = time.perf_counter() - t1
        for fmt in args.formats.split(","):
            t0, c0 = time.perf_counter(), time.process_time()
            res = simulate(
                args.route,
                args.seed,
                root / fmt,
                duration_s=args.duration,
                resolution=(w, h),
                image_format=fmt,
            )
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            bag_mb = res.bag.stat().st_size / 1e6
            print(
                f"[{fmt}] route {res.route}, seed {args.seed}, {res.duration_s:.1f} s simulated, "
                f"{res.distance_m:.1f} m, {res.n_frames} stereo pairs at {w}x{h}"
            )
            print(
                f"[{fmt}]   simulate wall time  {wall:7.1f} s   (target <= 120 s: 60 s at 640x480)"
            )
            print(f"[{fmt}]   simulate CPU time   {cpu:7.1f} s   (all threads of this process)")
            print(
                f"[{fmt}]   per stereo pair     "
                f"{1e3 * (wall - wall_noimg) / max(res.n_frames, 1):7.1f} ms (wall: rendering, "
                "encoding, writing)"
            )
            print(
                f"[{fmt}]   bag size            {bag_mb:7.1f} MB  "
                f"({1e3 * bag_mb / max(res.n_frames, 1):.0f} kB per pair); "
                f"run folder {_size_mb(root / fmt):.1f} MB"
            )
        load1 = os.getloadavg()
        print(f"without images          {wall_noimg:7.1f} s   (models, truth, label map, bag)")
        print(
            f"load average            {load0[0]:.2f} before, {load1[0]:.2f} after "
            f"({os.cpu_count()} cores; other jobs on the machine slow the wall times)"
        )
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
