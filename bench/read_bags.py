"""Time reading the real Husky bag into a Run, and inspecting it.

    FURROW_DATA=../shared/data .venv/bin/python bench/read_bags.py [--repeat 5] [--stereo] [--quick]

Prints: the first read in a fresh process (imports and typestores included), the median of
warm reads, the median of ``inspect_input``, and as a baseline the bare rosbags loop that
deserializes every message (the floor for any reader on rosbags), with furrow's ratio to it.
``--stereo`` adds a synthetic stereo bag (mcap, PNG): sequential and random pair access.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from _common import parse_args, real_data


def _median_s(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _baseline(bag: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS1_NOETIC)) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)


def _stereo(repeat: int) -> None:
    import numpy as np

    from furrow.io import read_run
    from furrow.io.bagwriter import write_run
    from furrow.streams import Run, StereoCalibration, StereoSequence

    n, h, w = 100, 480, 640
    base = np.random.default_rng(0).integers(0, 256, (h, w + n), dtype=np.uint8)

    def load(i: int):
        left = np.ascontiguousarray(base[:, i : i + w])
        return np.dstack([left] * 3), left

    calib = StereoCalibration(fx=500, fy=500, cx=320, cy=240, baseline_m=0.12, width=w, height=h)
    run = Run(
        name="stereo", stereo=StereoSequence(np.arange(n, dtype=np.int64) * 10**8, calib, load)
    )
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        bag = write_run(run, Path(d) / "s.mcap")
        t_write = time.perf_counter() - t0
        back = read_run(bag)
        seq = _median_s(lambda: [p for p in back.stereo], repeat) / n
        order = np.random.default_rng(1).permutation(n)
        rand = _median_s(lambda: [back.stereo.pair(int(i)) for i in order], repeat) / n
        size = bag.stat().st_size / 1e6
    print(f"stereo bag {n} pairs {w}x{h} PNG ({size:.0f} MB): write {t_write:.2f} s")
    print(f"  sequential pair: {seq * 1e3:.1f} ms   random pair: {rand * 1e3:.1f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--stereo", action="store_true", help="also time lazy stereo access")
    args = parse_args(ap, {"repeat": 1})
    bag = real_data("rosbags", "husky_outdoor_ros1.bag")

    t0 = time.perf_counter()
    from furrow.io import read_run
    from furrow.jobs.inspect import inspect_input

    run = read_run(bag)
    cold = time.perf_counter() - t0
    warm = _median_s(lambda: read_run(bag), args.repeat)
    insp = _median_s(lambda: inspect_input(bag), args.repeat)
    base = _median_s(lambda: _baseline(bag), args.repeat)
    n = sum(len(s) for s in run.streams().values())
    print(f"husky_outdoor_ros1.bag: {n} messages ({len(run.imu)} imu, {len(run.wheel_odom)} odom,")
    print(f"  {len(run.gnss)} fix), {bag.stat().st_size / 1e6:.1f} MB")
    print(f"read into a Run, first in process (imports included): {cold:.3f} s")
    print(f"read into a Run, warm (median of {args.repeat}):          {warm:.3f} s")
    print(f"inspect (read + every topic's bag times), warm:      {insp:.3f} s")
    print(f"baseline: rosbags deserialize-every-message loop:   {base:.3f} s")
    print(f"furrow read / baseline: {warm / base:.2f}")
    if args.stereo:
        _stereo(max(1, args.repeat // 2))
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())} (2 cores shared)")


if __name__ == "__main__":
    main()
