"""Travel reduction on a simulated vehicle that does not share the estimator's assumptions.

furrow.sim's realism (on by default): each side's zero-condition rolling radius r0 lies below
the config's undeformed 0.165 m by the tyre's deflection (1 %, sides 0.3 % apart, varying
with load and sinkage), the stereo rig's true baseline is 0.2 % off the calibration in the bag
and its disparity has an offset, and the motor currents carry the drivetrain's losses. For
each seed: the ``reference`` preset (straight legs and gentle turns on concrete, RTK GNSS) is
calibrated with ``furrow calibrate`` (with its RTK, and once with VO alone), and the four
``train-*`` presets (the paper's terrains) are smoothed calibrated (with and without their RTK
GNSS) and uncalibrated. Figures, against the simulator's truth (sim_truth.json, the ground
truth's travel_reduction):

- calibration with RTK: r0 per side minus the truth (% of r), |error| < 2 sigma on how many
  seeds; from VO alone: the wheel/VO ratio (1 + lambda) / (1 + rho) minus the truth's; the
  rig's disparity offset (furrow calibrate's two VO passes: estimated, then held for lambda);
- the VO scale error per terrain: (1 + lambda) x the field VO's path over the truth's - 1,
  with the VO holding the calibration's offset (as the calibrated runs do) and estimating
  its own (as before it was calibrated);
- travel reduction per terrain (each train run is one terrain: its travel-weighted mean),
  mean absolute error in percentage points: calibrated with RTK, calibrated without GNSS,
  uncalibrated (with its bias: about the radius error) and whether its 2-sigma covers the
  truth; the class order pooled over seeds and each neighbouring pair's separation in sigmas
  of the difference (statistical: the calibration's share cancels between runs calibrated the
  same way);
- per keyframe, calibrated with RTK: the truth within 2 sigma;
- fr_net (f_r net of the calibrated drivetrain loss) per terrain against the simulator's true
  motion resistance.

Rendering and VO are cached apart (``--cache``, default $TMPDIR/furrow_calibration_sim;
/work/cache/calibration_sim on the shared machine): the renders under ``renders/``, the VO under
``vo/`` keyed by its settings and code, so a change of the VO re-runs it on the kept frames.

Run: ``.venv/bin/python bench/calibration_sim.py [--seeds 1-10] [--resolution 320x240]
[--leg-m 30] [--train-duration S]`` (``--leg-m``: the reference's straight legs, its U-turns a
third of that, driven at 1 m/s below 20 m; ``--train-duration``: the training runs cut;
``--train``: some of the training presets; ``--quick``: seed 1 at 160x120, 10 m legs, 8 s of
dirt road and of ploughed)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import pickle
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import cache_dir, parse_args

# the graph settings for furrow.sim's sensors, as bench/graph_sim.py uses them
from graph_sim import sim_graph_config  # noqa: E402  (bench/ is on sys.path when run)

from furrow.config import CalibrationConfig, FurrowConfig
from furrow.graph import RelativeMotions, build_problem, smooth
from furrow.streams import Run

TRAIN = ("train-dirt-road", "train-unploughed", "train-gravel", "train-ploughed")
"""The paper's terrains in its order of slip (0.21 / 0.29 / 0.41 / 0.57 %)."""


def shortened(route: str, leg_m: float | None):
    """The preset ``route`` with its straight legs ``leg_m`` long and its U-turns a third of
    that (the reference preset: 30 and 10 m), driven at twice the speed when shorter than 20
    m (a calibration needs 20 m of straight travel in all: fewer frames to render), or the
    preset itself when ``leg_m`` is None."""
    from furrow.sim import load_route

    r = load_route(route)
    if leg_m is None:
        return route
    segs = [
        s.model_copy(update={"length_m": leg_m / 3 if abs(s.turn_deg) >= 90 else leg_m})
        for s in r.segments
    ]
    speed = r.speed_m_s * (2.0 if leg_m < 20.0 else 1.0)
    return r.model_copy(update={"segments": segs, "speed_m_s": speed})


