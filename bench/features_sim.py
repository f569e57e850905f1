"""Per-patch features on simulated runs against the simulator's ground truth (issue 6).

The real chain: ``furrow.jobs.simulate`` writes a ROS2 bag (PNG stereo, IMU, encoders,
currents, GNSS) with its ground truth; ``furrow.io.read_run`` reads it back; stereo VO
(``furrow.estimation.vo.run_vo``), the factor graph (``furrow.graph.smooth_run``) and
``furrow.features.extract.run_features`` make the FeatureTable. Per patch, against the truth:

- f_r: the patch's ``fr`` (the default compensation) vs the time mean of the simulator's
  vehicle f_r (load-weighted over the four wheels) over the patch's time span; target: within
  5 % (relative) for >= 90 % of the patches;
- slip: ``slip_mean`` vs the time mean of the true slip; target: within 2 ``slip_sigma`` (the
  graph's sigma of the patch mean; the mean keyframe sigma ``slip_sigma_mean`` beside it)
  (the graph's marginal sigma, averaged over the patch) for >= 90 %;
- colour: ``c1_mean``, ``c2_mean``, ``c3_mean`` vs the true c1c2c3 means of the footprint
  (chassis rectangle at the *true* pose at the patch's mid time), sampled on a 1 cm grid from
  the simulator's appearance model (each class's texture tile times the large-scale
  brightness/chroma field, i.e. the ground's albedo: shading by the sun is a gain per point
  and drops out of c1c2c3). Printed twice: against the albedo (the target, 0.01 rad for >=
  90 %) and against the albedo seen through the renderer's aerial haze at the range each
  patch was observed from (``furrow.sim.render.HAZE_M``), which separates the stitching error
  from the haze the simulator adds;
- geometry (diagnosis, no target): the four geometric features of the footprint's true
  rendered surface beside the stitched ones;
- timing: ``run_features`` wall time (stereo decoding from the bag, block matching, stitching,
  proprio table) beside VO and the graph, scaled to a 10-minute run (target <= 10 s).

Simulated bags and VO results are cached under ``--cache`` (default /tmp/furrow_sim_cache),
so reruns cost only the graph and the features.

Run: ``.venv/bin/python bench/features_sim.py [--routes olive-grove,mixed] [--seed 1]
[--resolution 640x480] [--duration S] [--timing-minutes 10]`` (``--duration`` cuts the routes;
``--timing-minutes`` shortens the timing route, rendered at ``--resolution`` then; ``--quick``:
10 s of train-ploughed and a 9-s timing run, at 160x120)
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.config import FurrowConfig
from furrow.features.extract import RunFeatures
from furrow.features.geometry import GEOMETRIC_FEATURES
from furrow.features.proprio import grouped_stats, patch_index
from furrow.graph.result import SmoothedRun
from furrow.streams import Run

CACHE = Path(tempfile.gettempdir()) / "furrow_sim_cache"

LONG_ROUTE: dict[str, Any] = {
    "name": "ten-minutes",
    "description": "300 m over the four classes with turns: a 10-minute run at 0.5 m/s",
    "segments": [
        {"terrain": "ploughed", "length_m": 40.0},
        {"terrain": "unploughed", "length_m": 40.0, "turn_deg": 20.0},
        {"terrain": "dirt_road", "length_m": 40.0},
        {"terrain": "gravel", "length_m": 30.0, "turn_deg": -20.0},
        {"terrain": "unploughed", "length_m": 40.0},
        {"terrain": "ploughed", "length_m": 40.0, "turn_deg": 15.0},
        {"terrain": "dirt_road", "length_m": 40.0},
        {"terrain": "gravel", "length_m": 30.0},
    ],
    "speed_m_s": 0.5,
    "undulation": {"slope_deg": 2.0},
}
"""The timing run: 300 m at 0.5 m/s, about 605 s with the starts and pauses."""


def timing_route(minutes: float = 10.0) -> dict[str, Any]:
    """:data:`LONG_ROUTE` for a run of about ``minutes``: every segment (the four classes, the
    turns) shortened in proportion."""
    if minutes == 10.0:
        return LONG_ROUTE
    k = minutes / 10.0
    segs = [{**seg, "length_m": seg["length_m"] * k} for seg in LONG_ROUTE["segments"]]
    return {**LONG_ROUTE, "name": f"{LONG_ROUTE['name']}-{minutes:g}min", "segments": segs}


# ----------------------------------------------------------------------------- data layer
def route_variant(preset: str, length_m: float | None = None) -> dict[str, Any]:
    """A preset route as a mapping, its single segment stretched to ``length_m`` (m)."""
    from furrow.sim import load_route

    data = load_route(preset).model_dump(mode="json")
    if length_m is not None:
        if len(data["segments"]) != 1:
            raise ValueError(f"{preset}: only single-segment presets can be stretched")
        data["segments"][0]["length_m"] = float(length_m)
        data["name"] = f"{preset}-{length_m:g}m"
    return data


def sim_version() -> str:
    """8 hex digits of a hash over furrow.sim's source, catalogue and route files."""
    import hashlib

    import furrow.sim

    root = Path(furrow.sim.__file__).parent
    h = hashlib.sha1()
    for f in sorted(root.rglob("*")):
        if f.suffix in (".py", ".yaml"):
            h.update(f.relative_to(root).as_posix().encode() + f.read_bytes())
    return h.hexdigest()[:8]


