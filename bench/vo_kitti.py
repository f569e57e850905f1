"""furrow's stereo VO on the real KITTI excerpt (51 pairs, 1226x370, 60 m): accuracy against the
ground truth, per-stage timing and throughput.

Prints: KITTI drift (translation %, rotation deg/m, the segment lengths used), end-point error,
the estimated disparity offset and the figures without it,
per-stage milliseconds per pair, pairs/s (single process; the machine is shared, so the load
average is printed before and after), and a ground-truth sanity check: the per-frame
rotations of the ground truth against furrow's VO and against an independent monocular
five-point estimate (SIFT + RANSAC essential matrix, no stereo), because the ground truth's
rotation is constant over the first frames of this excerpt.

Run: ``.venv/bin/python bench/vo_kitti.py [--data ../shared/data] [--repeat 3] [--pairs N]
[--set FIELD=VALUE ...]`` (``--pairs``: the first N pairs only; ``--set``: a VO setting, e.g.
``track_affine=false``; ``--quick``: 18 pairs, one timed run, the band check on 6)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import cv2
import numpy as np
from _common import add_vo_set_option, data_default, parse_args, real_data, vo_overrides

from furrow.config import VOConfig
from furrow.estimation.vo import STAGES, run_vo
from furrow.estimation.vo_refine import se3_inverse, so3_log
from furrow.io import read_run
from furrow.io.trajectory import Trajectory
from furrow.metrics.trajectory import end_point_error, kitti_drift, relative_pose_nees

TARGETS = {"t_err_pct": 1.0, "end_point_m": 0.6, "r_err_deg_per_m": 0.01, "pairs_per_s": 20.0}
FIRST = 12
"""The ground truth's rotation is constant over frames 0-11: figures are also given from 12 on."""
SPANS = ((0, 5), (0, 10), (15, 20), (20, 25), (40, 45), (45, 50))
"""Frame spans of the rotation check (those inside the excerpt used)."""


def evaluate(res, gt: Trajectory, first: int = 0) -> dict[str, float]:
    """KITTI drift, end-point error and NEES of the keyframes from keyframe ``first`` on."""
    est = Trajectory.from_matrices(res.t_ns, res.T_world_cam).select(slice(first, None))
    ref = gt.select(np.searchsorted(gt.t_ns, res.t_ns)).select(slice(first, None))
    d = kitti_drift(est, ref)
    e = end_point_error(est, ref)
    Tg = ref.T_world_body
    ms = [m for m in res.motions if m.from_keyframe >= first]
    Tt = np.array(
        [se3_inverse(Tg[m.from_keyframe - first]) @ Tg[m.to_keyframe - first] for m in ms]
    )
    nees = relative_pose_nees(
        np.array([m.T_from_to for m in ms]), np.array([m.cov_6x6 for m in ms]), Tt
    )
    scale = (
        sum(np.linalg.norm(m.T_from_to[:3, 3]) for m in ms)
        / np.linalg.norm(Tt[:, :3, 3], axis=1).sum()
    )
    return {
        "t_err_pct": d.t_err_pct,
        "r_err_deg_per_m": d.r_err_deg_per_m,
        "segments_m": d.segment_lengths_m,
        "end_point_m": e.error_m,
        "path_m": e.path_length_m,
        "nees_mean": nees.mean,
        "nees_median": nees.median,
        "scale_ratio": scale,
    }


