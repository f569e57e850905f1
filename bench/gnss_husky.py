"""GNSS on the real Husky bag: are the graph's position sigmas honest against held-out fixes?

../shared/data/rosbags/husky_outdoor_ros1.bag (robot_localization test data, BSD): a Clearpath
Husky, 395 s outdoors, consumer GNSS at 2.5 Hz, IMU with orientation, wheel odometry. The
configuration is bench/graph_husky.py's (the README's: sensors.imu_rpy_deg = (90, 0, -90),
graph.gnss_vertical_sigma_min_m = 50). Every other fix goes into the graph; on the held-out
ones (issue 15, "Done when", real Husky bag):

- NEES (2-D) of each held-out fix: e^T (P_graph + P_fix)^-1 e, e the horizontal difference
  between the fix and the fused antenna position (no alignment: the graph is in the fixes'
  ENU frame), P_graph the graph's marginal position covariance (world frame, interpolated
  linearly between the neighbouring keyframes), P_fix the receiver's NavSatFix covariance
  (as reported; the graph's inflation is a setting of the graph, not of the test).
  Honest sigmas give a mean of 2 (0.5-2x of 2 is the target);
- fused ATE (2-D) against them: bench/graph_husky.py's figure (SE(3) Umeyama aligned) and the
  plain RMSE;
- the slip on straight patches (|mean gyro yaw rate| over the patch at most
  patches.turning_rate_deg_s = 3 deg/s, patches of patches.travel_m along the fused path):
  the share in -5 % .. +15 %, and the share whose 2-sigma interval reaches that band (the
  patch sigma from the joint posterior, the latent constants' prior included).

``--gnss-bias`` sets graph.gnss_bias (the GNSS bias state; ``consumer`` for this receiver);
``--inflation`` and ``--h-floor`` set graph.gnss_covariance_inflation and
graph.gnss_horizontal_sigma_min_m for the graph (the held-out fixes keep their reported
covariance); each pair given runs once.

Run: ``FURROW_DATA=../shared/data .venv/bin/python bench/gnss_husky.py [--inflation 1 4]
[--gnss-bias off consumer] [--quick]`` (``--quick``: the defaults, one graph)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import parse_args, real_data  # noqa: E402
from graph_husky import BAG, husky_config  # noqa: E402

from furrow.graph import smooth_run  # noqa: E402
from furrow.graph.lie import interpolate_poses  # noqa: E402
from furrow.graph.metrics import holdout_position_ate  # noqa: E402
from furrow.io import read_run  # noqa: E402
from furrow.streams import GnssData  # noqa: E402

BAND = (-0.05, 0.15)
"""A Husky driving straight on grass or pavement: travel reduction within -5 % .. +15 %."""


def holdout_nees_2d(res, t_out, p_out, cov_out, lever_arm_m) -> np.ndarray:
    """Per held-out fix: horizontal NEES under graph + receiver covariance (see module doc)."""
    inside = (t_out >= res.t_ns[0]) & (t_out <= res.t_ns[-1])
    t, p, c = t_out[inside], p_out[inside], cov_out[inside]
    T = interpolate_poses(res.t_ns, res.T_world_body, t)
    ant = T[:, :3, 3] + T[:, :3, :3] @ np.asarray(lever_arm_m, float)
    P = res.position_cov_world()
    j = np.clip(np.searchsorted(res.t_ns, t), 1, len(res) - 1)
    a = ((t - res.t_ns[j - 1]) / np.maximum(res.t_ns[j] - res.t_ns[j - 1], 1))[:, None, None]
    Pg = (1 - a) * P[j - 1] + a * P[j]
    S = Pg[:, :2, :2] + c[:, :2, :2]
    e = (p - ant)[:, :2]
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(S), e)


def straight_patch_slip(res, run, cfg) -> dict[str, float]:
    """Patch slip (mean over its keyframes) and its joint-posterior sigma on straight patches."""
    step = np.linalg.norm(np.diff(res.position_xyz_m[:, :2], axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(step)])
    pid = np.floor(dist / cfg.patches.travel_m).astype(int)
    n_p = int(pid.max())  # the last, partial patch left out
    gyro = run.imu.gyro_rad_s @ cfg.sensors.R_body_imu().T
    t_imu = run.imu.t_ns
    rows = []
    combos = []
    for p in range(n_p):
        idx = np.flatnonzero(pid == p)
        if idx.size == 0:
            continue
        t0, t1 = res.t_ns[idx[0]], res.t_ns[min(idx[-1] + 1, len(res) - 1)]
        sel = (t_imu >= t0) & (t_imu < t1)
        rate = np.degrees(gyro[sel, 2].mean()) if sel.any() else np.nan
        rows.append((float(res.slip[idx].mean()), rate))
        combos.append((idx, np.full(idx.size, 1.0 / idx.size)))
    slip = np.array([r[0] for r in rows])
    rate = np.array([r[1] for r in rows])
    sd = res.slip_weighted_sum_std(combos)
    sd = np.full(slip.size, np.nan) if sd is None else np.asarray(sd)
    straight = np.abs(rate) <= cfg.patches.turning_rate_deg_s
    s, d = slip[straight], sd[straight]
    in_band = (s >= BAND[0]) & (s <= BAND[1])
    reaches = (s + 2 * d >= BAND[0]) & (s - 2 * d <= BAND[1])
    return {
        "patches": int(slip.size),
        "straight_patches": int(straight.sum()),
        "straight_in_band": float(in_band.mean()),
        "straight_in_band_or_2sigma_reaches": float((in_band | reaches).mean()),
        "straight_abs_slip_lt_5pct": float((np.abs(s) < 0.05).mean()),
        "straight_abs_slip_lt_15pct": float((np.abs(s) < 0.15).mean()),
        "straight_slip_p5_p50_p95": tuple(float(v) for v in np.percentile(s, [5, 50, 95])),
        "straight_sigma_median": float(np.nanmedian(d)),
        "corr_slip_abs_yaw_rate": float(np.corrcoef(slip, np.abs(rate))[0, 1]),
    }


def run_once(
    data_root: Path, inflation: float, h_floor: float, gnss_bias: str = "off"
) -> dict[str, object]:
    cfg = husky_config()
    cfg.graph.gnss_bias = gnss_bias
    cfg.graph.gnss_covariance_inflation = inflation
    cfg.graph.gnss_horizontal_sigma_min_m = h_floor
    run = read_run(data_root / BAG, cfg)
    g = run.gnss
    assert g is not None
    used = np.arange(len(g)) % 2 == 0
    g_in = GnssData(g.t_ns[used], g.position_enu_m[used], g.cov_3x3[used], g.origin_lla)
    t0 = time.perf_counter()
    res = smooth_run(run, cfg, vo=None, gnss=g_in)
    out: dict[str, object] = {"smooth_s": time.perf_counter() - t0, "keyframes": len(res)}
    t_out, p_out, c_out = g.t_ns[~used], g.position_enu_m[~used], g.cov_3x3[~used]
    nees = holdout_nees_2d(res, t_out, p_out, c_out, cfg.sensors.gnss_lever_arm_m)
    out["nees2d_mean"] = float(nees.mean())
    out["nees2d_median"] = float(np.median(nees))
    out["nees2d_share_within_chi2_95"] = float((nees <= 5.991).mean())
    out["ate2d_fused_aligned_m"] = holdout_position_ate(res.t_ns, res.T_world_body, t_out, p_out, 2)
    T = interpolate_poses(res.t_ns, res.T_world_body, t_out)
    out["rmse2d_fused_m"] = float(np.sqrt(np.mean(np.sum((T[:, :2, 3] - p_out[:, :2]) ** 2, 1))))
    out["fix_reported_sigma_h_rms_m"] = float(np.sqrt(np.mean(c_out[:, [0, 1], [0, 1]])))
    out["converged"] = bool(res.stats.get("converged"))
    for k in ("gnss_bias_rms_h_m", "gnss_bias_rms_v_m"):
        if k in res.stats:
            out[k] = float(res.stats[k])
    out["travel_reduction"] = float(res.travel_reduction)
    out["travel_reduction_std"] = float(res.travel_reduction_std or np.nan)
    out.update(straight_patch_slip(res, run, cfg))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inflation", type=float, nargs="+", default=[1.0])
    ap.add_argument("--h-floor", type=float, nargs="+", default=[0.0])
    ap.add_argument("--gnss-bias", nargs="+", default=["off"], help="graph.gnss_bias values")
    args = parse_args(ap, {})
    root = real_data(BAG).parents[1]
    print(f"load average before: {os.getloadavg()}")
    for bias in args.gnss_bias:
        for inflation in args.inflation:
            for h_floor in args.h_floor:
                r = run_once(root, inflation, h_floor, bias)
                print(
                    f"\n== graph.gnss_bias {bias}, gnss_covariance_inflation {inflation}, "
                    f"horizontal floor {h_floor} m"
                )
                for k, v in r.items():
                    if isinstance(v, float):
                        print(f"  {k:<38}{v:.4g}")
                    else:
                        print(f"  {k:<38}{v}")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