def cached_bag(
    route: str | dict[str, Any],
    seed: int,
    resolution: tuple[int, int],
    duration_s: float | None = None,
    cache: Path = CACHE,
    versioned: bool = True,
    haze_m: float | None = None,
) -> Path:
    """Folder of ``furrow simulate`` output for (route, seed, resolution, duration), made once.

    ``versioned``: the folder name carries :func:`sim_version`, so a change to the simulator
    renders again (needed when the truth is recomputed from the simulator's models, as the
    colour truth is); without it a cached bag is reused whatever the simulator's version
    (``sim.json`` holds the seed, resolution, haze and version that made it). ``haze_m``
    renders with that aerial-haze distance instead of ``furrow.sim.render.HAZE_M`` (a control
    experiment; the module constant is restored afterwards)."""
    import furrow.sim.render as render
    from furrow.jobs.simulate import simulate

    name = route if isinstance(route, str) else route["name"]
    dur = "" if duration_s is None else f"_{duration_s:g}s"
    tag = f"_v{sim_version()}" if versioned else ""
    haze_tag = "" if haze_m is None else f"_haze{haze_m:g}"
    folder = cache / f"{name}_s{seed}_{resolution[0]}x{resolution[1]}{dur}{haze_tag}{tag}"
    if not (folder / "run.mcap").is_file():
        default_haze = render.HAZE_M
        t0 = time.perf_counter()
        try:
            render.HAZE_M = default_haze if haze_m is None else float(haze_m)
            simulate(route, seed, folder, duration_s=duration_s, resolution=resolution)
        finally:
            render.HAZE_M = default_haze
        (folder / "sim_seconds.txt").write_text(f"{time.perf_counter() - t0:.1f}\n")
        meta = {
            "seed": int(seed),
            "resolution": list(resolution),
            "haze_m": float(default_haze if haze_m is None else haze_m),
            "version": sim_version(),
        }
        (folder / "sim.json").write_text(json.dumps(meta) + "\n")
    return folder


def _source_hash(*patterns: str) -> str:
    import hashlib

    import furrow

    root = Path(furrow.__file__).parent
    h = hashlib.sha1()
    for pat in patterns:
        for f in sorted(root.glob(pat)):
            h.update(f.relative_to(root).as_posix().encode() + f.read_bytes())
    return h.hexdigest()[:8]


def cached_vo(folder: Path, run: Run, cfg: FurrowConfig) -> tuple[Any, float]:
    """VO of the bag in ``folder`` (RelativeMotions) and its wall time, cached as
    ``vo_<hash>.pkl`` keyed by furrow's VO sources and the VO config."""
    from furrow.graph import RelativeMotions

    key = _source_hash("estimation/vo*.py", "estimation/stereo_frontend.py")
    key += "_" + hashlib_text(cfg.vo.model_dump_json())
    path = folder / f"vo_{key}.pkl"
    if path.is_file():
        with open(path, "rb") as f:
            return pickle.load(f)
    from furrow.estimation.vo import run_vo

    t0 = time.perf_counter()
    vo = RelativeMotions.from_vo_result(run_vo(run.stereo, cfg.vo))
    out = (vo, time.perf_counter() - t0)
    with open(path.with_suffix(".tmp"), "wb") as f:
        pickle.dump(out, f)
    os.replace(path.with_suffix(".tmp"), path)
    return out


