"""Motion resistance on undulating ground: load compensation (paper Fig. 9, issue 6).

A simulated single-terrain run on undulating ground (default: the ``olive-grove`` preset,
unploughed soil, 3.5 deg RMS ground slope, turns and one stop; the paper's Fig. 8 drive) is
smoothed by the factor graph (encoders, IMU, GNSS; no images, since f_r needs none) and cut
into 0.7 m patches (``proprio_feature_table`` on the graph's states). Printed: the std of the
per-patch f_r across the run's valid patches for

- ``fr_uncomp``: F_z = W/4 per wheel (the paper's grey curve);
- ``fr_paper``: the loads of Eqs. 18-21 at the graph's roll and pitch (the black curve);
- ``fr_extended``: those loads, and the force m f_x that grade and acceleration take from the
  traction removed with the low-passed longitudinal specific force (furrow's default);
- the free body of the paper's Fig. 7 with the grade term (diagnosis, computed here): the
  quasi-static balance of Eq. 17, where the wheels carry F^V_x = W sin(theta) as well as the
  rolling resistance, i.e. f_r = (tau k_t sum I / r + W sin(theta)) / sum F_z with theta the
  graph's pitch (positive nose down);
- the truth: the patch means of the simulator's f_r (its own along-path variation, 10 % of
  the class mean: the floor any compensation can reach).

Target (issue 6): the paper's compensation cuts the std by >= 50 %. The cut of each variant
is printed against ``fr_uncomp``, with the pitch and roll std of the run, and the share of
patches whose f_r is within 5 % of the truth (the features target of the issue).

Run: ``.venv/bin/python bench/load_compensation.py [--route olive-grove] [--seeds 1,2,3]``
(``--quick``: seed 1)
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

import numpy as np
from _common import parse_args

from furrow.config import FurrowConfig
from furrow.estimation.load import motion_resistance, wheel_loads
from furrow.features.proprio import (
    VehicleStates,
    grouped_stats,
    patch_index,
    proprio_feature_table,
)

VARIANTS = ("fr_uncomp", "fr_paper", "fr_extended", "fr_free_body", "fr_true")


@dataclass
class CompensationResult:
    """Per-patch f_r of each variant (valid patches only) and the run's tilt spread."""

    fr: dict[str, np.ndarray]
    pitch_std_deg: float
    roll_std_deg: float
    n_patches: int
    seconds: float

    def within(self, name: str, tol: float = 0.05) -> float:
        """Fraction of patches with f_r within ``tol`` (relative) of the truth."""
        return float(np.mean(np.abs(self.fr[name] / self.fr["fr_true"] - 1.0) <= tol))

    def std(self, name: str) -> float:
        return float(np.std(self.fr[name]))

    def cut(self, name: str) -> float:
        """Fractional reduction of the std of ``name`` against ``fr_uncomp``."""
        return 1.0 - self.std(name) / self.std("fr_uncomp")


def free_body_fr(run, smoothed, table, cfg: FurrowConfig) -> np.ndarray:
    """Per-patch f_r of the quasi-static free body with the grade term (see the docstring)."""
    veh = cfg.vehicle
    w = run.wheels
    tilt = smoothed.interpolate(w.t_ns)["rpy_rad"]
    loads = wheel_loads(tilt[:, 0], tilt[:, 1], veh).sum(axis=1)
    current = w.current_a.sum(axis=1)
    per_amp = veh.gear_ratio * veh.torque_constant_nm_a / veh.wheel_radius_m
    traction = per_amp * current + veh.weight_n * np.sin(tilt[:, 1])
    fr = motion_resistance(traction / per_amp, loads, veh)
    bounds = np.r_[table["t_start_ns"].to_numpy(np.int64), table["t_end_ns"].to_numpy()[-1]]
    return grouped_stats(fr, patch_index(w.t_ns, bounds), len(table))["mean"]


def compensation_run(route: str = "olive-grove", seed: int = 1) -> CompensationResult:
    """Simulate ``route`` without images, smooth it, and collect the f_r variants."""
    from furrow.graph import smooth_run
    from furrow.sim import build_run

    t0 = time.perf_counter()
    sim = build_run(route, seed=seed, images=False)
    cfg = sim.config
    run = sim.run
    smoothed = smooth_run(run, cfg)
    table = proprio_feature_table(run, cfg, VehicleStates.from_smoothed(smoothed))
    gt = run.ground_truth
    bounds = np.r_[table["t_start_ns"].to_numpy(np.int64), table["t_end_ns"].to_numpy()[-1]]
    truth = grouped_stats(gt.extra["f_r"], patch_index(gt.t_ns, bounds), len(table))["mean"]
    free = free_body_fr(run, smoothed, table, cfg)
    ok = table["valid_proprio"].to_numpy(bool) & np.isfinite(truth)
    fr = {name: table[name].to_numpy(float)[ok] for name in VARIANTS[:3]}
    fr["fr_free_body"], fr["fr_true"] = free[ok], truth[ok]
    moving = gt.extra["speed"] > 0.1
    return CompensationResult(
        fr=fr,
        pitch_std_deg=float(np.degrees(np.std(gt.extra["pitch"][moving]))),
        roll_std_deg=float(np.degrees(np.std(gt.extra["roll"][moving]))),
        n_patches=int(ok.sum()),
        seconds=time.perf_counter() - t0,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--route", default="olive-grove")
    ap.add_argument("--seeds", default="1,2,3")
    args = parse_args(ap, {"seeds": "1"})
    print(f"load average at start (1, 5, 15 min): {os.getloadavg()}")
    cuts: dict[str, list[float]] = {v: [] for v in VARIANTS[1:]}
    for seed in (int(s) for s in args.seeds.split(",")):
        r = compensation_run(args.route, seed)
        print(
            f"\n{args.route} seed {seed}: {r.n_patches} patches, pitch std "
            f"{r.pitch_std_deg:.2f} deg, roll std {r.roll_std_deg:.2f} deg ({r.seconds:.1f} s)"
        )
        print(f"  {'variant':<14} {'mean':>7} {'std':>8} {'cut vs uncomp':>14} {'within 5 %':>11}")
        for name in VARIANTS:
            cut = "" if name == "fr_uncomp" else f"{100 * r.cut(name):13.1f}%"
            print(
                f"  {name:<14} {np.mean(r.fr[name]):7.4f} {r.std(name):8.5f} {cut:>14} "
                f"{100 * r.within(name):10.1f}%"
            )
            if name != "fr_uncomp":
                cuts[name].append(r.cut(name))
    print("\nmean cut of the std across patches over the seeds (target for fr_paper: >= 50 %):")
    for name, c in cuts.items():
        print(
            f"  {name:<14} {100 * np.mean(c):6.1f} %  (seeds: "
            f"{', '.join(f'{100 * x:.1f}' for x in c)})"
        )
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
