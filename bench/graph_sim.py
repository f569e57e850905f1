"""The graph on furrow's simulated runs with real stereo VO: slip, its sigma, ATE, VO gaps.

For each route (``mixed``, ``high-slip``) and seed: furrow.sim renders the run (images,
IMU, encoders, GNSS, ground truth), furrow.estimation.vo runs on the images, and the batch
smoother fuses VO, encoders and IMU, once without and once with the log's GNSS fixes (RTK
grade: 1.4 cm horizontal; the graph uses them whenever ``graph.use_gnss`` and the log has
them, and with them estimates the VO's scale, ``graph.vo_scale``). Figures, all against the
simulator's ground truth:

- per-patch slip RMSE (0.7 m patches of true distance) of the smoothed slip and of the naive
  1 - d_vo / d_wheel (VO displacement over wheel travel per patch, VO positions at the patch
  ends interpolated between VO frames by wheel travel), on patches VO covers; the same with
  the run-wide slip random walk alone (``graph.slip_process = "random_walk"``) beside it;
  and, as a yardstick, the naive series smoothed by a random walk across patches whose
  weight is chosen in hindsight against the truth (with and without its mean error removed):
  what pooling patches could at best do with the naive estimate's errors;
- boundary lag: patches after each terrain boundary until the per-patch estimate is within a
  quarter of the step of the new level (and stays so for 3 patches);
- calibration: fraction of keyframe intervals whose true slip is within +-2 sigma;
- ATE (SE(3)-aligned RMSE) of the fused, VO-only and wheel-only trajectories;
- 30 % of the VO steps dropped in 2-s blocks (blocks 1, 4, 7 of every 10): fused ATE against
  the full-VO fused ATE, the median slip sigma inside and outside the gaps, and per terrain
  the length error of the fused displacement over a gap beside the error an estimator would
  make that knew the true slip at both ends of the gap and interpolated it;
- a sweep with VO steps made from the truth with white noise of 0.1-2 % of the step (no GNSS,
  no images): how the per-patch ratio depends on the naive estimate's noise.

The VO results are cached (``--cache``, default /tmp/furrow_graph_sim) because rendering and
VO take minutes. The graph's sensor noises are set to the simulator's IMU
(furrow.sim.settings: gyro 0.03 deg/s/sqrt(Hz), orientation errors 0.2 deg).

Run: ``.venv/bin/python bench/graph_sim.py [--routes mixed,high-slip] [--seeds 1]
[--resolution 640x480] [--duration S]`` (``--quick``: the first 10 s of mixed at 320x240, the
sweep at one noise)
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import cache_dir, parse_args

from furrow.config import FurrowConfig
from furrow.graph import RelativeMotions, build_problem, smooth
from furrow.graph.api import evaluate_against_truth
from furrow.graph.simeval import (
    drop_frames_in_blocks,
    gap_travel_errors,
    hindsight_smoothed_naive,
    lost_spans,
    path_length_errors,
    slip_figures,
    vo_from_truth,
)
from furrow.streams import Run

VO_COV_SCALE = float(os.environ.get("FURROW_VO_COV_SCALE", "1.0"))
"""Multiplier of furrow's VO covariances (FURROW_VO_COV_SCALE; see the report for its NEES)."""


def sim_graph_config(base: FurrowConfig) -> FurrowConfig:
    """The graph settings for furrow.sim's sensors (its IMU and encoder specs)."""
    cfg = base.model_copy(deep=True)
    g = cfg.graph
    g.gyro_noise_rad_s_sqrt_hz = math.radians(0.03) * 1.5  # sim density, with margin
    g.attitude_sigma_deg = 0.3  # sim orientation errors: 0.2 deg, correlated over 10 s
    g.attitude_correlation_s = 10.0
    g.wheel_travel_sigma_frac = 0.0005  # furrow.sim's encoder rate noise, with margin
    g.wheel_count_jitter_s = 0.001  # its latch jitter (78,000 pulses/m encoders)
    g.wheel_sigma_floor_m = 0.0005
    g.vo_covariance_scale = VO_COV_SCALE
    return cfg