def hashlib_text(text: str) -> str:
    import hashlib

    return hashlib.sha1(text.encode()).hexdigest()[:8]


@dataclass
class ChainResult:
    """One simulated run through the chain: the run as read from the bag, the smoothed run,
    the features and the wall times (s) of each step; ``decode_s`` is the part of
    ``features_s`` spent reading and decoding the stereo pairs from the bag."""

    folder: Path
    run: Run
    smoothed: SmoothedRun
    features: RunFeatures
    vo_s: float
    graph_s: float
    features_s: float
    decode_s: float = 0.0
    n_frames: int = 0


class _TimedLoader:
    """A StereoSequence loader that adds up the time spent in it."""

    def __init__(self, load: Any) -> None:
        self.load, self.seconds, self.calls = load, 0.0, 0

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        out = self.load(i)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return out


def run_chain(folder: Path, cfg: FurrowConfig | None = None) -> ChainResult:
    """bag -> read_run -> VO (cached) -> smooth_run -> run_features, timed. The run is read
    from the folder, so it is named after it."""
    import dataclasses

    from furrow.features.extract import run_features
    from furrow.graph import smooth_run
    from furrow.io import read_run

    cfg = cfg or FurrowConfig()
    run = read_run(folder, cfg)
    vo, vo_s = cached_vo(folder, run, cfg)
    t0 = time.perf_counter()
    smoothed = smooth_run(run, cfg, vo=vo)
    graph_s = time.perf_counter() - t0
    run = read_run(folder, cfg)  # a fresh reader: nothing decoded or cached yet
    timed = _TimedLoader(run.stereo.load)
    run = dataclasses.replace(run, stereo=dataclasses.replace(run.stereo, load=timed))
    t0 = time.perf_counter()
    feats = run_features(run, smoothed, cfg)
    features_s = time.perf_counter() - t0
    return ChainResult(
        folder, run, smoothed, feats, vo_s, graph_s, features_s, timed.seconds, timed.calls
    )


# ----------------------------------------------------------------------------- truth
def patch_truth(run: Run, table: pd.DataFrame) -> pd.DataFrame:
    """Per patch of ``table``: the time means over [t_start, t_end) of the simulator's
    vehicle f_r (``fr_true``), slip (``slip_true``), and the majority true label."""
    gt = run.ground_truth
    bounds = np.r_[table["t_start_ns"].to_numpy(np.int64), table["t_end_ns"].to_numpy()[-1]]
    g = patch_index(gt.t_ns, bounds)
    n = len(table)
    out = pd.DataFrame(
        {
            "fr_true": grouped_stats(gt.extra["f_r"], g, n)["mean"],
            "slip_true": grouped_stats(gt.slip, g, n)["mean"],
        }
    )
    lab = pd.Series(gt.labels)[g >= 0].groupby(g[g >= 0]).agg(lambda s: s.value_counts().index[0])
    out["label_true"] = None
    out.loc[lab.index, "label_true"] = lab.to_numpy()
    return out


