"""Does furrow's uncertainty hold by default, for every receiver? NEES per block, slip
coverage, ATE and attitude bias on simulated runs with rendered stereo VO (issue 24, item 6).

For each route (``mixed``, ``parcels``) and seed, furrow.sim renders the run once at 320x240
and furrow's stereo VO runs on the images; both are cached on disk (``--cache``). The images
and every other stream but the fixes do not depend on the receiver: furrow.sim draws each
component from its own random stream (furrow.sim.seeding) and the renderer reads none of the
GNSS settings, so per receiver only the cheap image-free simulation is redone (with
``settings.gnss_profile``: ``rtk``, ``sbas``, ``consumer``; ``none`` drops the fixes) and this
bench checks that its ground truth, IMU and encoders are the rendered run's, byte for byte.
Each cell is smoothed as ``furrow run`` smooths a log: the default FurrowConfig (the
simulator's stereo calibration, as its bag's CameraInfo gives it), ``furrow.graph.smooth_run``,
and the figures of ``metrics.json["truth"]`` (``furrow.graph.api.evaluate_against_truth`` and
``nees_blocks``, which furrow.jobs.run calls). ``--set graph.FIELD=VALUE`` overrides a setting.

Per (route, receiver) cell, pooled over the seeds (keyframe-weighted means; ATE as the root
mean square of the runs' ATEs):

- NEES / dof of the fused keyframes per block: position (3), horizontal position (2), roll
  and pitch (2); 1 is consistent, target 0.5-2;
- slip coverage: the share of keyframes whose true slip is within 2 sigma (target 90-99 %);
- ATE (SE(3)-aligned RMSE, m) fused, VO only, wheel only (target where GNSS is in the
  graph: fused <= VO only);
- mean roll and pitch error (estimate - truth, deg; target on parcels: |mean| <= 0.15);
- the VO's relative-motion NEES (6 dof) against the simulator's exact poses, as reported and
  with the graph's ``vo_covariance_scale`` applied (issue 24, item 4).

Each seed's runs are smoothed with the calibration a user makes first (``--calibration``,
:func:`calibration`): ``furrow calibrate`` on the simulator's ``reference`` route, the same
seed (the same vehicle), with its RTK fixes: by default (``rtk``) without images, as ``furrow
demo`` calibrates, so that the rolling radii's prior is the calibration's posterior and the
VO scale keeps its uncalibrated 1 % prior; ``rtk+vo`` also renders the reference run and
calibrates the VO scale on it (about 190 s per seed to render; not measured yet); ``none``
leaves the uncalibrated priors.

Run: ``.venv/bin/python bench/consistency_sim.py --cache /work/cache/consistency [--routes
mixed,parcels] [--receivers none,rtk,sbas,consumer] [--seeds 1,2,3,4,5] [--calibration
rtk|rtk+vo|none] [--out TABLE.txt]`` (``--quick``: mixed, seed 1, the first 12 s at 160x120,
receivers none and rtk)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import cache_dir, parse_args  # noqa: E402
from _render_cache import vo_code_key  # noqa: E402

from furrow.config import FurrowConfig  # noqa: E402
from furrow.graph import RelativeMotions  # noqa: E402
from furrow.graph.api import evaluate_against_truth, nees_blocks, smooth_run  # noqa: E402
from furrow.streams import Run, StereoCalibration, StereoSequence  # noqa: E402

RECEIVERS = ("none", "rtk", "sbas", "consumer")
TARGETS = {
    "nees": (0.5, 2.0),
    "slip_within_2sigma": (0.90, 0.99),
    "attitude_bias_deg": 0.15,  # parcels
}


def _tag(route: str, seed: int, resolution: tuple[int, int], duration_s: float | None) -> str:
    cut = "" if duration_s is None else f"_{duration_s:g}s"
    return f"{route}_s{seed}_{resolution[0]}x{resolution[1]}{cut}"


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def rendered(
    route: str, seed: int, cache: Path, resolution: tuple[int, int], duration_s: float | None
) -> dict[str, Any]:
    """The rendered run: grey stereo frames (an (N, 2, H, W) uint8 .npy, memory-mapped), their
    times and calibration, the image-free run (the route's own receiver) and the simulator's
    config; rendered once and cached under ``cache/render``."""
    d = cache / "render"
    tag = _tag(route, seed, resolution, duration_s)
    frames, meta = d / f"{tag}.npy", d / f"{tag}.pkl"
    if not (frames.is_file() and meta.is_file()):
        from furrow.estimation.stereo_frontend import to_grey
        from furrow.sim.simulate import build_run

        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        sim = build_run(route, seed=seed, duration_s=duration_s, resolution=resolution)
        st = sim.run.stereo
        w, h = resolution

        def write_frames(p: Path) -> None:
            arr = np.lib.format.open_memmap(p, mode="w+", dtype=np.uint8, shape=(len(st), 2, h, w))
            for i in range(len(st)):
                left, right = st.pair(i)
                arr[i, 0], arr[i, 1] = to_grey(left), to_grey(right)
            arr.flush()
            del arr

        _write_atomic(frames, write_frames)
        info = {
            "run": dataclasses.replace(sim.run, stereo=None),
            "t_ns": st.t_ns,
            "calibration": st.calibration,
            "config": sim.config.model_dump(),
            "render_s": time.perf_counter() - t0,
        }
        _write_atomic(meta, lambda p: p.write_bytes(pickle.dumps(info)))
    info = pickle.loads(meta.read_bytes())
    info["resolution"] = resolution
    info["frames"] = np.load(frames, mmap_mode="r")
    return info


def sim_config(rendered_run: dict[str, Any]) -> FurrowConfig:
    """The config furrow run uses on the simulated log: the defaults with the simulator's
    stereo calibration (its CameraInfo; furrow.sim changes nothing else in the config). Only
    that part is read from the cache, so a cache written by another version of furrow, whose
    config has other fields, still serves."""
    from furrow.config import StereoCalibrationConfig

    cfg = FurrowConfig()
    stereo = rendered_run["config"]["sensors"]["stereo"]
    cfg.sensors.stereo = StereoCalibrationConfig.model_validate(stereo)
    return cfg


def vo_steps(
    route: str,
    seed: int,
    cache: Path,
    resolution: tuple[int, int],
    duration_s: float | None,
    calib: Any = None,
    offset_px: float | None = None,
) -> dict[str, Any]:
    """furrow's stereo VO (the simulator's config; with ``calib``, a CalibrationConfig, the
    settings it gives, as furrow run uses them: its disparity offset held; with
    ``offset_px``, the offset held there) on the cached frames: RelativeMotions, its counts
    and final disparity offset, cached under ``cache/vo`` keyed by the VO settings and code."""
    from furrow.estimation.vo import run_vo, vo_settings

    r = rendered(route, seed, cache, resolution, duration_s)
    cfg = sim_config(r)
    calib_st: StereoCalibration = r["calibration"]
    frames = r["frames"]
    st = StereoSequence(r["t_ns"], calib_st, lambda i: (frames[i, 0], frames[i, 1]))
    if calib is not None:
        cfg.calibration = calib
        cfg.vo = vo_settings(st, cfg)
    if offset_px is not None:
        cfg.vo = cfg.vo.held_at(offset_px)
    path = cache / "vo" / f"{_tag(route, seed, resolution, duration_s)}_{vo_code_key(cfg.vo)}.pkl"
    if not path.is_file():
        t0 = time.perf_counter()
        res = run_vo(st, cfg.vo)
        out = {
            "vo": RelativeMotions.from_vo_result(res),
            "inliers": np.array([m.inliers for m in res.motions]),
            "sigma_px": np.array([m.sigma_px for m in res.motions]),
            "failed": res.n_failed,
            "pairs": len(st),
            "vo_s": time.perf_counter() - t0,
            "offset": (res.disparity_offset_px, res.disparity_offset_sigma_px),
            "estimated": res.disparity_offset_estimated,
            "width": res.image_width_px,
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_atomic(path, lambda p: p.write_bytes(pickle.dumps(out)))
    out = pickle.loads(path.read_bytes())
    out["render"] = r
    return out


def _same_streams(a: Run, b: Run) -> bool:
    """Ground truth, IMU and encoders identical (what the images were rendered from)."""
    pairs = [
        (a.ground_truth.position_xyz_m, b.ground_truth.position_xyz_m),
        (a.ground_truth.quat_wxyz, b.ground_truth.quat_wxyz),
        (a.imu.gyro_rad_s, b.imu.gyro_rad_s),
        (a.imu.accel_m_s2, b.imu.accel_m_s2),
        (a.wheels.omega_rad_s, b.wheels.omega_rad_s),
    ]
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in pairs)


def receiver_run(
    route: str, seed: int, receiver: str, rendered_run: dict[str, Any], duration_s: float | None
) -> Run:
    """The rendered run (:func:`rendered`) with the fixes of ``receiver`` (none: no fixes).

    The run is simulated again (without images for ``none``) with the receiver's
    ``gnss_profile``; its truth, IMU and encoders and, with a receiver, its first, middle and
    last stereo pairs must equal the rendered run's (byte for byte), else the images would
    depend on the receiver and this leaves. The IMU is the new simulation's (the same
    samples), so that it carries what the current simulator reports of them (its
    orientation covariance) whatever version of furrow wrote the render cache."""
    base = rendered_run["run"]
    from furrow.estimation.stereo_frontend import to_grey
    from furrow.sim import build_run, load_route

    r = load_route(route)
    res = rendered_run["resolution"]
    if receiver != "none":
        r = r.model_copy(update={"settings": r.settings.with_gnss_profile(receiver)})
    images = receiver != "none"
    sim = build_run(r, seed=seed, duration_s=duration_s, resolution=res, images=images)
    frames = rendered_run["frames"]
    n = len(frames)
    same = _same_streams(sim.run, base) and (not images or len(sim.run.stereo) == n)
    for i in sorted({0, n // 2, n - 1}) if same and images else ():
        left, right = sim.run.stereo.pair(i)
        same &= np.array_equal(to_grey(left), frames[i, 0])
        same &= np.array_equal(to_grey(right), frames[i, 1])
    if not same:
        raise SystemExit(
            f"{route} seed {seed}: the {receiver} run's truth, IMU, encoders or images differ "
            "from the rendered run's: the images depend on the receiver, cache per cell"
        )
    gnss = sim.run.gnss if receiver != "none" else None
    return Run(**{**_run_fields(base), "imu": sim.run.imu, "gnss": gnss})


def _run_fields(r: Run) -> dict[str, Any]:
    keys = ("name", "wheels", "imu", "gnss", "wheel_odom", "ground_truth", "label", "metadata")
    return {k: getattr(r, k) for k in keys}


SPAN_STEPS = 4
"""Steps of the VO span NEES (4 keyframe steps of ~0.2 m: about one 0.7 m patch)."""


def vo_nees(
    vo: RelativeMotions, run: Run, T_body_cam: np.ndarray, cov_scale: float = 1.0
) -> dict[str, float]:
    """NEES of the valid VO steps against the ground truth's camera motion between the
    steps' frame times (6 dof; rotation and translation blocks, 3 each): ``nees_mean`` with
    the covariance the VO reports, ``nees_graph_mean`` with it times ``cov_scale`` (the
    graph's vo_covariance_scale), ``nees_span_graph_mean`` over chains of SPAN_STEPS
    consecutive steps (composed, covariances propagated as independent), which shows
    errors that persist from step to step; ``nees_descaled_mean`` with the run's VO scale
    error removed (translations over 1 + the least-squares scale of VO vs truth step
    lengths; the graph carries it as a latent constant, graph.vo_scale)."""
    from furrow.estimation.vo_refine import adjoint_pose3, se3_inverse, se3_log
    from furrow.graph.lie import interpolate_poses
    from furrow.io.trajectory import Trajectory
    from furrow.metrics.trajectory import relative_pose_nees

    v = vo.subset(vo.valid)
    T = Trajectory.from_ground_truth(run.ground_truth).T_world_body
    A = interpolate_poses(run.ground_truth.t_ns, T, v.t0_ns) @ T_body_cam
    B = interpolate_poses(run.ground_truth.t_ns, T, v.t1_ns) @ T_body_cam
    Tt = np.array([se3_inverse(a) @ b for a, b in zip(A, B, strict=True)])
    Te, C = v.T_rel, v.cov_6x6
    dt, de = np.linalg.norm(Tt[:, :3, 3], axis=1), np.linalg.norm(Te[:, :3, 3], axis=1)
    scale = float(de @ dt / (dt @ dt)) - 1.0
    Ts = Te.copy()
    Ts[:, :3, 3] /= 1.0 + scale
    out = {"steps": len(v), "vo_scale_error": scale}
    for name, E in (("", Te), ("_descaled", Ts)):
        n = relative_pose_nees(E, C, Tt)
        out[f"nees{name}_mean"], out[f"nees{name}_median"] = n.mean, n.median
        xi = np.array([se3_log(se3_inverse(a) @ b) for a, b in zip(E, Tt, strict=True)])
        for blk, sl in (("rot", slice(0, 3)), ("trans", slice(3, 6))):
            e = xi[:, sl]
            q = np.einsum("ni,ni->n", e, np.linalg.solve(C[:, sl, sl], e[..., None])[..., 0])
            out[f"nees{name}_{blk}_mean"] = float(q.mean())
    out["nees_graph_mean"] = out["nees_mean"] / cov_scale
    chained = np.r_[False, v.t0_ns[1:] == v.t1_ns[:-1]]
    spans = []
    for i in range(len(v) - SPAN_STEPS + 1):
        if not chained[i + 1 : i + SPAN_STEPS].all():
            continue
        Tc, Sc = np.eye(4), np.zeros((6, 6))
        for j in range(i, i + SPAN_STEPS):
            Ad = adjoint_pose3(se3_inverse(Te[j]))
            Sc, Tc = Ad @ Sc @ Ad.T + C[j] * cov_scale, Tc @ Te[j]
        xi = se3_log(se3_inverse(Tc) @ se3_inverse(A[i]) @ B[i + SPAN_STEPS - 1])
        spans.append(float(xi @ np.linalg.solve(Sc, xi)))
    out["spans"] = len(spans)
    out["nees_span_graph_mean"] = float(np.mean(spans)) if spans else float("nan")
    return out


def slip_sigma_parts(res: Any, run: Run) -> dict[str, float]:
    """What the slip sigma is made of: the median total, statistical and systematic (the
    calibration's share: rolling radius and VO scale priors) sigmas, the keyframes' mean slip
    error (a systematic error is one constant per run), and the share of keyframes whose error
    less that mean is within 2 statistical sigmas (as evaluate_against_truth, the truth
    interpolated at the keyframes)."""
    gt = run.ground_truth
    e = res.slip - np.interp(res.t_ns.astype(float), gt.t_ns.astype(float), gt.slip)
    out = {"slip_error_mean": float(np.mean(e)), "slip_std_median": float(np.median(res.slip_std))}
    for part in ("stat", "sys"):
        sd = getattr(res, f"slip_std_{part}")
        out[f"slip_std_{part}_median"] = float(np.median(sd)) if sd is not None else np.nan
    if res.slip_std_stat is not None:
        out["slip_within_2sigma_stat"] = float(
            np.mean(np.abs(e - e.mean()) <= 2 * res.slip_std_stat)
        )
    return out


CALIBRATIONS = ("rtk", "rtk+vo", "none")


def _vo_path(vo: RelativeMotions, data: dict[str, Any] | None = None) -> Any:
    """The cached RelativeMotions as the VOResult furrow's calibrate job reads (keyframe
    times, poses and segments): the valid steps chained. Where no step links two keyframes (the
    VO lost the images, or a step failed) a new segment starts at the last pose, as
    furrow.estimation.vo starts one, so that the calibration counts only measured travel.
    ``data`` (vo_steps' output): the VO's disparity offset, as the VOResult says it."""
    from furrow.estimation.vo import VOResult
    from furrow.graph.lie import compose_chain

    v = vo.subset(vo.valid)
    if len(v) == 0:
        return VOResult(np.zeros(0, np.int64), np.zeros((0, 4, 4)), np.zeros(0, int), [], [], [])
    T = compose_chain(np.eye(4), v.T_rel)  # (n + 1): the start, then each step's end
    t = np.r_[v.t0_ns[:1], v.t1_ns].astype(np.int64)
    starts = np.r_[False, v.t0_ns[1:] != v.t1_ns[:-1]]  # step k starts a segment
    seg = np.r_[0, np.cumsum(starts)]
    k = np.flatnonzero(starts)  # each new segment's first keyframe: the last pose, at t0
    at = k + 1
    t, T, seg = (
        np.insert(t, at, v.t0_ns[k]),
        np.insert(T, at, T[k], axis=0),
        np.insert(seg, at, seg[at]),
    )
    said = {}
    if data is not None and "offset" in data:
        off, sd = data["offset"]
        said = {
            "disparity_offset_px": off,
            "disparity_offset_sigma_px": sd,
            "disparity_offset_estimated": data["estimated"],
            "image_width_px": data["width"],
        }
    return VOResult(t, T, seg, np.arange(len(t)), [], [], **said)


def calibration(
    seed: int, kind: str, cfg: FurrowConfig, cache: Path, resolution: tuple[int, int]
) -> Any:
    """The calibration a user makes before the field runs: ``furrow calibrate`` on the
    simulator's ``reference`` route (concrete, three 30 m legs, its RTK receiver), the same
    seed (the same vehicle). ``rtk``: without images, as ``furrow demo`` calibrates (the
    rolling radii from the fixes; the VO scale keeps its uncalibrated prior); ``rtk+vo``:
    with the reference run rendered and its VO (cached as the routes' are), so the VO scale
    is calibrated too; ``none``: the uncalibrated priors. Returns a CalibrationConfig or
    None."""
    if kind == "none":
        return None
    from furrow.jobs.calibrate import calibrate
    from furrow.sim.simulate import build_run

    sim = build_run("reference", seed=seed, images=False, config=cfg)
    vo = None
    if kind == "rtk+vo":
        # furrow calibrate's two VO passes (jobs.calibrate._rig_disparity_offset), each
        # cached: the offset estimated, then held at the estimate for lambda
        est = vo_steps("reference", seed, cache, resolution, None)
        data = vo_steps("reference", seed, cache, resolution, None, offset_px=est["offset"][0])
        if not _same_streams(sim.run, data["render"]["run"]):
            raise SystemExit(f"reference seed {seed}: the image-free run differs from the render")
        vo = _vo_path(data["vo"], data)
    return calibrate([sim.run], cfg, vo_results=[vo]).calibration


def evaluate_cell(
    route: str,
    seed: int,
    receiver: str,
    cache: Path,
    resolution: tuple[int, int],
    duration_s: float | None,
    overrides: list[str],
    calib: Any = None,
) -> dict[str, Any]:
    """metrics.json["truth"] figures of one run with one receiver (``calib``: the
    CalibrationConfig the run is smoothed with, None for the uncalibrated priors)."""
    data = vo_steps(route, seed, cache, resolution, duration_s, calib)
    rr = data["render"]
    cfg = apply_overrides(sim_config(rr), overrides)
    if calib is not None:
        cfg.calibration = calib
    run = receiver_run(route, seed, receiver, rr, duration_s)
    t0 = time.perf_counter()
    res = smooth_run(run, cfg, vo=data["vo"])
    out: dict[str, Any] = {"keyframes": len(res), "smooth_s": time.perf_counter() - t0}
    out.update(evaluate_against_truth(res, run))
    out.update(nees_blocks(res, run))
    out.update(slip_sigma_parts(res, run))
    out["vo"] = vo_nees(data["vo"], run, cfg.sensors.T_body_cam(), cfg.graph.vo_covariance_scale)
    out["vo_failed"], out["vo_pairs"] = data["failed"], data["pairs"]
    out["vo_scale"] = res.stats.get("vo_scale")
    att = res.stats.get("attitude_sigma")
    out["attitude_sigma"] = dict(att) if isinstance(att, dict) else None
    rec = res.stats.get("gnss_receiver")
    out["gnss_class"] = rec.get("class") if isinstance(rec, dict) else None
    return out


def apply_overrides(cfg: FurrowConfig, overrides: list[str]) -> FurrowConfig:
    """``cfg`` with ``section.field=value`` overrides (value read as YAML)."""
    import yaml

    data = cfg.model_dump()
    for o in overrides:
        key, _, text = o.partition("=")
        node = data
        *path, last = key.split(".")
        for p in path:
            node = node[p]
        node[last] = yaml.safe_load(text)
    return FurrowConfig.model_validate(data)


def pool(runs: list[dict[str, Any]]) -> dict[str, float]:
    """One cell's figures over its seeds: keyframe-weighted means; ATE root mean square."""
    w = np.array([r["keyframes"] for r in runs], float)

    def wmean(key: str) -> float:
        vals = np.array([r.get(key, np.nan) for r in runs], float)
        ok = np.isfinite(vals)
        return float(np.sum(vals[ok] * w[ok]) / np.sum(w[ok])) if ok.any() else float("nan")

    def rms(key: str) -> float:
        vals = np.array([r.get(key, np.nan) for r in runs], float)
        return float(np.sqrt(np.mean(vals**2)))

    out = {
        "runs": len(runs),
        "keyframes": int(w.sum()),
        "position": wmean("nees_position_mean") / 3,
        "position_h": wmean("nees_position_h_mean") / 2,
        "roll_pitch": wmean("nees_roll_pitch_mean") / 2,
        "slip_within_2sigma": wmean("slip_within_2sigma"),
        "ate_fused_m": rms("ate_fused_m"),
        "ate_vo_m": rms("ate_vo_m"),
        "ate_wheel_m": rms("ate_wheel_m"),
        "roll_error_mean_deg": wmean("roll_error_mean_deg"),
        "pitch_error_mean_deg": wmean("pitch_error_mean_deg"),
    }
    for k in (
        "slip_error_mean",
        "slip_std_median",
        "slip_std_stat_median",
        "slip_std_sys_median",
        "slip_within_2sigma_stat",
    ):
        out[k] = wmean(k)
    steps = np.array([r["vo"]["steps"] for r in runs], float)
    spans = np.array([r["vo"]["spans"] for r in runs], float)
    for k, wk in (
        ("nees_mean", steps),
        ("nees_graph_mean", steps),
        ("nees_span_graph_mean", spans),
    ):
        vals = [r["vo"][k] * n for r, n in zip(runs, wk, strict=True)]
        out[f"vo_{k}"] = float(np.sum(vals) / wk.sum())
    return out


def verdicts(route: str, receiver: str, p: dict[str, float]) -> list[str]:
    """The Done-when checks that fail in a cell (empty: all met)."""
    lo, hi = TARGETS["nees"]
    bad = []
    blocks = ["roll_pitch"] + (["position"] if receiver != "none" else [])
    for b in blocks:
        if not lo <= p[b] <= hi:
            bad.append(f"{b} NEES/dof {p[b]:.2f}")
    s_lo, s_hi = TARGETS["slip_within_2sigma"]
    if not s_lo <= p["slip_within_2sigma"] <= s_hi:
        bad.append(f"slip cover {100 * p['slip_within_2sigma']:.0f} %")
    if receiver != "none" and p["ate_fused_m"] > p["ate_vo_m"]:
        bad.append("fused ATE > VO")
    if route == "parcels":
        lim = TARGETS["attitude_bias_deg"]
        for k in ("roll", "pitch"):
            if abs(p[f"{k}_error_mean_deg"]) > lim:
                bad.append(f"|mean {k}| {abs(p[f'{k}_error_mean_deg']):.2f} deg")
    return bad


def table(cells: dict[tuple[str, str], dict[str, float]]) -> str:
    """The one table, with the Done-when targets beside it."""
    lo, hi = TARGETS["nees"]
    s_lo, s_hi = TARGETS["slip_within_2sigma"]
    head = (
        f"{'route':<8}{'receiver':<9}{'runs':>5}{'kf':>6}"
        f"{'pos/3':>8}{'posH/2':>8}{'rp/2':>8}{'slip2s%':>8}"
        f"{'ATEfus':>8}{'ATEvo':>8}{'ATEwhl':>8}{'roll°':>8}{'pitch°':>8}"
        f"{'voNEES':>8}{'voNEESg':>8}{'voNEES4':>8}  unmet"
    )
    lines = [
        f"targets: position and roll-pitch NEES/dof {lo}-{hi}; slip truth within 2 sigma "
        f"{100 * s_lo:.0f}-{100 * s_hi:.0f} %; fused ATE <= VO-only ATE with GNSS; parcels "
        f"|mean roll|, |mean pitch| <= {TARGETS['attitude_bias_deg']} deg; VO NEES 6 (6 dof): "
        f"voNEES as the VO reports, voNEESg as the graph weighs it (vo_covariance_scale), "
        f"voNEES4 the same over {SPAN_STEPS}-step chains",
        head,
    ]
    for (route, rec), p in cells.items():
        bad = verdicts(route, rec, p)
        pos = "-" if rec == "none" else f"{p['position']:.2f}"
        posh = "-" if rec == "none" else f"{p['position_h']:.2f}"
        lines.append(
            f"{route:<8}{rec:<9}{p['runs']:>5}{p['keyframes']:>6}"
            f"{pos:>8}{posh:>8}{p['roll_pitch']:>8.2f}{100 * p['slip_within_2sigma']:>8.1f}"
            f"{p['ate_fused_m']:>8.3f}{p['ate_vo_m']:>8.3f}{p['ate_wheel_m']:>8.3f}"
            f"{p['roll_error_mean_deg']:>+8.3f}{p['pitch_error_mean_deg']:>+8.3f}"
            f"{p['vo_nees_mean']:>8.1f}{p['vo_nees_graph_mean']:>8.1f}"
            f"{p['vo_nees_span_graph_mean']:>8.1f}  "
            f"{'; '.join(bad) if bad else 'all met'}"
        )
    lines.append(
        "slip sigma, medians (%): total = stat (+) sys (the calibration's share: rolling "
        "radius and VO scale priors); mean slip error (%); error less its run mean within "
        "2 stat sigmas (%)"
    )
    lines.append(
        f"{'route':<8}{'receiver':<9}{'total':>8}{'stat':>8}{'sys':>8}{'err mean':>10}"
        f"{'stat cover':>12}"
    )
    for (route, rec), p in cells.items():
        lines.append(
            f"{route:<8}{rec:<9}{100 * p['slip_std_median']:>8.2f}"
            f"{100 * p['slip_std_stat_median']:>8.2f}{100 * p['slip_std_sys_median']:>8.2f}"
            f"{100 * p['slip_error_mean']:>+10.2f}{100 * p['slip_within_2sigma_stat']:>12.1f}"
        )
    met = sum(not verdicts(r, c, p) for (r, c), p in cells.items())
    lines.append(f"cells meeting every target: {met} of {len(cells)}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--routes", default="mixed,parcels")
    ap.add_argument("--receivers", default=",".join(RECEIVERS))
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--duration", type=float, default=None, help="cut the routes (s)")
    ap.add_argument("--cache", default=str(cache_dir("furrow_consistency_sim")))
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override a config setting (YAML value), e.g. --set graph.vo_covariance_scale=4",
    )
    ap.add_argument(
        "--calibration",
        default="rtk",
        choices=CALIBRATIONS,
        help=(
            "the calibration each seed's runs are smoothed with (see calibration()): rtk "
            "(default), furrow calibrate on the image-free reference run (as furrow demo); "
            "rtk+vo, on the rendered reference run (the VO scale too); none, the uncalibrated "
            "priors"
        ),
    )
    ap.add_argument("--runs", action="store_true", help="print each run's figures too")
    ap.add_argument("--out", default=None, help="also write the table to this file")
    args = parse_args(
        ap,
        {
            "routes": "mixed",
            "receivers": "none,rtk",
            "seeds": "1",
            "resolution": "160x120",
            "duration": 12.0,
        },
    )
    resolution = tuple(int(v) for v in args.resolution.lower().split("x"))
    cache = Path(args.cache)
    routes, receivers = args.routes.split(","), args.receivers.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    unknown = set(receivers) - set(RECEIVERS)
    if unknown:
        raise SystemExit(f"--receivers: unknown {sorted(unknown)}; choose from {RECEIVERS}")
    print(f"load average before: {os.getloadavg()}")
    if args.set:
        print(f"overrides: {', '.join(args.set)}")
    t_start = time.perf_counter()
    cells: dict[tuple[str, str], dict[str, float]] = {}
    calibs: dict[int, Any] = {}
    print(f"calibration: {args.calibration}")
    for route in routes:
        per: dict[str, list[dict[str, Any]]] = {r: [] for r in receivers}
        for seed in seeds:
            if seed not in calibs:
                base = apply_overrides(
                    sim_config(vo_steps(route, seed, cache, resolution, args.duration)["render"]),
                    args.set,
                )
                calibs[seed] = calibration(seed, args.calibration, base, cache, resolution)
                _print_calibration(seed, calibs[seed])
            for rec in receivers:
                r = evaluate_cell(
                    route, seed, rec, cache, resolution, args.duration, args.set, calibs[seed]
                )
                per[rec].append(r)
                if args.runs:
                    print(_run_line(route, seed, rec, r), flush=True)
        for rec in receivers:
            cells[(route, rec)] = pool(per[rec])
    text = table(cells)
    print(text)
    took = time.perf_counter() - t_start
    print(f"took {took:.0f} s; load average after: {os.getloadavg()}")
    if args.out:
        head = (
            f"bench/consistency_sim.py --routes {args.routes} --receivers {args.receivers} "
            f"--seeds {args.seeds} --resolution {args.resolution} "
            f"--calibration {args.calibration}"
            + (f" --duration {args.duration:g}" if args.duration else "")
            + "".join(f" --set {s}" for s in args.set)
            + f"\n{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
            f"load average {os.getloadavg()}\n"
        )
        out = Path(args.out)
        _write_atomic(out, lambda p: p.write_text(head + text + "\n"))


def _print_calibration(seed: int, cal: Any) -> None:
    if cal is None:
        print(f"seed {seed}: uncalibrated priors", flush=True)
        return
    sd = np.sqrt(np.diag(np.asarray(cal.covariance)))
    lam = "not calibrated" if cal.vo_scale is None else f"{100 * cal.vo_scale:+.3f} %"
    print(
        f"seed {seed}: calibration ({cal.reference}) r0 {cal.rolling_radius_left_m:.5f} / "
        f"{cal.rolling_radius_right_m:.5f} m (sigma {100 * sd[0]:.3f} / {100 * sd[1]:.3f} %), "
        f"VO scale {lam} (sigma {100 * sd[2]:.3f} %)",
        flush=True,
    )


def _run_line(route: str, seed: int, rec: str, r: dict[str, Any]) -> str:
    v = r["vo"]
    return (
        f"run {route} seed {seed} {rec}: {r['keyframes']} kf, class {r['gnss_class']}, "
        f"NEES pos {r.get('nees_position_mean', float('nan')):.2f}/3 rp "
        f"{r['nees_roll_pitch_mean']:.2f}/2, slip2s {100 * r.get('slip_within_2sigma', 0):.1f} %, "
        f"ATE {r['ate_fused_m']:.3f}/{r.get('ate_vo_m', float('nan')):.3f}/"
        f"{r.get('ate_wheel_m', float('nan')):.3f} m, roll {r['roll_error_mean_deg']:+.3f} "
        f"pitch {r['pitch_error_mean_deg']:+.3f} deg, VO NEES {v['nees_mean']:.1f} "
        f"(rot {v['nees_rot_mean']:.1f}, trans {v['nees_trans_mean']:.1f}; descaled "
        f"{v['nees_descaled_mean']:.1f}, scale err {100 * v['vo_scale_error']:+.2f} %), "
        f"graph vo_scale {r['vo_scale']}, {r['vo_failed']} failed pairs, smooth "
        f"{r['smooth_s']:.1f} s"
    )


if __name__ == "__main__":
    main()
