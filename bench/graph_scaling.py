"""Batch smoothing time against the number of keyframes, with and without the wheel-slip factors.

Synthetic runs (furrow.graph.synthetic: 8.5 Hz VO keyframes, 100 Hz IMU with orientation,
50 Hz encoders) of N = 1,000 / 5,000 / 30,600 keyframes (30,600 = one hour at 8.5 Hz).
For each N, in the same process:

- fused: furrow's batch optimiser (Python-driven Gauss-Newton, wheel-slip Jacobians in numpy
  appended as JacobianFactors, sequential elimination in time order) on the prebuilt graph;
  also the whole ``batch_smooth`` (graph assembly, optimisation, slip marginals), and
  ``smooth`` as ``furrow smooth`` runs it by default (``graph.slip_process =
  "level_adaptive"``: a first pass, then the warm-started pass with the adapted slip walk);
- baseline: the same graph without the wheel-slip and wheel-count factors (VO, attitude,
  priors, random walks; all native), optimised (a) by GTSAM's C++ Levenberg-Marquardt and (b)
  by the same Python Gauss-Newton loop, from the same start except the counted and step travel
  (which only the wheel factors measure), set where the baseline graph has its optimum.

With ``--gnss-hz``, the same sizes with GNSS fixes: the default smoother with the VO's scale
estimated (``graph.vo_scale``) against without it.

Run: ``.venv/bin/python bench/graph_scaling.py [--sizes 1000,5000,30600] [--gnss-hz 5]``
(``--quick``: N = 1,000 only, with GNSS at 5 Hz)
"""

from __future__ import annotations

import argparse
import os
import time

import gtsam
import numpy as np
from _common import parse_args

from furrow.config import FurrowConfig
from furrow.graph import batch_smooth, build_problem
from furrow.graph.factors import WheelSlipBlock, WheelSlipMeasurements, extract_state
from furrow.graph.keys import Z_COUNT, Z_TRAVEL
from furrow.graph.smoothers import gauss_newton, smooth
from furrow.graph.synthetic import synthetic_run


def _empty_block() -> WheelSlipBlock:
    e = np.zeros(0)
    return WheelSlipBlock(
        WheelSlipMeasurements(
            e.astype(int), e.astype(int), e, np.zeros((0, 3, 3)), e, np.zeros((0, 6)), e, e, e
        )
    )


def bench(n_kf: int, cfg: FurrowConfig) -> dict[str, float]:
    t0 = time.perf_counter()
    syn = synthetic_run(n_kf / 8.5 + 0.05, seed=7, terrain="mixed")
    t_syn = time.perf_counter() - t0
    t0 = time.perf_counter()
    problem = build_problem(syn.run, cfg, syn.vo)
    t_build = time.perf_counter() - t0
    n = len(problem)

    kf = np.arange(n)
    gc = cfg.graph
    # the graph the batch smoother optimises: the latent constants (rolling radii; the VO
    # scale, not estimated without GNSS) held at their prior mean, as batch_smooth does
    opt = problem.with_fixed_radius()
    graph = opt.graph()
    # the baselines' graph: without the wheel-slip factors and the (native) wheel-count ones
    native = opt.graph(exclude=("wheel_count",))
    block = WheelSlipBlock(opt.wheel)

    # fused: the batch smoother's optimiser on the prebuilt graph (as the baselines below)
    values0 = opt.values()
    t0 = time.perf_counter()
    values, st_f = gauss_newton(graph, block, values0, kf, gc.max_iterations, gc.relative_tolerance)
    t_fused = time.perf_counter() - t0
    slip = extract_state(values)[1][:, 0]

    # the baselines' start: the counted and step travel (Z's last two components), which only
    # the wheel factors measure, start where the graph without them has its optimum (the
    # first count and step, held by the random walk), so that no baseline spends iterations
    # moving variables it has no measurement of
    z_native = problem.initial_z.copy()
    z_native[:, Z_COUNT] = problem.initial_z[0, Z_COUNT]
    z_native[:, Z_TRAVEL] = problem.initial_z[0, Z_TRAVEL]

    # baseline (a): the graph without the wheel-slip factors, GTSAM's C++ LM
    values0 = opt.values(z=z_native)
    t0 = time.perf_counter()
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(gc.relative_tolerance)
    params.setMaxIterations(gc.max_iterations)
    lm = gtsam.LevenbergMarquardtOptimizer(native, values0, params)
    lm.optimize()
    t_lm = time.perf_counter() - t0
    it_lm = lm.iterations()

    # baseline (b): the same graph through the same Python Gauss-Newton loop
    values0 = opt.values(z=z_native)
    t0 = time.perf_counter()
    _, st_n = gauss_newton(
        native, _empty_block(), values0, kf, gc.max_iterations, gc.relative_tolerance
    )
    t_gn = time.perf_counter() - t0

    # the whole batch smoother (graph assembly, optimisation, slip marginals)
    cfg_slip = cfg.model_copy(deep=True)
    cfg_slip.graph.covariances = "slip"
    t0 = time.perf_counter()
    res_s = batch_smooth(problem, cfg_slip)
    t_full = time.perf_counter() - t0
    # what furrow smooth runs by default: graph.slip_process = "level_adaptive", i.e. a first
    # pass (no covariances), then the warm-started second pass with the adapted slip walk
    cfg_opt = cfg.model_copy(deep=True)
    cfg_opt.graph.covariances = "none"
    t0 = time.perf_counter()
    smooth(problem, cfg_opt)
    t_smooth_opt = time.perf_counter() - t0
    t0 = time.perf_counter()
    res_a = smooth(problem, cfg_slip)
    t_smooth = time.perf_counter() - t0
    slip_rmse = float(np.sqrt(np.mean((slip - syn.slip_true) ** 2)))
    return {
        "smooth_s": t_smooth,
        "smooth_opt_s": t_smooth_opt,
        "smooth_slip_rmse": float(np.sqrt(np.mean((res_a.slip - syn.slip_true) ** 2))),
        "N": n,
        "synth_s": t_syn,
        "build_s": t_build,
        "fused_s": t_fused,
        "fused_iters": st_f.iterations,
        "batch_smooth_s": t_full,
        "marginals_s": res_s.stats["marginals_s"],
        "native_lm_s": t_lm,
        "native_lm_iters": it_lm,
        "native_gn_s": t_gn,
        "native_gn_iters": st_n.iterations,
        "slip_rmse": slip_rmse,
    }