def simulate_with_vo(
    route: str,
    seed: int,
    cache: Path,
    resolution: tuple[int, int] = (640, 480),
    duration_s: float | None = None,
) -> dict[str, Any]:
    """Simulated run (images dropped after VO) and its VO steps, cached on disk."""
    size = "" if resolution == (640, 480) else f"_{resolution[0]}x{resolution[1]}"
    cut = "" if duration_s is None else f"_{duration_s:g}s"
    path = cache / f"{route}_{seed}{size}{cut}.pkl"
    if path.is_file():
        with open(path, "rb") as f:
            return pickle.load(f)
    from furrow.estimation.vo import run_vo
    from furrow.sim.simulate import build_run

    t0 = time.perf_counter()
    sim = build_run(route, seed=seed, duration_s=duration_s, resolution=resolution, images=True)
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    vo = run_vo(sim.run.stereo, sim.config.vo)
    t_vo = time.perf_counter() - t0
    r = sim.run
    out = {
        "run": Run(
            name=r.name,
            wheels=r.wheels,
            imu=r.imu,
            gnss=r.gnss,
            wheel_odom=r.wheel_odom,
            ground_truth=r.ground_truth,
        ),
        "vo": RelativeMotions.from_vo_result(vo),
        "config": sim.config,
        "n_frames": len(sim.run.stereo),
        "vo_failed": vo.n_failed,
        "sim_s": t_sim,
        "vo_s": t_vo,
    }
    cache.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(out, f)
    return out


def _figures(run: Run, vo: RelativeMotions, cfg: FurrowConfig) -> dict[str, Any]:
    """Every figure of one graph configuration on one run."""
    t0 = time.perf_counter()
    res = smooth(build_problem(run, cfg, vo), cfg)
    out: dict[str, Any] = {"keyframes": len(res), "graph_s": time.perf_counter() - t0}
    out.update(evaluate_against_truth(res, run))
    fig = slip_figures(res, run, vo, cfg)
    arrays = ("patch_truth", "patch_fused", "patch_naive")
    out.update({k: v for k, v in fig.items() if k not in arrays})
    out["path_length"] = path_length_errors(res, run)
    out["vo_scale"] = res.stats.get("vo_scale")
    out["vo_scale_std"] = res.stats.get("vo_scale_std")
    out["hindsight"] = hindsight_smoothed_naive(fig["patch_truth"], fig["patch_naive"])
    out["hindsight_debiased"] = hindsight_smoothed_naive(
        fig["patch_truth"], fig["patch_naive"], debias=True
    )
    # the same with the run-wide random walk alone (graph.slip_process = "random_walk")
    rw_cfg = cfg.model_copy(deep=True)
    rw_cfg.graph.slip_process = "random_walk"
    rw = smooth(build_problem(run, rw_cfg, vo), rw_cfg)
    f_rw = slip_figures(rw, run, vo, rw_cfg)
    out["rw"] = {
        "patch_ratio": f_rw["patch_ratio"],
        "slip_rmse_keyframe": f_rw["slip_rmse_keyframe"],
        "within_2sigma": f_rw["within_2sigma"],
        "median_sigma": float(np.median(rw.slip_std)),
    }
    out["median_sigma"] = float(np.median(res.slip_std))

    # 30 % of the camera frames dropped in 2-s blocks: a VO step spanning one is lost
    vo_gap, lost = drop_frames_in_blocks(vo)
    res_gap = smooth(build_problem(run, cfg, vo_gap), cfg)
    out["vo_steps_lost_fraction"] = float(lost.sum() / max(vo.valid.sum(), 1))
    out["ate_fused_gaps_m"] = evaluate_against_truth(res_gap, run)["ate_fused_m"]
    lost_span = np.zeros(len(res_gap), bool)
    for i in np.flatnonzero(lost):
        lost_span |= (res_gap.t_ns >= vo.t0_ns[i]) & (res_gap.t_ns < vo.t1_ns[i])
    full_at = np.interp(res_gap.t_ns.astype(float), res.t_ns.astype(float), res.slip_std)
    out["slip_std_lost_steps_gap_run"] = float(np.median(res_gap.slip_std[lost_span]))
    out["slip_std_lost_steps_full_run"] = float(np.median(full_at[lost_span]))
    out["gap_errors"] = gap_travel_errors(res_gap, run, lost_spans(vo, lost))
    return out


