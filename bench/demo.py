"""Time ``furrow demo`` from nothing (no cached simulations) and print the time per stage.

Stages overlap: the test route is simulated on one worker while the training runs are
simulated and processed on the other, so the per-task times (``simulate <route>``,
``furrow run <route>``) add up to more than the wall time; the ``(wall)`` lines and
``total`` are wall clock. The machine is shared: the load average is printed before and after.

Run: ``.venv/bin/python bench/demo.py [--out DIR] [--keep] [--train-duration S]
[--test-segments M,M] [--resolution WxH]`` (a fresh temporary folder by default, deleted at the
end unless --keep; the sizes default to ``furrow demo``'s; ``--quick``: 8 s training runs, a
3 + 2 m test route, 160x120).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from _common import parse_args

from furrow.jobs.demo import DemoSettings, run_demo


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="demo folder (must not exist)")
    ap.add_argument("--keep", action="store_true", help="keep the demo folder")
    d = DemoSettings()
    ap.add_argument("--train-duration", type=float, default=d.train_duration_s)
    ap.add_argument("--test-segments", default=",".join(f"{m:g}" for m in d.test_segments_m))
    ap.add_argument("--resolution", default=f"{d.resolution[0]}x{d.resolution[1]}")
    quick = {"train_duration": 8.0, "test_segments": "3,2", "resolution": "160x120"}
    args = parse_args(ap, quick)
    out = args.out or Path(tempfile.mkdtemp(prefix="furrow-bench-demo-")) / "demo"
    if out.exists():
        raise SystemExit(f"{out} exists: the benchmark times the demo from nothing")
    s = DemoSettings(
        train_duration_s=args.train_duration,
        test_segments_m=tuple(float(m) for m in args.test_segments.split(",")),
        resolution=tuple(int(v) for v in args.resolution.split("x")),
    )
    print(
        f"furrow demo: train {s.train_duration_s} s x {4 * s.train_passes}, test segments "
        f"{s.test_segments_m} m, "
        f"{s.resolution[0]}x{s.resolution[1]} {s.image_format}, {s.workers} workers; "
        f"{os.cpu_count()} cores"
    )
    print(f"load average before: {load()}")
    t0 = time.perf_counter()
    res = run_demo(out, settings=s)
    wall = time.perf_counter() - t0
    print(f"load average after:  {load()}")
    print(f"{'stage':<42} {'s':>8}")
    for stage, sec in res.timing_s.items():
        print(f"{stage:<42} {sec:8.2f}")
    print(f"{'wall (this script)':<42} {wall:8.2f}")
    print()
    print(res.summary())
    if not args.keep:
        shutil.rmtree(out.parent if args.out is None else out, ignore_errors=True)


if __name__ == "__main__":
    main()