def bench_vo_scale(n_kf: int, cfg: FurrowConfig, gnss_hz: float) -> dict[str, float]:
    """The default smoother (optimisation only) on a run with GNSS, with the VO's scale
    estimated (``graph.vo_scale = "with_gnss"``, the VO factors in the Python block) and
    without (``off``, the VO factors native)."""
    syn = synthetic_run(n_kf / 8.5 + 0.05, seed=7, terrain="mixed", gnss_hz=gnss_hz)
    out: dict[str, float] = {}
    for mode in ("off", "with_gnss"):
        c = cfg.model_copy(deep=True)
        c.graph.covariances = "none"
        c.graph.vo_scale = mode
        problem = build_problem(syn.run, c, syn.vo)
        t0 = time.perf_counter()
        smooth(problem, c)
        out[mode] = time.perf_counter() - t0
        out["N"] = len(problem)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,5000,30600")
    ap.add_argument(
        "--gnss-hz",
        type=float,
        default=0.0,
        help="also time the VO-scale estimate on runs with GNSS at this rate (0: skip)",
    )
    args = parse_args(ap, {"sizes": "1000", "gnss_hz": 5.0})
    cfg = FurrowConfig()
    print(f"load average before: {os.getloadavg()}")
    rows = [bench(int(s), cfg) for s in args.sizes.split(",")]
    head = (
        f"{'N':>7} {'fused s':>8} {'it':>3} {'batch_smooth s':>14} {'native LM s':>11} {'it':>3} "
        f"{'native GN s':>11} {'it':>3} {'fused/LM':>8} {'fused/GN':>8} {'us/kf/it':>8} "
        f"{'build s':>7} {'slip rmse':>9}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['N']:7d} {r['fused_s']:8.2f} {r['fused_iters']:3d} "
            f"{r['batch_smooth_s']:14.2f} {r['native_lm_s']:11.2f} "
            f"{r['native_lm_iters']:3d} {r['native_gn_s']:11.2f} {r['native_gn_iters']:3d} "
            f"{r['fused_s'] / r['native_lm_s']:8.2f} {r['fused_s'] / r['native_gn_s']:8.2f} "
            f"{1e6 * r['fused_s'] / r['N'] / r['fused_iters']:8.1f} {r['build_s']:7.2f} "
            f"{r['slip_rmse']:9.4f}"
        )
    print("\ndefault smoother (level-adaptive slip walk: two passes):")
    for r in rows:
        print(
            f"{r['N']:7d} optimisation (both passes) {r['smooth_opt_s']:6.2f} s = "
            f"{r['smooth_opt_s'] / r['native_lm_s']:.2f} x native LM; with the slip marginals "
            f"{r['smooth_s']:6.2f} s ({1e6 * r['smooth_s'] / r['N']:.0f} us/kf); slip rmse "
            f"{r['smooth_slip_rmse']:.4f} (run-wide walk {r['slip_rmse']:.4f})"
        )
    if args.gnss_hz > 0:
        print(f"\nwith GNSS at {args.gnss_hz:g} Hz, default smoother (optimisation only):")
        for size in args.sizes.split(","):
            r = bench_vo_scale(int(size), cfg, args.gnss_hz)
            print(
                f"{int(r['N']):7d} VO scale estimated {r['with_gnss']:6.2f} s, not estimated "
                f"{r['off']:6.2f} s ({r['with_gnss'] / r['off']:.2f} x)"
            )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
