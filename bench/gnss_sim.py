"""The graph on simulated runs under each GNSS profile: position NEES, slip coverage, ATE.

Issue 15, "Done when", simulated runs: for each profile (``rtk``, ``sbas``, ``consumer``:
furrow.sim.settings.GNSS_PROFILES), route (``mixed``, ``high-slip``, ``olive-grove``) and
seed, furrow.sim simulates the run without images (proprioception, GNSS, truth), VO steps
are made from the truth with the noise of furrow's stereo VO on the simulated images
(furrow.graph.simeval.vo_from_truth: 0.1 % of the step), and the batch smoother fuses VO,
encoders, IMU and the fixes (graph settings of bench/graph_sim.py for the simulator's
sensors). Figures against the simulator's truth:

- position NEES mean (3 dof) of the fused keyframes under the graph's marginal covariance
  (as furrow run's ``truth.nees_position_mean``; target 1.5-6);
- the share of keyframes whose true travel reduction is within 2 sigma (target 90-99 %);
- fused ATE (SE(3)-aligned) against the ATE of the fixes alone (their RMSE against the true
  antenna positions; target fused <= 0.5x) and the VO-only ATE (target fused <= it).

``--gnss-bias match`` gives the graph the GNSS bias state of the simulated receiver class
(graph.gnss_bias = the profile); ``off`` (default) treats the fixes as white noise.

Run: ``.venv/bin/python bench/gnss_sim.py [--profiles rtk,sbas,consumer] [--seeds 1,2,3]
[--gnss-bias match]`` (``--quick``: rtk on mixed, seed 1)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import parse_args  # noqa: E402
from graph_sim import sim_graph_config  # noqa: E402

from furrow.config import FurrowConfig  # noqa: E402
from furrow.graph import smooth_run  # noqa: E402
from furrow.graph.api import evaluate_against_truth, nees_blocks  # noqa: E402
from furrow.graph.simeval import vo_from_truth  # noqa: E402
from furrow.sim import build_run, load_route  # noqa: E402


def gnss_ate(run, lever_arm_m) -> float:
    """RMSE (m, 3-D) of the fixes against the true antenna positions."""
    from furrow.graph.lie import interpolate_poses
    from furrow.io.trajectory import Trajectory

    g, gt = run.gnss, run.ground_truth
    Tq = interpolate_poses(gt.t_ns, Trajectory.from_ground_truth(gt).T_world_body, g.t_ns)
    ant = Tq[:, :3, 3] + Tq[:, :3, :3] @ np.asarray(lever_arm_m, float)
    return float(np.sqrt(np.mean(np.sum((g.position_enu_m - ant) ** 2, axis=1))))


def evaluate(profile: str, route: str, seed: int, gnss_bias: str = "off") -> dict[str, float]:
    r = load_route(route)
    r = r.model_copy(update={"settings": r.settings.with_gnss_profile(profile)})
    sim = build_run(r, seed=seed, images=False)
    cfg = sim_graph_config(FurrowConfig())
    cfg.graph.gnss_bias = profile if gnss_bias == "match" else gnss_bias
    vo = vo_from_truth(sim.run, cfg, np.random.default_rng(seed))
    t0 = time.perf_counter()
    res = smooth_run(sim.run, cfg, vo=vo)
    m = evaluate_against_truth(res, sim.run)
    return {
        "keyframes": len(res),
        "smooth_s": time.perf_counter() - t0,
        "nees_position_mean": nees_blocks(res, sim.run)["nees_position_mean"],
        "slip_within_2sigma": float(m.get("slip_within_2sigma", np.nan)),
        "ate_fused_m": float(m["ate_fused_m"]),
        "ate_vo_m": float(m.get("ate_vo_m", np.nan)),
        "ate_gnss_m": gnss_ate(sim.run, sim.config.sensors.gnss_lever_arm_m),
        "converged": float(bool(res.stats.get("converged"))),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", default="rtk,sbas,consumer")
    ap.add_argument("--routes", default="mixed,high-slip,olive-grove")
    ap.add_argument("--seeds", default="1")
    ap.add_argument(
        "--gnss-bias",
        default="off",
        help="graph.gnss_bias: off, a receiver class, or match (the simulated profile's)",
    )
    args = parse_args(ap, {"profiles": "rtk", "routes": "mixed"})
    print(f"graph.gnss_bias: {args.gnss_bias}")
    print(f"load average before: {os.getloadavg()}")
    cols = (
        "nees_position_mean",
        "slip_within_2sigma",
        "ate_fused_m",
        "ate_gnss_m",
        "ate_vo_m",
        "converged",
        "smooth_s",
    )
    print(f"{'profile':<9}{'route':<12}{'seed':>5}" + "".join(f"{c[:14]:>15}" for c in cols))
    for profile in args.profiles.split(","):
        for route in args.routes.split(","):
            for seed in map(int, args.seeds.split(",")):
                r = evaluate(profile, route, seed, args.gnss_bias)
                print(
                    f"{profile:<9}{route:<12}{seed:>5}" + "".join(f"{r[c]:15.4g}" for c in cols),
                    flush=True,
                )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
