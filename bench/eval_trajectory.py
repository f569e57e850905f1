"""Time furrow.metrics.trajectory against evo (the reference implementation) on one synthetic run.

    .venv/bin/python bench/eval_trajectory.py [N_POSES] [--quick]

Prints seconds for association + SE(3) alignment + APE + RPE (1 frame) with furrow and with
evo, the ratio, furrow's KITTI drift time, and the largest difference between the two APE and
RPE RMSEs (they must agree to rounding). evo is GPL-3: it is imported here and in tests only.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _common import parse_args
from scipy.spatial.transform import Rotation

from furrow.io.trajectory import Trajectory
from furrow.metrics.trajectory import ape, associate, kitti_drift, rpe


def _run(n: int, seed: int = 0) -> tuple[Trajectory, Trajectory]:
    rng = np.random.default_rng(seed)
    dt = 1 / 8.5
    t = np.arange(n) * dt
    yaw = np.cumsum(rng.normal(0, 0.01, n))
    v = 0.5 * np.stack([np.cos(yaw), np.sin(yaw), np.zeros(n)], axis=1)
    p = np.cumsum(v * dt, axis=0)
    ref = Trajectory(
        np.round(t * 1e9).astype(np.int64),
        p,
        Rotation.from_euler("z", yaw[:, None]).as_quat(scalar_first=True),
    )
    est = Trajectory(
        ref.t_ns,
        1.01 * p + np.cumsum(rng.normal(0, 0.002, (n, 3)), axis=0),
        (Rotation.from_rotvec(rng.normal(0, 0.003, (n, 3))) * ref.rotation).as_quat(
            scalar_first=True
        ),
    )
    return est, ref


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n_poses", type=int, nargs="?", default=5000)
    n = parse_args(ap, {"n_poses": 500}).n_poses
    est, ref = _run(n)

    t0 = time.perf_counter()
    e, r = associate(est, ref)
    a = ape(e, r, align="se3")
    p = rpe(e, r, delta=1)
    t_furrow = time.perf_counter() - t0

    t0 = time.perf_counter()
    d = kitti_drift(e, r)
    t_drift = time.perf_counter() - t0

    from evo.core import metrics, sync
    from evo.core.trajectory import PoseTrajectory3D

    def to_evo(tr: Trajectory) -> PoseTrajectory3D:
        return PoseTrajectory3D(
            positions_xyz=np.array(tr.position_xyz_m),
            orientations_quat_wxyz=np.array(tr.quat_wxyz),
            timestamps=np.array(tr.t_s),
        )

    ee, rr = to_evo(est), to_evo(ref)  # conversion not timed
    t0 = time.perf_counter()
    rr, ee = sync.associate_trajectories(rr, ee, max_diff=0.01)
    ee.align(rr)
    m_ape = metrics.APE(metrics.PoseRelation.translation_part)
    m_ape.process_data((rr, ee))
    m_rpe = metrics.RPE(
        metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames
    )
    m_rpe.process_data((rr, ee))
    t_evo = time.perf_counter() - t0

    diff = max(
        abs(a.translation_m.rmse - m_ape.get_statistic(metrics.StatisticsType.rmse)),
        abs(p.translation_m.rmse - m_rpe.get_statistic(metrics.StatisticsType.rmse)),
    )
    print(f"poses: {n}  (path {r.path_length_m():.0f} m)")
    print(f"furrow associate+SE3+APE+RPE: {t_furrow:.3f} s")
    print(f"evo    associate+SE3+APE+RPE: {t_evo:.3f} s  (evo / furrow = {t_evo / t_furrow:.1f}x)")
    print(
        f"furrow KITTI drift ({len(d.segment_lengths_m)} lengths, {d.n_subsequences} sub-seq.): "
        f"{t_drift:.3f} s  -> {d.t_err_pct:.3f} %, {d.r_err_deg_per_m:.5f} deg/m"
    )
    print(f"largest |furrow - evo| RMSE difference: {diff:.3g} m")
    print(f"load average: {os.getloadavg()[0]:.2f} (2 cores)")


if __name__ == "__main__":
    main()