def true_pose_at(run: Run, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True (x, y) (M, 2) and heading (M,) of the body at ``t_ns`` from the ground truth."""
    gt = run.ground_truth
    t = (np.asarray(t_ns, np.int64) - gt.t_ns[0]).astype(float)
    tg = (gt.t_ns - gt.t_ns[0]).astype(float)
    xy = np.column_stack([np.interp(t, tg, gt.position_xyz_m[:, k]) for k in range(2)])
    yaw = np.interp(t, tg, np.unwrap(gt.extra["yaw"]))
    return xy, yaw


def footprint_grid(
    xy: np.ndarray, yaw: np.ndarray, length_m: float, width_m: float, step_m: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """World x, y (M, K) of a ``step_m`` grid over each oriented footprint rectangle."""
    a = (np.arange(round(length_m / step_m)) + 0.5) * step_m - length_m / 2
    b = (np.arange(round(width_m / step_m)) + 0.5) * step_m - width_m / 2
    A, B = (m.ravel() for m in np.meshgrid(a, b, indexing="ij"))
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return xy[:, 0, None] + c * A - s * B, xy[:, 1, None] + s * A + c * B


def true_patch_colour(
    sim: Any,
    xy: np.ndarray,
    yaw: np.ndarray,
    length_m: float,
    width_m: float,
    observed_range_m: np.ndarray | None = None,
    haze_m: float | None = None,
    mip_level: float = 1.5,
) -> np.ndarray:
    """(M, 3) true c1c2c3 means (rad) of each footprint from a SimulatedRun's renderer.

    Per grid point (1 cm): the albedo of the point's class (texture tile at ``mip_level``,
    about the pixel footprint at 1-3 m, times the large-scale brightness and chroma field),
    as :class:`furrow.sim.render.StereoRenderer` computes it before shading, haze and noise;
    the sun's shading is a gain per point, which c1c2c3 ignores. With ``observed_range_m``
    (M,), what the camera sees from that range instead: the albedo shaded for the ground's
    slope (the renderer's Lambertian model) and mixed with the haze colour over ``haze_m``
    (default ``furrow.sim.render.HAZE_M``).
    """
    from furrow.features.colour import c1c2c3
    from furrow.sim import render
    from furrow.sim.texture import AMBIENT

    r = sim.renderer
    terrain = sim.terrain
    X, Y = footprint_grid(xy, yaw, length_m, width_m)
    x, y = X.ravel().astype(np.float32), Y.ravel().astype(np.float32)
    rgb = r.ground_albedo(x, y, mip_level).astype(np.float64)
    if observed_range_m is not None:
        _, zx, zy = terrain.render_geometry(x, y)
        sun = r.lighting.sun_dir
        lam = np.maximum((sun[2] - zx * sun[0] - zy * sun[1]) / np.sqrt(1 + zx**2 + zy**2), 0)
        shade = (AMBIENT + (1 - AMBIENT) * lam) * r.lighting.exposure
        shade /= AMBIENT + (1 - AMBIENT) * sun[2]
        rng = np.repeat(np.asarray(observed_range_m, float), X.shape[1])
        fog = np.exp(-rng / (render.HAZE_M if haze_m is None else haze_m))
        rgb = rgb * (shade * fog)[:, None] + render.SKY_HORIZON * (1.0 - fog)[:, None]
    return c1c2c3(rgb.reshape(*X.shape, 3)).mean(axis=1)


def true_patch_geometry(
    sim: Any, xy: np.ndarray, yaw: np.ndarray, length_m: float, width_m: float
) -> np.ndarray:
    """(M, 4) the four geometric features (:data:`GEOMETRIC_FEATURES`) of each footprint's
    true rendered surface (undulation, grades, furrows; the sub-millimetre roughness is not
    rendered), from a 1 cm grid of its heights."""
    from furrow.features.geometry import grouped_geometric_features

    X, Y = footprint_grid(xy, yaw, length_m, width_m)
    z, _, _ = sim.terrain.render_geometry(
        X.ravel().astype(np.float32), Y.ravel().astype(np.float32)
    )
    pts = np.column_stack([X.ravel(), Y.ravel(), np.asarray(z, float)])
    group = np.repeat(np.arange(X.shape[0]), X.shape[1])
    return grouped_geometric_features(pts, group, X.shape[0])


def observed_range(
    features: RunFeatures, smoothed: SmoothedRun, T_body_cam: np.ndarray, haze_m: float
) -> np.ndarray:
    """(M,) haze-equivalent range (m) from which each patch's points were seen: the range r
    with exp(-r / haze_m) equal to the mean of exp(-r_i / haze_m) over the patch's points
    (r_i from the smoothed camera pose of the frame that saw point i)."""
    pts, g = features.points, np.asarray(features.point_patch)
    n = len(features.table)
    out = np.full(n, np.nan)
    if len(pts) == 0:
        return out
    t_frames = np.unique(pts.t_ns)
    T = smoothed.interpolate(t_frames)["T_world_body"] @ T_body_cam
    k = np.searchsorted(t_frames, pts.t_ns)
    rng = np.linalg.norm(pts.xyz_m - T[k, :3, 3], axis=1)
    ok = g >= 0
    fog = grouped_stats(np.exp(-rng[ok] / haze_m), g[ok], n)["mean"]
    with np.errstate(divide="ignore", invalid="ignore"):
        return -haze_m * np.log(fog)


# ----------------------------------------------------------------------------- checks
@dataclass
class PatchAgreement:
    """Per-patch errors against the truth and the fractions within the targets."""

    table: pd.DataFrame  # one row per patch with the estimates, truths and errors
    fr_within: float  # fraction of valid proprio patches with |fr / fr_true - 1| <= 5 %
    slip_within: float  # fraction with |slip - truth| <= 2 sigma
    colour_within: float  # fraction of valid colour patches with all three means <= 0.01 rad
    colour_within_hazed: float  # the same against the hazed truth


def agreement(
    run: Run,
    smoothed: SmoothedRun,
    features: RunFeatures,
    sim: Any,
    haze_m: float,
    cfg: FurrowConfig | None = None,
) -> PatchAgreement:
    """Compare a run's FeatureTable with the truth (see the module docstring); ``sim`` is the
    SimulatedRun behind ``run`` (for its renderer), ``haze_m`` the haze it was rendered with."""
    cfg = cfg or FurrowConfig()
    tab = features.table.reset_index(drop=True)
    tr = patch_truth(run, tab)
    df = pd.concat([tab, tr], axis=1)
    df["fr_rel_err"] = df["fr"] / df["fr_true"] - 1.0
    sig_col = "slip_sigma" if "slip_sigma" in df else "slip_sigma_mean"
    df.attrs["slip_sigma_name"] = (
        "the patch mean's own" if sig_col == "slip_sigma" else "the mean keyframe sigma"
    )
    df["slip_sigma_used"] = df[sig_col]
    df["slip_z"] = (df["slip_mean"] - df["slip_true"]) / df[sig_col]
    df["slip_z_kf"] = (df["slip_mean"] - df["slip_true"]) / df["slip_sigma_mean"]
    mid = (df["t_start_ns"].to_numpy(np.int64) + df["t_end_ns"].to_numpy(np.int64)) // 2
    xy, yaw = true_pose_at(run, mid)
    L, W = cfg.patches.length_m, cfg.patches.width_m
    albedo = true_patch_colour(sim, xy, yaw, L, W)
    rng = observed_range(features, smoothed, cfg.sensors.T_body_cam(), haze_m)
    seen = np.nan_to_num(rng, nan=1.5)
    hazed = true_patch_colour(sim, xy, yaw, L, W, observed_range_m=seen, haze_m=haze_m)
    df["range_m"] = rng
    geo = true_patch_geometry(sim, xy, yaw, L, W)
    for k, name in enumerate(GEOMETRIC_FEATURES):
        df[f"{name}_true"] = geo[:, k]
    for k, ch in enumerate(("c1", "c2", "c3")):
        df[f"{ch}_true"] = albedo[:, k]
        df[f"{ch}_err"] = df[f"{ch}_mean"] - albedo[:, k]
        df[f"{ch}_err_hazed"] = df[f"{ch}_mean"] - hazed[:, k]
    pv = df["valid_proprio"].to_numpy(bool) & np.isfinite(df["fr_true"].to_numpy(float))
    cv = df["valid_colour"].to_numpy(bool)
    cerr = df[[f"{c}_err" for c in ("c1", "c2", "c3")]].abs().max(axis=1).to_numpy()
    herr = df[[f"{c}_err_hazed" for c in ("c1", "c2", "c3")]].abs().max(axis=1).to_numpy()
    sv = pv & np.isfinite(df["slip_z"].to_numpy(float))
    return PatchAgreement(
        table=df,
        fr_within=float(np.mean(np.abs(df["fr_rel_err"].to_numpy()[pv]) <= 0.05)),
        slip_within=float(np.mean(np.abs(df["slip_z"].to_numpy()[sv]) <= 2.0)),
        colour_within=float(np.mean(cerr[cv] <= 0.01)) if cv.any() else float("nan"),
        colour_within_hazed=float(np.mean(herr[cv] <= 0.01)) if cv.any() else float("nan"),
    )


def simulated_run_for(folder: Path) -> Any:
    """The SimulatedRun behind a cached folder (same route and seed: same textures,
    lighting and terrain), rebuilt in memory for its renderer and terrain."""
    from furrow.sim import build_run

    meta = json.loads((folder / "sim.json").read_text())
    res = tuple(meta["resolution"])
    return build_run(folder / "route.yaml", meta["seed"], resolution=res, images=True)


# ----------------------------------------------------------------------------- main
def _pct(x: np.ndarray, q: float) -> float:
    x = np.abs(np.asarray(x, float))
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if x.size else float("nan")


def main() -> None:
    from furrow.jobs.simulate import parse_resolution

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--routes", default="olive-grove,mixed,train-ploughed", help="comma-separated; '' for none"
    )
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument(
        "--haze-m", type=float, default=None, help="render with this haze distance (control)"
    )
    ap.add_argument("--no-timing", action="store_true", help="skip the 10-minute timing run")
    ap.add_argument("--cache", type=Path, default=CACHE)
    ap.add_argument(
        "--joint-slip-sigma",
        action="store_true",
        help="features.joint_patch_slip_sigma: judge slip against the patch mean's own sigma",
    )
    ap.add_argument("--duration", type=float, default=None, help="cut the routes (s)")
    ap.add_argument(
        "--timing-minutes", type=float, default=10.0, help="the timing run's length (minutes)"
    )
    # bench/ is on sys.path when this runs as a script (tests import this file by its path)
    from _common import parse_args

    quick = {
        "routes": "train-ploughed",
        "resolution": "160x120",
        "duration": 10.0,
        "timing_minutes": 0.15,
    }
    args = parse_args(ap, quick)
    res = parse_resolution(args.resolution)
    cfg = FurrowConfig()
    cfg.features.joint_patch_slip_sigma = args.joint_slip_sigma
    print(f"load average at start (1, 5, 15 min): {os.getloadavg()}")
    for route in [r for r in args.routes.split(",") if r]:
        folder = cached_bag(
            route, args.seed, res, args.duration, cache=args.cache, haze_m=args.haze_m
        )
        chain = run_chain(folder, cfg)
        sim = simulated_run_for(folder)
        haze_m = json.loads((folder / "sim.json").read_text())["haze_m"]
        ag = agreement(chain.run, chain.smoothed, chain.features, sim, haze_m, cfg)
        _print_agreement(route, args, ag, chain, cfg, haze_m)
    if not args.no_timing:
        timed = (640, 480) if args.timing_minutes == 10.0 else res
        _timing(args.cache, cfg, args.timing_minutes, timed)
    print(f"\nload average at end: {os.getloadavg()}")


def _print_agreement(route, args, ag, chain, cfg, haze_m) -> None:
    df = ag.table
    pv, cv = df["valid_proprio"], df["valid_colour"]
    sig_name = df.attrs.get("slip_sigma_name", "the mean keyframe sigma")
    print(
        f"\n{route} (seed {args.seed}, {args.resolution}, haze {haze_m:g} m): {len(df)} "
        f"patches, {int(pv.sum())} with proprio, {int(cv.sum())} with colour; labels "
        f"{sorted(set(df['label_true'].dropna()))}; "
        f"{int(chain.smoothed.stats.get('vo_factors', -1))} VO steps in the graph"
    )
    print(
        f"  f_r ({cfg.features.load_compensation}): {100 * ag.fr_within:.1f} % of patches "
        f"within 5 % of the truth (target >= 90 %); |rel err| median "
        f"{100 * _pct(df['fr_rel_err'][pv], 50):.2f} %, p90 "
        f"{100 * _pct(df['fr_rel_err'][pv], 90):.2f} %"
    )
    print(
        f"  slip: {100 * ag.slip_within:.1f} % within 2 sigma ({sig_name}; target >= "
        f"90 %); median sigma {df['slip_sigma_used'][pv].median():.4f}, |z| p90 "
        f"{_pct(df['slip_z'][pv], 90):.2f}; with the mean keyframe sigma "
        f"{df['slip_sigma_mean'][pv].median():.4f}: "
        f"{100 * np.mean(np.abs(df['slip_z_kf'][pv]) <= 2):.1f} %"
    )
    from furrow.graph.simeval import path_length_errors

    pl = path_length_errors(chain.smoothed, chain.run)
    bias = np.nanmean(df["slip_mean"] - df["slip_true"])
    print(
        f"  slip error, mean over patches {100 * bias:+.3f} %; path length against the true "
        f"distance: VO-only {100 * pl['vo']:+.3f} %, fused {100 * pl['fused']:+.3f} % "
        f"(the graph uses the run's GNSS: "
        f"{int(chain.smoothed.stats.get('gnss_factors', 0))} fixes)"
    )
    for ch in ("c1", "c2", "c3"):
        print(
            f"  {ch} mean: |err| vs albedo median {_pct(df[f'{ch}_err'][cv], 50):.4f}, p90 "
            f"{_pct(df[f'{ch}_err'][cv], 90):.4f} rad; vs as seen (haze) median "
            f"{_pct(df[f'{ch}_err_hazed'][cv], 50):.4f}, p90 "
            f"{_pct(df[f'{ch}_err_hazed'][cv], 90):.4f} rad"
        )
    gv = df["valid_geometric"].to_numpy(bool)
    geo = ", ".join(
        f"{name} {df[name][gv].median():.4g} vs {df[f'{name}_true'][gv].median():.4g}"
        for name in GEOMETRIC_FEATURES
    )
    print(f"  geometry, median estimate vs median truth: {geo}")
    print(
        f"  colour: {100 * ag.colour_within:.1f} % of patches with all three means within 0.01 "
        f"rad of the albedo (target >= 90 %); {100 * ag.colour_within_hazed:.1f} % of the "
        f"colour as seen through the haze (haze-equivalent range median "
        f"{np.nanmedian(df['range_m']):.2f} m)"
    )
    dur = (chain.run.imu.t_ns[-1] - chain.run.imu.t_ns[0]) * 1e-9
    print(
        f"  times: VO {chain.vo_s:.1f} s (when first run), graph {chain.graph_s:.1f} s, "
        f"features {chain.features_s:.1f} s ({chain.decode_s:.1f} s reading and decoding "
        f"{chain.n_frames} stereo pairs) for {dur:.0f} s of driving"
    )


def _timing(
    cache: Path,
    cfg: FurrowConfig,
    minutes: float = 10.0,
    resolution: tuple[int, int] = (640, 480),
) -> None:
    """Feature extraction on the 10-minute run (LONG_ROUTE, 640x480; shortened to ``minutes``
    at ``resolution`` when given: :func:`timing_route`), beside VO and graph."""
    from furrow.features.proprio import VehicleStates, proprio_feature_table

    route = timing_route(minutes)
    cut = None if minutes == 10.0 else 60.0 * minutes
    folder = cached_bag(route, 1, resolution, cut, cache=cache, versioned=False)
    chain = run_chain(folder, cfg)
    run, sm = chain.run, chain.smoothed
    t0 = time.perf_counter()
    proprio_feature_table(run, cfg, VehicleStates.from_smoothed(sm))
    proprio_s = time.perf_counter() - t0
    dur = (run.imu.t_ns[-1] - run.imu.t_ns[0]) * 1e-9
    tab = chain.features.table
    print(
        f"\ntiming, {route['name']} ({dur:.0f} s of driving, {len(run.stereo)} stereo "
        f"pairs at {resolution[0]}x{resolution[1]}, {len(tab)} patches, "
        f"{len(chain.features.points)} stitched points):"
    )
    print(
        f"  VO {chain.vo_s:.1f} s (when first run), graph {chain.graph_s:.1f} s; feature "
        f"extraction (run_features) {chain.features_s:.1f} s (target <= 10 s), of which "
        f"{chain.decode_s:.1f} s reading and decoding {chain.n_frames} PNG pairs from the bag "
        f"and {proprio_s:.1f} s the proprioceptive table (timed again on its own)"
    )
    print(f"  load average now: {os.getloadavg()}")


if __name__ == "__main__":
    main()