def simulated(
    route: str,
    seed: int,
    resolution: tuple[int, int],
    leg_m: float | None = None,
    duration_s: float | None = None,
) -> dict[str, Any]:
    """A run's streams (images dropped) and the simulator's truth, made without images
    (seconds), so a change of the simulator's wheel or current models does not need a new
    rendering; :func:`with_vo` adds its VO. ``leg_m``: see :func:`shortened`; ``duration_s``
    cuts the run."""
    from furrow.sim.simulate import build_run

    route = shortened(route, leg_m)
    sim = build_run(route, seed, duration_s, resolution, images=False)
    return {
        "run": dataclasses.replace(sim.run, stereo=None),  # the images are not kept
        "truth": sim.truth,
        "config": sim.config,
        "built": (route, seed, duration_s, resolution),
    }


def with_vo(d: dict[str, Any], cache: Path, vo_config: Any = None) -> dict[str, Any]:
    """``d`` (:func:`simulated`) with its VO under ``vo_config`` (default the simulator's
    config; a held offset, say). The rendered frames are cached (``cache/renders``,
    :func:`_render_cache.cached_stereo`) and so is the VO, keyed by its settings and code
    (:func:`_render_cache.vo_code_key`)."""
    from _render_cache import cached_stereo, render_key, vo_code_key

    from furrow.estimation.vo import run_vo
    from furrow.sim.simulate import build_run

    route, seed, duration_s, resolution = d["built"]
    vo_cfg = d["config"].vo if vo_config is None else vo_config
    key = render_key(route, seed, resolution, duration_s)
    path = cache / "vo" / f"{key}_vo{vo_code_key(vo_cfg)}.pkl"
    out = dict(d)
    if path.is_file():
        with open(path, "rb") as f:
            out.update(pickle.load(f))
        return out
    t0 = time.perf_counter()
    sim_img = build_run(route, seed, duration_s, resolution, images=True)
    stereo = cached_stereo(sim_img, route, seed, resolution, duration_s, cache)
    vo = run_vo(stereo, vo_cfg)
    got = {
        "vo_result": vo,
        "vo": RelativeMotions.from_vo_result(vo),
        "seconds": time.perf_counter() - t0,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        pickle.dump(got, f)
    os.replace(tmp, path)
    out.update(got)
    return out


def true_vo_scale(d: dict[str, Any]) -> float:
    """lambda of the run's VO: the true path length over the VO's (body positions at the VO
    keyframes), minus 1."""
    vo = d["vo_result"]
    cfg = d["config"]
    p_vo = vo.T_world_body(cfg.sensors.T_body_cam())[:, :3, 3]
    gt = d["run"].ground_truth
    t = vo.t_ns.astype(float)
    p_gt = np.column_stack([np.interp(t, gt.t_ns.astype(float), c) for c in gt.position_xyz_m.T])
    ok = np.ones(len(t) - 1, bool)
    seg = np.asarray(vo.segment)
    ok &= seg[1:] == seg[:-1]
    l_vo = np.linalg.norm(np.diff(p_vo, axis=0), axis=1)[ok].sum()
    l_gt = np.linalg.norm(np.diff(p_gt, axis=0), axis=1)[ok].sum()
    return float(l_gt / l_vo - 1.0)


def run_truth(res, run: Run) -> tuple[float, np.ndarray]:
    """The truth's travel reduction, travel-weighted as the estimate's, and per keyframe."""
    gt = run.ground_truth
    s = np.interp(res.t_ns.astype(float), gt.t_ns.astype(float), gt.slip)
    w = np.abs(res.wheel_travel_m)
    return float(w @ s / w.sum()), s


def smooth_one(d: dict[str, Any], cfg: FurrowConfig, gnss: bool):
    c = cfg.model_copy(deep=True)
    c.graph.use_gnss = gnss
    return smooth(build_problem(d["run"], c, d["vo"]), c)


def fr_net_figures(d: dict[str, Any], res, cfg: FurrowConfig) -> tuple[float, float, float]:
    """(mean fr_net, mean fr, true f_r) over the run's valid patches."""
    from furrow.features.proprio import VehicleStates, proprio_feature_table

    tab = proprio_feature_table(d["run"], cfg, VehicleStates.from_smoothed(res))
    gt = d["run"].ground_truth
    fr_true = float(np.mean(gt.extra["f_r"])) if "f_r" in gt.extra else float("nan")
    ok = tab["valid_proprio"].to_numpy(bool)
    net = float(np.nanmean(tab.loc[ok, "fr_net"])) if "fr_net" in tab else float("nan")
    return net, float(np.nanmean(tab.loc[ok, "fr"])), fr_true


def print_order(g, train, seeds, what: str) -> None:
    """The paper's class order pooled over the seeds, each neighbouring pair's separation in
    sigmas of the difference (statistical: the calibration's share cancels between runs
    calibrated the same way), and how many seeds have every pair in order and > 2 sigma."""
    means = [g[g["route"] == r]["tr"].mean() for r in train]
    stats = [
        np.sqrt((g[g["route"] == r]["stat"] ** 2).sum()) / max(len(g[g["route"] == r]), 1)
        for r in train
    ]
    order = all(means[i] < means[i + 1] for i in range(len(train) - 1))
    print(
        f"\npaper's order (pooled over {len(seeds)} seeds, calibrated, {what}): "
        f"{'yes' if order else 'NO'}"
    )
    for i in range(len(train) - 1):
        diff = means[i + 1] - means[i]
        sig = math.hypot(stats[i], stats[i + 1])
        print(
            f"  {train[i]} -> {train[i + 1]}: {100 * diff:+.3f} pp = {diff / sig:.1f} sigma of the "
            "difference (target > 2)"
        )
    per_seed_ok = 0
    for seed in seeds:
        gs = g[g["seed"] == seed].set_index("route").loc[list(train)]
        per_seed_ok += all(
            gs["tr"].iloc[i + 1] - gs["tr"].iloc[i]
            > 2 * math.hypot(gs["stat"].iloc[i], gs["stat"].iloc[i + 1])
            for i in range(len(train) - 1)
        )
    n_pairs = len(train) - 1
    print(f"  per seed, all {n_pairs} pairs in order and > 2 sigma: {per_seed_ok} of {len(seeds)}")


def parse_seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-10")
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--cache", default=str(cache_dir("furrow_calibration_sim")))
    ap.add_argument("--leg-m", type=float, default=None, help="the reference's straight legs")
    ap.add_argument("--train-duration", type=float, default=None, help="cut the training runs")
    ap.add_argument("--train", default=",".join(TRAIN), help="training presets, in slip order")
    quick = {
        "seeds": "1",
        "resolution": "160x120",
        "leg_m": 10.0,
        "train_duration": 8.0,
        "train": "train-dirt-road,train-ploughed",
    }
    args = parse_args(ap, quick)
    train = args.train.split(",")
    from furrow.jobs.calibrate import calibrate
    from furrow.jobs.simulate import parse_resolution

    res_px = parse_resolution(args.resolution)
    cache = Path(args.cache)
    seeds = parse_seeds(args.seeds)
    rows: list[dict[str, Any]] = []
    cal_rows = []
    kf_cover = []
    vo_rows: list[dict[str, Any]] = []
    for seed in seeds:
        t0 = time.perf_counter()
        # furrow calibrate's two VO passes (jobs.calibrate._rig_disparity_offset), each cached:
        # the offset estimated, then held at the estimate for lambda
        ref_run = simulated("reference", seed, res_px, leg_m=args.leg_m)
        ref_est = with_vo(ref_run, cache)
        offset = float(ref_est["vo_result"].disparity_offset_px)
        ref = with_vo(ref_run, cache, ref_run["config"].vo.held_at(offset))
        cfg0 = sim_graph_config(ref["config"])
        truth = ref["truth"]
        r = truth.r_undeformed_m
        cal = calibrate([ref["run"]], cfg0, vo_results=[ref["vo_result"]]).calibration
        C = np.asarray(cal.covariance)
        sd = np.sqrt(np.diag(C))
        e_l = cal.rolling_radius_left_m / truth.r0_left_m - 1.0
        e_r = cal.rolling_radius_right_m / truth.r0_right_m - 1.0
        lam_true = true_vo_scale(ref)
        rho_true = 0.5 * (truth.r0_left_m + truth.r0_right_m) / r - 1.0
        q_true = (1 + lam_true) / (1 + rho_true)
        no_gnss = Run(
            name=ref["run"].name,
            wheels=ref["run"].wheels,
            imu=ref["run"].imu,
            ground_truth=ref["run"].ground_truth,
            label=ref["run"].label,
        )
        cal_vo = calibrate([no_gnss], cfg0, vo_results=[ref["vo_result"]]).calibration
        q_vo = (1 + cal_vo.vo_scale) / (1 + 0.0) if cal_vo.vo_scale is not None else float("nan")
        cal_rows.append(
            {
                "seed": seed,
                "err_left": e_l,
                "err_right": e_r,
                "sd_left": sd[0] * r / truth.r0_left_m,
                "sd_right": sd[1] * r / truth.r0_right_m,
                "lambda": cal.vo_scale,
                "lambda_true": lam_true,
                "lambda_sd": sd[2],
                "offset": cal.disparity_offset_px,
                "offset_true": -truth.disparity_offset_px,
                "ratio_err_vo_only": q_vo / q_true - 1.0,
                "track": cal.effective_track_m,
            }
        )
        print(
            f"seed {seed}: r0 error left {100 * e_l:+.4f} % (sigma {100 * sd[0]:.4f} %), right "
            f"{100 * e_r:+.4f} % ({100 * sd[1]:.4f} %); lambda {100 * (cal.vo_scale or 0):+.3f} % "
            f"(true {100 * lam_true:+.3f} %, sigma {100 * sd[2]:.3f} %); VO-alone ratio error "
            f"{100 * (q_vo / q_true - 1):+.4f} %; track {cal.effective_track_m}; disparity "
            f"offset {offset:+.4f} px (true {-truth.disparity_offset_px:+.4f})",
            flush=True,
        )
        cfg_cal = cfg0.model_copy(deep=True)
        cfg_cal.calibration = cal
        cfg_unc = cfg0.model_copy(deep=True)
        cfg_unc.calibration = CalibrationConfig()
        for route in train:
            # the uncalibrated runs' VO estimates its offset; the calibrated ones' holds the
            # calibration's (CalibrationConfig.vo_settings, as furrow run does)
            d_run = simulated(route, seed, res_px, duration_s=args.train_duration)
            d_unc = with_vo(d_run, cache)
            d_cal = with_vo(d_run, cache, cal.vo_settings(d_run["config"].vo, res_px[0]))
            vo_rows.append(
                {
                    "seed": seed,
                    "route": route,
                    "err": (1 + cal.vo_scale) / (1 + true_vo_scale(d_cal)) - 1.0,
                    "err_own_offset": (1 + cal.vo_scale) / (1 + true_vo_scale(d_unc)) - 1.0,
                }
            )
            for name, cfg, gnss, d in (
                ("cal_rtk", cfg_cal, True, d_cal),
                ("cal_nognss", cfg_cal, False, d_cal),
                ("uncal_rtk", cfg_unc, True, d_unc),
                ("uncal_nognss", cfg_unc, False, d_unc),
            ):
                c = cfg.model_copy(deep=True)
                c.sensors = d["config"].sensors
                c.vo = d["config"].vo
                res = smooth_one(d, c, gnss)
                tr_true, s_true = run_truth(res, d["run"])
                row = {
                    "seed": seed,
                    "route": route,
                    "mode": name,
                    "tr": res.travel_reduction,
                    "tr_true": tr_true,
                    "std": res.travel_reduction_std,
                    "stat": res.travel_reduction_std_stat,
                    "sys": res.travel_reduction_std_sys,
                }
                if name == "cal_rtk":
                    moving = np.abs(res.wheel_travel_m) > 1e-3
                    kf_cover.append(
                        float(
                            np.mean(np.abs(res.slip - s_true)[moving] <= 2 * res.slip_std[moving])
                        )
                    )
                    net, fr, fr_true = fr_net_figures(d, res, c)
                    row.update({"fr_net": net, "fr": fr, "fr_true": fr_true})
                rows.append(row)
        print(f"  seed {seed} done in {time.perf_counter() - t0:.0f} s", flush=True)
    import pandas as pd

    df = pd.DataFrame(rows)
    cr = pd.DataFrame(cal_rows)
    n = len(cr)
    print("\n== calibration with RTK (reference preset) ==")
    for side in ("left", "right"):
        e, s = cr[f"err_{side}"], cr[f"sd_{side}"]
        print(
            f"r0 {side}: |error| max {100 * e.abs().max():.4f} %, "
            f"mean {100 * e.abs().mean():.4f} % "
            f"(target within 0.03 %); within 2 sigma on {(e.abs() < 2 * s).sum()} of {n} seeds "
            f"(target >= 9 of 10); sigma {100 * s.mean():.4f} %"
        )
    print(
        f"VO alone, wheel/VO ratio: |error| max {100 * cr['ratio_err_vo_only'].abs().max():.4f} % "
        "(target within 0.1 %)"
    )
    print(
        "VO scale with RTK: lambda - truth "
        f"{100 * (cr['lambda'] - cr['lambda_true']).abs().max():.4f} "
        f"% max (sigma {100 * cr['lambda_sd'].mean():.4f} %)"
    )
    print(
        "disparity offset: calibrated "
        + " ".join(f"{x:+.3f}" for x in cr["offset"])
        + f" px (true {cr['offset_true'].iloc[0]:+.3f})"
    )
    vr = pd.DataFrame(vo_rows)
    print(
        "\n== VO scale error per terrain: (1 + lambda with RTK) x the VO's path over the truth's "
        "- 1, mean over the seeds (target |error| <= 0.1 %, spread <= 0.1 %) =="
    )
    for col, what in (("err", "offset held at the calibration's"), ("err_own_offset", "own")):
        per = vr.groupby("route")[col].agg(["mean", "min", "max"]).loc[list(train)]
        print(
            f"  {what:>33}: "
            + "  ".join(
                f"{r.removeprefix('train-')} {100 * m:+.3f} % ({100 * lo:+.3f}..{100 * hi:+.3f})"
                for r, (m, lo, hi) in per.iterrows()
            )
            + f"; spread {100 * (per['mean'].max() - per['mean'].min()):.3f} %; rms over the "
            f"runs {100 * float(np.sqrt(np.mean(vr[col] ** 2))):.3f} %"
        )
    print("\n== travel reduction per terrain (each train run's travel-weighted mean) ==")
    df["err"] = df["tr"] - df["tr_true"]
    for mode, target in (
        ("cal_rtk", 0.05),
        ("cal_nognss", 0.1),
        ("uncal_rtk", None),
        ("uncal_nognss", None),
    ):
        g = df[df["mode"] == mode]
        cover = float(np.mean(np.abs(g["err"]) <= 2 * g["std"]))
        line = (
            f"{mode:>13}: MAE {100 * g['err'].abs().mean():.3f} pp, "
            f"bias {100 * g['err'].mean():+.3f} "
            f"pp, 2-sigma covers {100 * cover:.0f} % (sigma {100 * g['std'].mean():.3f} %: stat "
            f"{100 * g['stat'].mean():.3f}, sys {100 * g['sys'].mean():.3f})"
        )
        if target is not None:
            line += f" (target MAE <= {target} pp)"
        print(line)
        for route in train:
            gr = g[g["route"] == route]
            print(
                f"    {route:<17} est {100 * gr['tr'].mean():.3f} %  "
                f"true {100 * gr['tr_true'].mean():.3f} %"
                f"  MAE {100 * gr['err'].abs().mean():.3f} pp"
            )
    for mode, what in (("cal_rtk", "with RTK"), ("cal_nognss", "without GNSS")):
        print_order(df[df["mode"] == mode], train, seeds, what)
    g = df[df["mode"] == "cal_rtk"]
    print(
        "\nper keyframe, calibrated with RTK: truth within 2 sigma for "
        f"{100 * np.mean(kf_cover):.1f} % "
        f"(runs {100 * min(kf_cover):.1f}-{100 * max(kf_cover):.1f} %; target 90-99 %)"
    )
    print("\n== fr_net (net of the calibrated drivetrain loss) against the true f_r ==")
    for route in train:
        gr = g[g["route"] == route]
        rel = (gr["fr_net"] / gr["fr_true"] - 1.0).abs().mean()
        print(
            f"  {route:<17} fr_net {gr['fr_net'].mean():.4f}  fr (gross) {gr['fr'].mean():.4f}  "
            f"true {gr['fr_true'].mean():.4f}  |rel. error| {100 * rel:.1f} % (target <= 10 %)"
        )


if __name__ == "__main__":
    main()