def five_point_rotations(stereo, pairs, camera: int = 0) -> dict[tuple[int, int], np.ndarray]:
    """Rotation vectors (deg) of camera motions a->b from SIFT matches and the essential
    matrix of one camera (``camera`` 0 left, 1 right: monocular, independent of the stereo
    calibration's baseline and of furrow's VO; the rectified cameras share their rotation)."""
    sift = cv2.SIFT_create(4000)
    bf = cv2.BFMatcher()
    K = stereo.calibration.K
    out = {}
    for a, b in pairs:
        la, lb = stereo.pair(a)[camera], stereo.pair(b)[camera]
        ka, da = sift.detectAndCompute(la, None)
        kb, db = sift.detectAndCompute(lb, None)
        good = [m for m, n in bf.knnMatch(da, db, k=2) if m.distance < 0.75 * n.distance]
        pa = np.float64([ka[m.queryIdx].pt for m in good])
        pb = np.float64([kb[m.trainIdx].pt for m in good])
        E, mask = cv2.findEssentialMat(pa, pb, K, cv2.RANSAC, 0.999, 0.5)
        _, R, _, _ = cv2.recoverPose(E, pa, pb, K, mask=mask)
        out[(a, b)] = np.degrees(so3_log(R.T))
    return out


def near_far_scale(
    stereo, gt: Trajectory, bands=((35, 1e9), (15, 35), (0, 15)), n_pairs: int = 0
) -> list:
    """Step length / ground-truth step length per disparity band, median over the first
    ``n_pairs`` pairs (0: all), from
    SIFT left-right matches triangulated with the calibration and pycolmap's LO-RANSAC PnP
    into the next left image (shares only the calibration with furrow's VO). A disparity
    offset shows as a ratio growing from near (large disparity) to far points."""
    import pycolmap

    c = stereo.calibration
    fx, cx, cy, base = c.K[0, 0], c.K[0, 2], c.K[1, 2], c.baseline_m
    cam = pycolmap.Camera(
        model="PINHOLE", width=c.width, height=c.height, params=[fx, c.K[1, 1], cx, cy]
    )
    sift, bf = cv2.SIFT_create(5000), cv2.BFMatcher()
    n = len(stereo) if n_pairs <= 0 else min(n_pairs, len(stereo))
    feats = [tuple(sift.detectAndCompute(im, None) for im in stereo.pair(i)) for i in range(n)]
    Tg = gt.T_world_body
    ratios: list[list[float]] = [[] for _ in bands]
    for i in range(n - 1):
        (kl, dl), (kr, dr) = feats[i]
        z, des = [], []
        for m, n in bf.knnMatch(dl, dr, k=2):
            (ul, vl), (ur, vr) = kl[m.queryIdx].pt, kr[m.trainIdx].pt
            if m.distance < 0.7 * n.distance and abs(vl - vr) <= 1.0 and ul - ur >= 3:
                z.append((ul, ul - ur, vl))
                des.append(dl[m.queryIdx])
        z = np.array(z)
        Z = fx * base / z[:, 1]
        X = np.column_stack([(z[:, 0] - cx) * Z / fx, (z[:, 2] - cy) * Z / c.K[1, 1], Z])
        kn, dn = feats[i + 1][0]
        good = [m for m, n in bf.knnMatch(np.array(des), dn, k=2) if m.distance < 0.7 * n.distance]
        q = np.array([m.queryIdx for m in good])
        uv = np.float64([kn[m.trainIdx].pt for m in good])
        step_gt = np.linalg.norm((se3_inverse(Tg[i]) @ Tg[i + 1])[:3, 3])
        for k, (lo, hi) in enumerate(bands):
            sel = (z[q, 1] > lo) & (z[q, 1] <= hi)
            opts = pycolmap.AbsolutePoseEstimationOptions()
            opts.ransac.max_error = 1.0
            out = pycolmap.estimate_and_refine_absolute_pose(uv[sel], X[q][sel], cam, opts)
            if out is not None:
                t = out["cam_from_world"].matrix()[:3, 3]
                ratios[k].append(float(np.linalg.norm(t)) / step_gt)
    return [
        (lo, hi, float(np.median(r)), len(r)) for (lo, hi), r in zip(bands, ratios, strict=True)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=data_default(), help="default: FURROW_DATA")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs (the best is reported)")
    ap.add_argument("--pairs", type=int, default=0, help="the first N pairs only (0: all 51)")
    ap.add_argument(
        "--scale-pairs", type=int, default=0, help="pairs of the disparity-band check (0: all)"
    )
    add_vo_set_option(ap)
    args = parse_args(ap, {"repeat": 1, "pairs": FIRST + 6, "scale_pairs": 6})
    run = read_run(real_data("kitti_stereo_seq1", root=args.data))
    gt = Trajectory.from_ground_truth(run.ground_truth)
    if 0 < args.pairs < len(run.stereo):
        n_pairs = max(args.pairs, FIRST + 6)  # the checks below look at frames 0-11 and 12 on
        run = dataclasses.replace(
            run, stereo=dataclasses.replace(run.stereo, t_ns=run.stereo.t_ns[:n_pairs])
        )
        gt = gt.select(slice(0, n_pairs))
    cfg = VOConfig.model_validate(vo_overrides(args.set))
    w, h = run.stereo.calibration.width, run.stereo.calibration.height
    print(f"KITTI excerpt: {len(run.stereo)} pairs {w}x{h}, {gt.path_length_m():.1f} m")
    print(f"load average before (1, 5, 15 min): {os.getloadavg()}")
    runs = []
    for _ in range(args.repeat):
        for prefetch in (True, False):
            t0, c0 = time.perf_counter(), time.process_time()
            res = run_vo(run.stereo, cfg, prefetch=prefetch)
            runs.append((prefetch, time.perf_counter() - t0, res, time.process_time() - c0))
    load_after = os.getloadavg()
    print(f"load average after: {load_after}")
    best = {p: min((r for r in runs if r[0] == p), key=lambda r: r[1]) for p in (True, False)}
    _, wall, res, cpu = best[False]  # the default: one pair decoded at a time
    n = len(res.quality)

    m = evaluate(res, gt)
    print(f"\naccuracy ({len(res)} keyframes, {res.n_failed} failed pairs)")
    seg = ", ".join(f"{x:g}" for x in m["segments_m"])
    print(f"  KITTI drift, segments {seg} m:")
    print(f"    translation {m['t_err_pct']:.3f} %      (target <= {TARGETS['t_err_pct']})")
    print(
        f"    rotation    {m['r_err_deg_per_m']:.5f} deg/m (target <= {TARGETS['r_err_deg_per_m']})"
    )
    print(
        f"  end-point error {m['end_point_m']:.3f} m of {m['path_m']:.1f} m "
        f"(target <= {TARGETS['end_point_m']})"
    )
    print(f"  path length ratio VO / ground truth {m['scale_ratio']:.4f}")
    offs = np.array([q.disparity_offset_px for q in res.quality])
    if cfg.estimate_disparity_offset:
        print(
            f"  estimated disparity offset: {offs[-1]:.3f} px at the end (frames 10-{n - 1}: "
            f"{offs[10:].min():.3f}..{offs[10:].max():.3f} px)"
        )
    off = run_vo(run.stereo, cfg.model_copy(update={"estimate_disparity_offset": False}))
    mo = evaluate(off, gt)
    print(
        f"  without the disparity-offset estimate: translation {mo['t_err_pct']:.3f} %, rotation "
        f"{mo['r_err_deg_per_m']:.5f} deg/m, end-point {mo['end_point_m']:.3f} m, path ratio "
        f"{mo['scale_ratio']:.4f}"
    )
    print(
        f"  NEES of the relative motions vs ground truth: mean {m['nees_mean']:.0f}, "
        f"median {m['nees_median']:.0f} (6 if covariances and ground truth were exact)"
    )

    print(f"\ntiming per pair (best of {args.repeat} runs, one pair decoded at a time)")
    for s in STAGES:
        print(f"  {s:<9} {1000 * res.timing_s.get(s, 0.0) / n:6.1f} ms")
    print(f"  {'other':<9} {1000 * (wall - sum(res.timing_s.values())) / n:6.1f} ms")
    pf_wall, pf_res = best[True][1], best[True][2]
    print(f"  CPU time {1000 * cpu / n:.1f} ms/pair (all threads): {n / cpu:.1f} pairs per CPU-s")
    print(
        f"  throughput {n / wall:.1f} pairs/s (target >= {TARGETS['pairs_per_s']}); "
        f"{n / pf_wall:.1f} pairs/s with run_vo(prefetch=True) (PNG decoding in a background "
        f"thread, caller waited {1000 * pf_res.timing_s.get('decode_wait', 0.0) / n:.1f} ms/pair)"
    )

    # ground-truth sanity check: constant ground-truth rotation over the first frames
    Tg = gt.T_world_body
    rot_gt = np.degrees([so3_log((se3_inverse(Tg[i]) @ Tg[i + 1])[:3, :3]) for i in range(n - 1)])
    rot_vo = np.degrees([so3_log(mm.T_from_to[:3, :3]) for mm in res.motions])
    spread = np.ptp(rot_gt[:FIRST], axis=0)
    print("\nground-truth check (rotation vectors, deg, camera frame x right, y down, z forward)")
    print(
        f"  GT per-frame rotation, frames 0-{FIRST - 1}: spread (max-min) {np.round(spread, 4)} "
        f"(VO: {np.round(np.ptp(rot_vo[:FIRST], axis=0), 4)})"
    )
    spans = [(a, b) for a, b in SPANS if b < n]
    fp = five_point_rotations(run.stereo, spans)
    fpr = five_point_rotations(run.stereo, spans, camera=1)
    Tv = res.T_world_cam
    print(
        f"  {'frames':>7} {'ground truth':>24} {'5-point left':>24} {'5-point right':>24} "
        f"{'furrow VO':>24}"
    )
    for a, b in spans:
        g = np.degrees(so3_log((se3_inverse(Tg[a]) @ Tg[b])[:3, :3]))
        v = np.degrees(so3_log((se3_inverse(Tv[a]) @ Tv[b])[:3, :3]))
        cols = [g, fp[(a, b)], fpr[(a, b)], v]
        print(
            f"  {a:>3}-{b:<3} " + " ".join(f"{np.array2string(x, precision=3):>24}" for x in cols)
        )

    def heading(T):  # direction of each step in the camera, deg (+ = to the right)
        t = np.array([(se3_inverse(T[i]) @ T[i + 1])[:3, 3] for i in range(len(T) - 1)])
        return np.degrees(np.arctan2(t[:, 0], t[:, 2]))

    hg, hv = heading(Tg), heading(Tv)
    print(
        f"  step direction in the camera (yaw, deg): ground truth frames 0-11 {hg[0]:+.2f} -> "
        f"{hg[11]:+.2f} (turns with its constant rotation), 12-{n - 1} {hg[12:].mean():+.2f} +- "
        f"{hg[12:].std():.2f}; VO 0-11 {hv[:12].mean():+.2f} +- {hv[:12].std():.2f}, 12-{n - 1} "
        f"{hv[12:].mean():+.2f} +- {hv[12:].std():.2f}"
    )
    print("  step length / ground truth by disparity band (SIFT stereo + pycolmap PnP, median):")
    for lo, hi, r, k in near_far_scale(run.stereo, gt, n_pairs=args.scale_pairs):
        band = f"> {lo:g} px" if hi > 1e8 else f"{lo:g}-{hi:g} px"
        print(f"    disparity {band:<10} {r:.4f} ({k} pairs)")
    m12 = evaluate(res, gt, first=FIRST)
    print(
        f"  from frame 12 on ({m12['path_m']:.1f} m, segments "
        f"{', '.join(f'{x:g}' for x in m12['segments_m'])} m): translation "
        f"{m12['t_err_pct']:.3f} %, rotation {m12['r_err_deg_per_m']:.5f} deg/m, end-point "
        f"{m12['end_point_m']:.3f} m"
    )


if __name__ == "__main__":
    main()
