"""The graph on the real Husky bag: GNSS hold-out test and the run's travel reduction.

../shared/data/rosbags/husky_outdoor_ros1.bag (robot_localization test data, BSD): a Clearpath
Husky driven outdoors for 395 s, IMU with orientation (30 Hz), wheel odometry twist (10 Hz),
GNSS (2.5 Hz). Every other GNSS fix goes into the graph (with the IMU and the odometry's
forward speed as omega*r); the others are held out. Each trajectory is interpolated at the
held-out fix times, aligned to them by the same SE(3) Umeyama fit, and its RMSE taken:

- fused: the batch smoother's trajectory;
- wheel + gyro: dead reckoning of the same odometry speed and the IMU gyro (slip 0), the
  graph's own wheel-only trajectory;
- controller odometry: the Husky controller's integrated pose (wheels alone, skid-steer yaw).

The horizontal ATE is the headline: the bag's GNSS altitude wanders by about 40 m over a flat
car park (far beyond its reported 1.8 m sigma), so the graph floors the vertical GNSS sigma
(graph.gnss_vertical_sigma_min_m = 50 m) and 3-D figures measure the altitude noise.
The IMU is mounted y-up: sensors.imu_rpy_deg = (90, 0, -90) (found from the data: gravity
on +y, the y gyro follows the odometry's yaw rate with slope 0.99, the z accelerometer
anti-correlates with the odometry's dV/dt).

Run: ``FURROW_DATA=../shared/data .venv/bin/python bench/graph_husky.py [--quick]`` (the bag
is small: ``--quick`` is the same run)
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from _common import parse_args, real_data
from scipy.spatial.transform import Rotation

from furrow.config import FurrowConfig
from furrow.graph import smooth_run
from furrow.graph.lie import interpolate_poses
from furrow.graph.metrics import holdout_position_ate
from furrow.io import read_run
from furrow.streams import GnssData

BAG = "rosbags/husky_outdoor_ros1.bag"


def husky_config() -> FurrowConfig:
    """The configuration this bag needs (IMU mounting, GNSS altitude floor)."""
    cfg = FurrowConfig()
    cfg.sensors.imu_rpy_deg = (90.0, 0.0, -90.0)
    cfg.graph.gnss_vertical_sigma_min_m = 50.0
    return cfg


def run_husky(data_root: Path) -> dict[str, float]:
    cfg = husky_config()
    run = read_run(data_root / BAG, cfg)
    g = run.gnss
    assert g is not None and run.wheel_odom is not None
    used = np.arange(len(g)) % 2 == 0
    g_in = GnssData(g.t_ns[used], g.position_enu_m[used], g.cov_3x3[used], g.origin_lla)
    t0 = time.perf_counter()
    res = smooth_run(run, cfg, vo=None, gnss=g_in)
    t_smooth = time.perf_counter() - t0
    t_out, p_out = g.t_ns[~used], g.position_enu_m[~used]
    odo = run.wheel_odom
    T_odo = np.tile(np.eye(4), (len(odo), 1, 1))
    T_odo[:, :3, 3] = odo.position_xyz_m
    T_odo[:, :3, :3] = Rotation.from_quat(odo.quat_wxyz, scalar_first=True).as_matrix()
    T_odo = interpolate_poses(odo.t_ns, T_odo, res.t_ns)
    out: dict[str, float] = {
        "keyframes": len(res),
        "gnss_in_graph": int(used.sum()),
        "gnss_held_out": int((~used).sum()),
        "smooth_s": t_smooth,
        "travel_reduction": res.travel_reduction,
        "travel_reduction_std": float(res.travel_reduction_std or np.nan),
        "wheel_travel_m": float(res.stats["wheel_travel_m"]),
        "fused_path_m": float(np.sum(np.linalg.norm(np.diff(res.position_xyz_m, axis=0), axis=1))),
    }
    for name, T in (("fused", res.T_world_body), ("wheel_gyro", res.wheel_only), ("odom", T_odo)):
        out[f"ate2d_{name}_m"] = holdout_position_ate(res.t_ns, T, t_out, p_out, 2)
        out[f"ate3d_{name}_m"] = holdout_position_ate(res.t_ns, T, t_out, p_out, 3)
    # the held-out fixes' own noise: sqrt(2) x the reported horizontal sigma is the floor
    out["holdout_noise_floor_2d_m"] = float(
        np.sqrt(np.mean(g.cov_3x3[~used][:, [0, 1], [0, 1]].sum(1)))
    )
    return out


def main() -> None:
    parse_args(argparse.ArgumentParser(description=__doc__.splitlines()[0]), {})
    root = real_data(BAG).parents[1]
    print(f"load average before: {os.getloadavg()}")
    r = run_husky(root)
    print(
        f"keyframes {r['keyframes']}, GNSS in graph {r['gnss_in_graph']}, held out "
        f"{r['gnss_held_out']}, smoothing {r['smooth_s']:.2f} s"
    )
    print(f"{'trajectory':<22}{'ATE 2-D m':>10}{'ATE 3-D m':>10}")
    for name, label in (
        ("fused", "fused (graph)"),
        ("wheel_gyro", "wheel + gyro DR"),
        ("odom", "controller odometry"),
    ):
        print(f"{label:<22}{r[f'ate2d_{name}_m']:10.3f}{r[f'ate3d_{name}_m']:10.3f}")
    print(
        f"fused / wheel+gyro (2-D): {r['ate2d_fused_m'] / r['ate2d_wheel_gyro_m']:.3f}   "
        f"fused / controller odometry (2-D): {r['ate2d_fused_m'] / r['ate2d_odom_m']:.3f}"
    )
    print(
        f"held-out fixes' own horizontal noise (reported sigma, RMS): "
        f"{r['holdout_noise_floor_2d_m']:.3f} m"
    )
    print(
        f"travel reduction over the run: {100 * r['travel_reduction']:.2f} % "
        f"+- {100 * r['travel_reduction_std']:.2f} % (1 sigma); wheel travel "
        f"{r['wheel_travel_m']:.1f} m, fused path {r['fused_path_m']:.1f} m"
    )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
