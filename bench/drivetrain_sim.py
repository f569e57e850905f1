"""Drivetrain losses: the real Husky's current on concrete against the simulator's (issue 14).

The six real Vulpi CONCRETE runs (../shared/data/vulpi_husky/CONCRETE, ``pro_N.csv``:
time, velL, velR (m/s, omega r), curL, curR (A, one motor per side) at 15 Hz) are cut to
steady straight driving (|velL - velR| < 3 cm/s, |dv/dt| < 0.2 m/s^2, v > 5 cm/s) and binned by
wheel speed. Printed:

- the fit behind the simulator's defaults (``SimSettings.drivetrain_*``): per side, a straight
  line of the side current against the wheel rate omega = v / r, minus the rolling-resistance
  current the simulator already draws on concrete (f_r of the catalogue's ``concrete``, W/4
  per wheel, Eq. 12-13), beside the defaults;
- per speed bin and side: the real mean current, the simulated side current (the sum of the
  side's two wheel joints) of a straight concrete run driven at the bin's mean speed, and the
  relative difference (target: within 15 %);
- with ``drivetrain_losses: false``: the simulated current of before (Eq. 13 alone).

Run: ``.venv/bin/python bench/drivetrain_sim.py [--data DIR] [--seed 1]`` (``--data``: the
CONCRETE folder, default FURROW_DATA/vulpi_husky/CONCRETE; ``--quick`` is the same run: four
12 m simulations without images take seconds)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from _common import parse_args, real_data

from furrow.config import VehicleConfig
from furrow.sim import SimSettings, build_run, default_catalogue

BINS_M_S = ((0.2, 0.4), (0.4, 0.7))  # the runs were driven at two speeds: 0.30 and 0.57 m/s


def real_samples(folder: Path) -> pd.DataFrame:
    """Steady straight samples of every ``pro_N.csv``: run, side, speed v (m/s), current (A)."""
    rows = []
    for f in sorted(folder.glob("pro_*.csv")):
        d = pd.read_csv(f)
        t = d["time"].to_numpy()
        straight = np.abs(d["velL"] - d["velR"]).to_numpy() < 0.03
        for side in "LR":
            v = d[f"vel{side}"].to_numpy()
            ok = straight & (np.abs(np.gradient(v, t)) < 0.2) & (v > 0.05)
            rows.append(
                pd.DataFrame({"run": f.stem, "side": side, "v": v[ok], "i": d[f"cur{side}"][ok]})
            )
    return pd.concat(rows, ignore_index=True)


def simulated_side_current(speed_m_s: float, seed: int, **settings) -> tuple[float, float]:
    """Mean side current (left, right; A) at cruise on a straight 12 m concrete route."""
    route = {
        "name": "concrete-straight",
        "segments": [{"terrain": "concrete", "length_m": 12.0}],
        "speed_m_s": speed_m_s,
        "undulation": {"slope_deg": 0.3},
        "settings": settings,
    }
    sim = build_run(route, seed=seed, images=False)
    w, truth = sim.run.wheels, sim.run.ground_truth
    speed = np.interp(w.t_ns, truth.t_ns, truth.extra["speed"])
    accel = np.gradient(speed, w.t_ns * 1e-9)
    ok = (speed > 0.8 * speed_m_s) & (np.abs(accel) < 0.05)
    left = w.current_a[ok][:, :2].sum(1).mean()
    right = w.current_a[ok][:, 2:].sum(1).mean()
    return float(left), float(right)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="the real CONCRETE runs' folder")
    ap.add_argument("--seed", type=int, default=1)
    args = parse_args(ap, {})
    data = args.data or real_data("vulpi_husky", "CONCRETE")

    veh = VehicleConfig()
    r = veh.wheel_radius_m
    s = SimSettings()
    f_r = default_catalogue()["concrete"].motion_resistance.mean
    rolling_side = 2 * f_r * r * veh.weight_n / 4 / (veh.gear_ratio * veh.torque_constant_nm_a)
    real = real_samples(data)

    print(f"real CONCRETE runs: {real['run'].nunique()}, steady straight samples per side:")
    print(f"  {real.groupby('side').size().to_dict()}")
    print(f"rolling resistance on concrete (f_r {f_r}): {rolling_side:.3f} A per side")
    print("fit I_side = I_0 + c_v omega (omega = v / r), rolling resistance removed:")
    for k, side in enumerate("LR"):
        x = real[real["side"] == side]
        a = np.column_stack([np.ones(len(x)), x["v"] / r])
        (i0, cv), *_ = np.linalg.lstsq(a, x["i"].to_numpy(), rcond=None)
        print(
            f"  {side}: I_0 {i0 - rolling_side:.3f} A, c_v {cv:.4f} A/(rad/s)   "
            f"(defaults {s.drivetrain_noload_current_a[k]:.3f} A, "
            f"{s.drivetrain_viscous_a_per_rad_s[k]:.4f})"
        )

    print()
    print("speed bin (m/s)  side  n    v mean  real I (A)  sim I (A)  rel. diff  sim, losses off")
    worst = 0.0
    for lo, hi in BINS_M_S:
        inside = real[(real["v"] >= lo) & (real["v"] < hi)]
        v_mean = float(inside["v"].mean())
        sim_on = simulated_side_current(v_mean, args.seed)
        sim_off = simulated_side_current(v_mean, args.seed, drivetrain_losses=False)
        for k, side in enumerate("LR"):
            x = inside[inside["side"] == side]
            real_i = float(x["i"].mean())
            rel = sim_on[k] / real_i - 1
            worst = max(worst, abs(rel))
            print(
                f"  {lo:.1f}-{hi:.1f}         {side}    {len(x):<4d} {x['v'].mean():.3f}   "
                f"{real_i:8.3f}   {sim_on[k]:8.3f}   {100 * rel:+6.1f} %   {sim_off[k]:8.3f}"
            )
    print(f"largest |relative difference|: {100 * worst:.1f} % (target: within 15 %)")


if __name__ == "__main__":
    main()