def evaluate(route: str, seed: int, cache: Path, base: FurrowConfig, **sim: Any) -> dict[str, Any]:
    """The figures with and without the run's GNSS (furrow.sim logs RTK-grade fixes);
    ``sim``: the resolution and duration of :func:`simulate_with_vo`."""
    data = simulate_with_vo(route, seed, cache, **sim)
    run, vo = data["run"], data["vo"]
    # the simulator's config (vehicle, extrinsics), revalidated: the cache may predate fields
    sim_cfg = FurrowConfig.model_validate(data["config"].model_dump())
    cfg = sim_graph_config(sim_cfg)
    out: dict[str, Any] = {
        "route": route,
        "seed": seed,
        "frames": data["n_frames"],
        "vo_steps": len(vo),
        "vo_failed_frames": data["vo_failed"],
        "vo_s": data["vo_s"],
        "gnss_fixes": 0 if run.gnss is None else len(run.gnss.t_ns),
    }
    for use_gnss in (False, True):
        c = cfg.model_copy(deep=True)
        c.graph.use_gnss = use_gnss
        out["gnss" if use_gnss else "no_gnss"] = _figures(run, vo, c)
    return out


def _print_figures(name: str, r: dict[str, Any]) -> None:
    print(f"-- {name}: {r['keyframes']} keyframes, graph {r['graph_s']:.2f} s")
    h, hd = r["hindsight"], r["hindsight_debiased"]
    print(
        f"per-patch slip RMSE: fused {r['patch_rmse_fused']:.4f}, naive "
        f"{r['patch_rmse_naive']:.4f}, ratio {r['patch_ratio']:.3f} over "
        f"{r['patches']} patches (true slip {r['true_slip_mean']:.4f} +- "
        f"{r['true_slip_patch_std']:.4f}); the naive series smoothed with the random-walk "
        f"weight chosen against the truth (hindsight): {h['ratio']:.3f}, with its mean error "
        f"also removed: {hd['ratio']:.3f}"
    )
    w = r["patch_worst"]
    print(
        f"  median |error| ratio {r['patch_median_ratio']:.3f}; worst naive patch "
        f"{w['patch']}: truth {w['truth']:.4f}, fused {w['fused']:.4f}, naive {w['naive']:.4f}"
    )
    print(
        f"keyframe slip RMSE {r['slip_rmse_keyframe']:.4f}, median sigma "
        f"{r['median_sigma']:.4f}; true slip within +-2 sigma: {100 * r['within_2sigma']:.1f} %"
    )
    rw = r["rw"]
    print(
        f"  run-wide random walk alone: per-patch ratio {rw['patch_ratio']:.3f}, "
        f"keyframe RMSE {rw['slip_rmse_keyframe']:.4f}, median sigma "
        f"{rw['median_sigma']:.4f}, within +-2 sigma {100 * rw['within_2sigma']:.1f} %"
    )
    for b in r["boundaries"]:
        print(
            f"boundary at patch {b['patch']}: step {b['step']:+.4f}, lag {b['lag_patches']} patches"
        )
    print(
        f"ATE fused {r['ate_fused_m']:.3f} m, VO-only {r['ate_vo_m']:.3f} m, wheel-only "
        f"{r['ate_wheel_m']:.3f} m; fused / VO-only {r['ate_fused_m'] / r['ate_vo_m']:.3f}"
    )
    pl = r["path_length"]
    lam = r.get("vo_scale")
    est = (
        f"; the graph's VO scale estimate {100 * lam:+.3f} % +- {100 * r['vo_scale_std']:.3f} %"
        if lam is not None
        else ""
    )
    print(
        f"path length against the true distance: VO-only {100 * pl['vo']:+.3f} %, fused "
        f"{100 * pl['fused']:+.3f} % (a scale error moves the slip by as much){est}"
    )
    print(
        f"30 % of frames dropped in 2-s blocks ({100 * r['vo_steps_lost_fraction']:.0f} % "
        f"of the VO steps lost): fused ATE {r['ate_fused_gaps_m']:.3f} m = "
        f"{r['ate_fused_gaps_m'] / r['ate_fused_m']:.2f} x full-VO; slip sigma (median) "
        f"where steps were lost {r['slip_std_lost_steps_gap_run']:.4f} vs "
        f"{r['slip_std_lost_steps_full_run']:.4f} with them"
    )
    g = r["gap_errors"]
    for lab in np.unique(g["label"]):
        m = g["label"] == lab
        print(
            f"  {m.sum()} gaps on {lab}: length error of the fused displacement over a gap "
            f"{1000 * np.sqrt(np.mean(g['estimate'][m] ** 2)):.1f} mm RMS; with the true slip "
            f"at both ends, interpolated: {1000 * np.sqrt(np.mean(g['interpolated'][m] ** 2)):.1f}"
            " mm RMS"
        )


