"""PnP with RANSAC for furrow's stereo VO: pycolmap LO-RANSAC vs OpenCV solvePnPRansac.

Three comparisons, same machine, same run (the machine is shared: the load is printed):

1. synthetic 3D-2D problems with known pose (KITTI-like intrinsics, 0.3 px noise, 0-50 %
   outliers): rotation / translation error of the PnP pose alone, inlier recall, time;
2. the real KITTI stereo excerpt: every frame's PnP problem as the VO builds it (keyframe
   points, KLT tracks), pose against the ground-truth motion, time;
3. the whole VO on KITTI with each method: KITTI drift, end-point error, PnP stage time.

Run: ``.venv/bin/python bench/pnp_compare.py [--data ../shared/data] [--trials 200] [--pairs N]``
(``--quick``: 20 synthetic trials, the first 18 KITTI pairs)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import numpy as np
from _common import data_default, parse_args, real_data

from furrow.config import VOConfig
from furrow.estimation import vo as vo_mod
from furrow.estimation.vo import run_vo
from furrow.estimation.vo_pnp import solve_pnp_ransac
from furrow.estimation.vo_refine import StereoIntrinsics, se3_exp, se3_inverse, se3_log
from furrow.io import read_run
from furrow.io.trajectory import Trajectory
from furrow.metrics.trajectory import end_point_error, kitti_drift

METHODS = ("pycolmap", "opencv")


def _errors(T_est, T_true):
    e = se3_log(se3_inverse(T_est) @ T_true)
    return np.degrees(np.linalg.norm(e[:3])), np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])


def synthetic(rng: np.random.Generator, trials: int = 200) -> None:
    K = StereoIntrinsics(707.09, 707.09, 601.89, 183.11, 0.537)
    print("1. synthetic PnP (400 points, 0.3 px noise), medians over", trials, "trials")
    print(f"{'outliers':>8} {'method':>9} {'rot deg':>9} {'trans mm':>9} {'recall':>7} {'ms':>6}")
    for frac in (0.0, 0.2, 0.5):
        rows = {m: [] for m in METHODS}
        for _ in range(trials):
            n = 400
            X = np.column_stack(
                [rng.uniform(-15, 15, n), rng.uniform(-3, 2, n), rng.uniform(4, 60, n)]
            )
            T = se3_exp(np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 2), 1.2])
            P = (X - T[:3, 3]) @ T[:3, :3]
            uv = np.column_stack([K.fx * P[:, 0] / P[:, 2] + K.cx, K.fy * P[:, 1] / P[:, 2] + K.cy])
            uv += rng.normal(0, 0.3, uv.shape)
            bad = rng.random(n) < frac
            uv[bad] += rng.uniform(-40, 40, (bad.sum(), 2))
            for m in METHODS:
                t0 = time.perf_counter()
                r = solve_pnp_ransac(X, uv, K, method=m, threshold_px=2.0, max_iterations=200)
                dt = time.perf_counter() - t0
                if r.T_ref_cur is None:
                    rows[m].append((np.inf, np.inf, 0.0, dt))
                    continue
                er, et = _errors(r.T_ref_cur, T)
                recall = r.inliers[~bad].mean()
                rows[m].append((er, et * 1000, recall, dt * 1000))
        for m in METHODS:
            a = np.median(np.array(rows[m]), axis=0)
            print(f"{frac:>8.0%} {m:>9} {a[0]:>9.4f} {a[1]:>9.2f} {a[2]:>7.3f} {a[3]:>6.2f}")


def kitti_pnp_only(run, T_gt: np.ndarray) -> None:
    """Capture the VO's PnP problems (once, with the default method) and solve each with both."""
    problems = []
    orig = vo_mod.solve_pnp_ransac

    def capture(X, uv, K, **kw):
        problems.append((X.copy(), uv.copy(), K))
        return orig(X, uv, K, **kw)

    vo_mod.solve_pnp_ransac = capture
    try:
        res = run_vo(run.stereo, VOConfig())
    finally:
        vo_mod.solve_pnp_ransac = orig
    # every pair is a keyframe on this excerpt: problem i is frame i -> i+1
    assert len(res) == len(run.stereo)
    print(f"\n2. KITTI PnP problems from the VO ({len(problems)} frames), pose vs ground truth")
    print(f"{'method':>9} {'rot deg med':>12} {'trans mm med':>13} {'inliers':>8} {'ms':>6}")
    for m in METHODS:
        out = []
        for i, (X, uv, K) in enumerate(problems):
            t0 = time.perf_counter()
            r = solve_pnp_ransac(X, uv, K, method=m, threshold_px=2.0, max_iterations=200)
            dt = (time.perf_counter() - t0) * 1000
            er, et = _errors(r.T_ref_cur, se3_inverse(T_gt[i]) @ T_gt[i + 1])
            out.append((er, et * 1000, r.inliers.sum(), dt))
        a = np.median(np.array(out), axis=0)
        print(f"{m:>9} {a[0]:>12.4f} {a[1]:>13.2f} {a[2]:>8.0f} {a[3]:>6.2f}")


def kitti_vo(run, gt: Trajectory) -> None:
    print("\n3. whole VO on KITTI with each PnP method")
    print(
        f"{'method':>9} {'t_err %':>8} {'r_err deg/m':>12} {'end m':>7} "
        f"{'PnP ms/pair':>12} {'pairs/s':>8}"
    )
    for m in METHODS:
        t0 = time.perf_counter()
        res = run_vo(run.stereo, VOConfig(pnp=m))
        wall = time.perf_counter() - t0
        est = Trajectory.from_matrices(res.t_ns, res.T_world_cam)
        ref = gt.select(np.searchsorted(gt.t_ns, res.t_ns))
        d = kitti_drift(est, ref)
        e = end_point_error(est, ref)
        n = len(res.quality)
        print(
            f"{m:>9} {d.t_err_pct:>8.3f} {d.r_err_deg_per_m:>12.5f} {e.error_m:>7.3f} "
            f"{1000 * res.timing_s['pnp'] / n:>12.2f} {n / wall:>8.1f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=data_default(), help="default: FURROW_DATA")
    ap.add_argument("--trials", type=int, default=200, help="synthetic problems per outlier rate")
    ap.add_argument("--pairs", type=int, default=0, help="the first N KITTI pairs only (0: all)")
    args = parse_args(ap, {"trials": 20, "pairs": 18})
    folder = real_data("kitti_stereo_seq1", root=args.data)
    print(f"load average (1, 5, 15 min): {os.getloadavg()}")
    synthetic(np.random.default_rng(0), args.trials)
    run = read_run(folder)
    gt = Trajectory.from_ground_truth(run.ground_truth)
    if 0 < args.pairs < len(run.stereo):
        t_ns = run.stereo.t_ns[: args.pairs]
        run = dataclasses.replace(run, stereo=dataclasses.replace(run.stereo, t_ns=t_ns))
        gt = gt.select(slice(0, args.pairs))
    kitti_pnp_only(run, gt.T_world_body)
    kitti_vo(run, gt)
    print(f"\nload average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
