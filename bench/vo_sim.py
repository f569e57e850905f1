"""furrow's stereo VO on a simulated field run (``furrow.sim``): drift against the simulator's
exact poses and the consistency of the relative motions' covariances (NEES).

The run is rendered in memory on demand (``furrow.sim.build_run``), so nothing is written.
Prints: pairs, keyframes, failures; KITTI-style drift over segment lengths fitted to the path
and the end-point error in % of the distance travelled; the mean and median NEES of the
relative motions (chi-square with 6 degrees of freedom when the covariances are right: mean 6;
issue target: within a factor 2 of 6); per-axis error vs predicted standard deviation; VO time
per pair (rendering excluded) and the machine load.

Run: ``.venv/bin/python bench/vo_sim.py [--route train-dirt-road] [--seed 0]
[--duration S] [--resolution 640x480] [--vo FIELD=VALUE ...]`` (``--quick``: 8 s at
320x240, the smallest size the VO is made for)
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from _common import parse_args

from furrow.config import VOConfig
from furrow.estimation.vo import run_vo
from furrow.estimation.vo_refine import se3_inverse, se3_log
from furrow.io.trajectory import Trajectory
from furrow.metrics.trajectory import end_point_error, kitti_drift, relative_pose_nees


def evaluate(sim, res) -> dict:
    """Figures of a VO result on a SimulatedRun (camera frame, world = first keyframe)."""
    T_bc = sim.config.sensors.T_body_cam()
    kf = res.frame_index
    Twc = np.array([sim.T_world_body(float(sim.camera_t_s[i])) @ T_bc for i in kf])
    idx = {int(k): j for j, k in enumerate(kf)}
    Tt = np.array(
        [
            se3_inverse(Twc[idx[int(kf[m.from_keyframe])]]) @ Twc[idx[int(kf[m.to_keyframe])]]
            for m in res.motions
        ]
    )
    Te = np.array([m.T_from_to for m in res.motions])
    C = np.array([m.cov_6x6 for m in res.motions])
    nees = relative_pose_nees(Te, C, Tt)
    E = np.array([se3_log(se3_inverse(a) @ b) for a, b in zip(Te, Tt, strict=True)])
    ref = Trajectory.from_matrices(res.t_ns, se3_inverse(Twc[0]) @ Twc)
    est = Trajectory.from_matrices(res.t_ns, res.T_world_cam)
    drift = kitti_drift(est, ref)
    end = end_point_error(est, ref)
    return {
        "nees": nees,
        "err_std": E.std(axis=0),
        "pred_std": np.sqrt(np.mean(C[:, range(6), range(6)], axis=0)),
        "drift": drift,
        "end": end,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--route", default="train-dirt-road")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument(
        "--vo",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a VOConfig field (JSON value), e.g. --vo estimate_disparity_offset=true",
    )
    args = parse_args(ap, {"duration": 8.0, "resolution": "320x240"})
    cfg = VOConfig(**{k: json.loads(v) for k, v in (a.split("=", 1) for a in args.vo)})
    from furrow.jobs.simulate import parse_resolution
    from furrow.sim.simulate import build_run

    sim = build_run(args.route, args.seed, args.duration, parse_resolution(args.resolution))
    st = sim.run.stereo
    rate = 1e9 / np.median(np.diff(st.t_ns))
    speed = float(np.median(sim.motion.speed_m_s[sim.motion.speed_m_s > 0.05]))
    print(
        f"simulated {args.route} (seed {args.seed}): {len(st)} pairs at {rate:.1f} Hz, "
        f"{args.resolution}, cruise {speed:.2f} m/s"
    )
    if args.vo:
        print(f"VOConfig overrides: {', '.join(args.vo)}")
    print(f"load average before (1, 5, 15 min): {os.getloadavg()}")
    t0 = time.perf_counter()
    res = run_vo(st, cfg, prefetch=False)
    wall = time.perf_counter() - t0
    print(f"load average after: {os.getloadavg()}")
    m = evaluate(sim, res)
    d, e, n = m["drift"], m["end"], m["nees"]
    print(
        f"\n{len(res)} keyframes, {len(res.motions)} relative motions, {res.n_failed} failed pairs"
    )
    print(
        f"drift over {', '.join(f'{x:g}' for x in d.segment_lengths_m)} m: translation "
        f"{d.t_err_pct:.3f} % (target <= 1.0), rotation {d.r_err_deg_per_m:.4f} deg/m"
    )
    print(
        f"end-point error {e.error_m:.3f} m over {e.path_length_m:.1f} m = {e.error_pct:.3f} % "
        f"of the distance travelled (target <= 1.0)"
    )
    print(
        f"NEES of the relative motions: mean {n.mean:.2f}, median {n.median:.2f}, "
        f"{100 * n.fraction_in_95:.0f} % inside the 95 % bound (target: mean within 3..12)"
    )
    if cfg.estimate_disparity_offset:
        print(
            f"estimated disparity offset at the end: {res.quality[-1].disparity_offset_px:.3f} px"
        )
    axes = ("rot x", "rot y", "rot z", "trans x", "trans y", "trans z")
    print("per axis (camera frame): error std / predicted std")
    for a, es, ps in zip(axes, m["err_std"], m["pred_std"], strict=True):
        unit, k = ("mrad", 1e3) if a.startswith("rot") else ("mm", 1e3)
        print(f"  {a:<8} {es * k:7.3f} / {ps * k:7.3f} {unit}")
    rend = res.timing_s.get("decode", 0.0)
    print(
        f"VO {1000 * (wall - rend) / len(st):.1f} ms/pair without rendering "
        f"(rendering {1000 * rend / len(st):.0f} ms/pair)"
    )


if __name__ == "__main__":
    main()