def _vo_noise_sweep(
    routes: list[str], seeds: list[int], cache: Path, fracs: list[float], **sim: Any
) -> None:
    """Per-patch ratio with VO steps made from the truth at a given noise (no GNSS): how the
    ratio depends on how noisy the naive estimate is."""
    print("\n== VO steps from the truth with white noise (no GNSS): per-patch ratio")
    for route in routes:
        for seed in seeds:
            data = simulate_with_vo(route, seed, cache, **sim)
            run = data["run"]
            cfg = sim_graph_config(FurrowConfig.model_validate(data["config"].model_dump()))
            cfg.graph.use_gnss = False
            for frac in fracs:
                vo = vo_from_truth(run, cfg, np.random.default_rng(seed), trans_sigma_frac=frac)
                res = smooth(build_problem(run, cfg, vo), cfg)
                f = slip_figures(res, run, vo, cfg)
                print(
                    f"{route} seed {seed}, VO noise {100 * frac:.1f} % of the step: ratio "
                    f"{f['patch_ratio']:.3f} (fused {f['patch_rmse_fused']:.4f}, naive "
                    f"{f['patch_rmse_naive']:.4f}), within +-2 sigma "
                    f"{100 * f['within_2sigma']:.1f} %"
                )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--routes", default="mixed,high-slip")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--cache", default=str(cache_dir("furrow_graph_sim")))
    ap.add_argument(
        "--vo-noise",
        default="0.001,0.01,0.02",
        help="fractions of the step for the synthetic-VO sweep ('' skips it)",
    )
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--duration", type=float, default=None, help="cut the routes (s)")
    args = parse_args(
        ap, {"routes": "mixed", "resolution": "320x240", "duration": 10.0, "vo_noise": "0.01"}
    )
    resolution = tuple(int(v) for v in args.resolution.lower().split("x"))
    sim = {"resolution": resolution, "duration_s": args.duration}
    print(f"load average before: {os.getloadavg()}")
    base = FurrowConfig()
    routes = args.routes.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    for route in routes:
        for seed in seeds:
            r = evaluate(route, seed, Path(args.cache), base, **sim)
            print(
                f"\n== {route} seed {seed}: {r['frames']} frames, {r['vo_steps']} VO steps "
                f"({r['vo_failed_frames']} failed frames, VO {r['vo_s']:.0f} s), "
                f"{r['gnss_fixes']} GNSS fixes in the log"
            )
            _print_figures("VO + wheels + IMU (no GNSS)", r["no_gnss"])
            _print_figures("VO + wheels + IMU + GNSS", r["gnss"])
    if args.vo_noise:
        fracs = [float(x) for x in args.vo_noise.split(",")]
        _vo_noise_sweep(routes, seeds, Path(args.cache), fracs, **sim)
    print(f"\nload average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
