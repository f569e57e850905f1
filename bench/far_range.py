"""Far-range terrain map on simulated parcels (issue 16): accuracy by range, area, DEM, time.

Training as ``furrow demo`` does it: the four single-terrain ``train-*`` presets, each driven
out and back under two lights (``furrow.jobs.demo.training_routes``; ``--train-passes 1``: the
presets alone, one light each, the training before issue 25), cut to ``--train-duration`` s and
rendered at ``--resolution``, each go through ``furrow run`` (which
writes the run's far-range tiles, ``far_range_tiles.npz``), and ``furrow train`` fits the
patch classifier (``--features``; the config's default sets, as the demo trains, unless given)
and the far-range appearance model on them. Test: the
``parcels`` preset (fields, a yard and a headland beside and across the route, so most of what
the camera sees is ground the vehicle never touches) with ``--seeds``, each through
``furrow run`` with the model; the run refits the far-range model with its own near-range
patches as the patch classifier labelled them (self-supervised: proprioception supervises
appearance).

Prints per seed and pooled:

- the far-range class accuracy against the simulator's truth raster (``label_map.npz``) by
  the nearest range a cell was seen at (0-5, 5-10, 10-20 m), over cells the vehicle never
  drove on (targets >= 90 / 80 / 70 %);
- the mapped area against the path strip's area (target >= 20x);
- the DEM's height RMSE against the truth within 10 m of the path (target <= 3 cm);
- the far-range stage's time per keyframe against the VO's (same run, same machine);
- the same accuracies with the true near-range labels in place of the patch classifier's
  (``furrow map`` on a copy of the output whose patches.csv keeps only the truth ``label``),
  which separates the far-range method's own error from the near-range classifier's that it
  inherits end to end.

- where the far-range tiles are put on the ground against the truth (:func:`placement`: true
  poses, so the placement's own error), median and 90th percentile by range, on the keyframe's
  fitted plane alone beyond 8 m (the placement before issue 25) and on the ground surface
  corrected by the keyframe's far stereo (``furrow.farrange.tiles``, the placement used).

Simulations and the training runs' outputs are cached under ``--cache`` (reused when their
route, seed, duration and resolution match). Everything is simulated: there is no real log
with a far-range truth.

Run: ``.venv/bin/python bench/far_range.py [--seeds 1,2,3] [--resolution 320x240]
[--train-duration 16] [--train-passes 2] [--test-duration S]`` (``--test-duration`` cuts the
parcels runs; ``--quick``: seed 1, the four presets alone as 8 s training runs and 8 s of
parcels at 160x120, cached apart from the full-size runs)
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
from _common import cache_dir, parse_args

from furrow.config import FurrowConfig
from furrow.jobs.demo import DemoSettings, _sim_cached, _sim_key, _simulate_task, training_routes
from furrow.jobs.run import run_pipeline
from furrow.jobs.train import train_model
from furrow.sim import load_route

BINS = ("0-5", "5-10", "10-20")
BINS_M = ((0.0, 5.0), (5.0, 10.0), (10.0, 20.0))
TARGETS = {"0-5": 0.90, "5-10": 0.80, "10-20": 0.70}


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def simulated(route_name: str, seed: int, duration_s, resolution, cache: Path, route=None) -> Path:
    """The simulation of ``route`` (default: the preset ``route_name``) with ``seed``, from the
    cache when its stamp matches."""
    route = load_route(route_name) if route is None else route
    key = _sim_key(route, seed, duration_s, resolution, "jpeg")
    folder = cache / "sims" / f"{route_name}-{seed}"
    if not _sim_cached(folder, key):
        t0 = time.perf_counter()
        _simulate_task(route, key, folder, FurrowConfig())
        print(f"  simulated {folder.name} in {time.perf_counter() - t0:.0f} s", flush=True)
    return folder


def feature_spec(args: argparse.Namespace, cfg: FurrowConfig) -> str:
    """The patch classifier's sets: ``--features``, else the config's (as furrow demo trains)."""
    return args.features or cfg.classifier.features


def test_dir(cache: Path, spec: str, seed: int) -> Path:
    """The output of the parcels run ``seed`` labelled by the ``spec`` patch classifier."""
    return cache / "test" / spec / f"parcels-{seed}"


def processed(sim: Path, out: Path, cfg: FurrowConfig, model: Path | None = None) -> dict:
    """``furrow run`` on ``sim`` into ``out`` (an output is reused when its metrics.json records
    the same config hash and input checksum, and, for a test run, is newer than the model)."""
    from furrow.config import config_hash
    from furrow.io import input_checksum

    m = out / "metrics.json"
    newer = model is None or (
        m.is_file() and m.stat().st_mtime > (model / "model.json").stat().st_mtime
    )
    if newer and m.is_file():  # a test run is reused only when made with this very model
        old = json.loads(m.read_text())
        if old.get("config_hash") == config_hash(cfg) and old.get("input_checksum") == (
            input_checksum(sim)
        ):
            return old
    t0 = time.perf_counter()
    res = run_pipeline(sim, out, cfg, model)
    print(f"  furrow run {sim.name} in {time.perf_counter() - t0:.0f} s", flush=True)
    return res.metrics


def with_true_near_labels(out: Path, model: Path) -> dict:
    """``furrow map`` on a copy of the test output whose patches.csv has only the truth
    labels: the far-range map self-supervised from correct near-range labels."""
    import shutil

    import pandas as pd

    from furrow.jobs.map import map_output_dir

    copy = out.parent / f"{out.name}-true-near"
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(out, copy)
    p = pd.read_csv(copy / "patches.csv")
    drop = [c for c in p.columns if c.startswith(("predicted", "score_"))]
    p.drop(columns=drop).to_csv(copy / "patches.csv", index=False)
    return map_output_dir(copy, model)


def true_poses(sim: Path):
    """``pose_at(t_ns) -> (M, 4, 4)`` from the simulator's ground_truth.csv (nearest sample)."""
    from scipy.spatial.transform import Rotation

    gt = pd.read_csv(
        sim / "ground_truth.csv", usecols=["t_ns", "x", "y", "z", "qw", "qx", "qy", "qz"]
    )
    t = gt["t_ns"].to_numpy(np.int64)
    R = Rotation.from_quat(gt[["qx", "qy", "qz", "qw"]].to_numpy()).as_matrix()
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = gt[["x", "y", "z"]].to_numpy()

    def pose_at(t_ns):
        j = np.clip(np.searchsorted(t, np.asarray(t_ns, np.int64)), 0, len(t) - 1)
        return T[j]

    return pose_at


def height_fn(sim: Path):
    """Bilinear height of the truth raster, ``f(x, y) -> z`` (world, m)."""
    with np.load(sim / "label_map.npz") as z:
        h = z["height_m"].astype(float)
        cs = float(z["cell_size_m"])
        o = np.asarray(z["origin_xy_m"], float)

    def f(x, y):
        fi = np.clip((x - o[0]) / cs, 0, h.shape[0] - 1.001)
        fj = np.clip((y - o[1]) / cs, 0, h.shape[1] - 1.001)
        i, j = np.floor(fi).astype(np.int64), np.floor(fj).astype(np.int64)
        a, b = fi - i, fj - j
        return (
            h[i, j] * (1 - a) * (1 - b)
            + h[i + 1, j] * a * (1 - b)
            + h[i, j + 1] * (1 - a) * b
            + h[i + 1, j + 1] * a * b
        )

    return f


def ray_ground(c: np.ndarray, d: np.ndarray, height, t_max: float = 40.0, step: float = 0.02):
    """(N, 3) first crossing of rays c + t d (d unit, world) with the ground ``height``;
    NaN where a ray does not meet it within ``t_max``."""
    out = np.full((len(c), 3), np.nan)
    ts = np.arange(0.0, t_max, step)
    for k in range(0, len(c), 2000):
        cc, dd = c[k : k + 2000], d[k : k + 2000]
        p = cc[:, None, :] + ts[None, :, None] * dd[:, None, :]
        above = p[..., 2] - height(p[..., 0], p[..., 1])
        below = above < 0
        hit = below.any(axis=1)
        j = np.argmax(below, axis=1)
        j0 = np.maximum(j - 1, 0)
        r = np.arange(len(cc))
        a0, a1 = above[r, j0], above[r, j]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ts[j0] + step * np.where(a0 != a1, a0 / (a0 - a1), 0.0)
        q = cc + t[:, None] * dd
        q[~hit | (j == 0)] = np.nan
        out[k : k + 2000] = q
    return out


def placement(
    sim: Path, cfg: FurrowConfig, far_stereo: bool = True, every: int = 1
) -> pd.DataFrame:
    """Where ``tile_run`` puts each tile's ground centre, against where the tile's centre ray
    really meets the ground: the keyframes (one per ``map.far_range_spacing_m``; ``every``:
    every n-th only) tiled with the simulator's TRUE body pose, so that the pose's error is
    left out and only the placement's own is measured (stereo depth, or the ground a far tile
    is put on); the true ground point is the ray's first crossing of the truth's height raster
    (``label_map.npz``, 5 cm cells, bilinear). One row per tile: true range, 3-D error, signed
    error along the ray (+: placed too far), source. ``far_stereo`` False: the fitted plane
    alone beyond ``map.far_range_stereo_m`` (the placement before issue 25)."""
    from furrow.farrange.tiles import tile_run
    from furrow.io import read_run

    run = read_run(sim, cfg)
    pose_at = true_poses(sim)
    from furrow.features.patches import select_frames

    st = run.stereo
    frames = select_frames(st.t_ns, st.t_ns, pose_at(st.t_ns), cfg.map.far_range_spacing_m)
    tiles = tile_run(st, pose_at, cfg, frame_indices=frames[::every], far_stereo=far_stereo)
    T_bc = cfg.sensors.T_body_cam()
    T_wc = pose_at(tiles.t_ns) @ T_bc
    c = T_wc[:, :3, 3]
    d = tiles.xyz_m - c
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    truth = ray_ground(c, d, height_fn(sim))
    err = tiles.xyz_m - truth
    return pd.DataFrame(
        {
            "range_true_m": np.hypot(truth[:, 0] - c[:, 0], truth[:, 1] - c[:, 1]),
            "error_m": np.linalg.norm(err, axis=1),
            "along_m": np.einsum("ij,ij->i", err, d),
            "source": tiles.source,
        }
    )


def placement_summary(df: pd.DataFrame) -> str:
    parts = []
    for lo, hi in BINS_M:
        g = df[(df.range_true_m >= lo) & (df.range_true_m < hi)]
        if len(g) == 0:
            parts.append(f"{lo:.0f}-{hi:.0f} m: n/a")
            continue
        parts.append(
            f"{lo:.0f}-{hi:.0f} m: median {g.error_m.median():.2f} p90 "
            f"{g.error_m.quantile(0.9):.2f} signed {g.along_m.median():+.2f} ({len(g)})"
        )
    return "; ".join(parts)


def table(rows, title: str) -> None:
    print(f"\n{title}")
    head = "seed  " + "  ".join(f"{b + ' m':>13}" for b in BINS)
    print(head + "  area x strip  DEM RMSE  s/kf far  s/kf VO  patch acc")
    pooled = {b: [0, 0] for b in BINS}
    for seed, fr, pacc in rows:
        acc = fr.get("accuracy_by_range", {})
        for b in BINS:
            pooled[b][0] += int(acc.get(b, {}).get("correct", 0))
            pooled[b][1] += int(acc.get(b, {}).get("cells", 0))
        cells = "  ".join(
            f"{pct(acc.get(b, {}).get('accuracy'))} ({acc.get(b, {}).get('cells', 0):5d})"
            for b in BINS
        )
        dem = fr.get("dem_rmse_m")
        print(
            f"{seed:4d}  {cells}  {fr.get('area_ratio') or float('nan'):12.1f}  "
            f"{100 * (dem if dem is not None else float('nan')):6.2f} cm  "
            f"{fr.get('time_per_keyframe_s') or float('nan'):8.3f}  "
            f"{fr.get('vo_time_per_keyframe_s') or float('nan'):7.3f}  {pct(pacc)}"
        )
    cells = "  ".join(
        f"{pct(c / n if n else float('nan'))} ({n:5d})" for c, n in (pooled[b] for b in BINS)
    )
    print(f"pool  {cells}")
    verdict = [
        f"{b} m {'met' if n and c / n >= TARGETS[b] else 'MISSED'} (target {TARGETS[b]:.0%})"
        for b, (c, n) in pooled.items()
    ]
    print("targets: " + "; ".join(verdict))


def pct(v) -> str:
    return "   n/a" if v is None or not np.isfinite(v) else f"{100 * v:5.1f}%"


QUICK = {
    "seeds": "1",
    "resolution": "160x120",
    "train_duration": 8.0,
    "train_passes": 1,
    "test_duration": 8.0,
    "cache": cache_dir("furrow_far_range_quick"),
}
"""``--quick`` (bench/far_range_model.py's too, with two seeds): its own cache folder, since the
simulations are cached by route and seed."""


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The options that make the runs (shared with bench/far_range_model.py)."""
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--train-duration", type=float, default=DemoSettings().train_duration_s)
    ap.add_argument(
        "--train-passes",
        type=int,
        default=DemoSettings().train_passes,
        help="runs per training preset: 2 out and back under two lights (the demo's), 1 the preset",
    )
    ap.add_argument("--test-duration", type=float, default=None, help="cut the parcels runs (s)")
    ap.add_argument(
        "--features",
        default=None,
        help="the patch classifier's sets (default: classifier.features, as furrow demo trains)",
    )
    ap.add_argument("--cache", type=Path, default=cache_dir("furrow_far_range"))


def prepare(args: argparse.Namespace, cfg: FurrowConfig) -> tuple[Path, dict[int, dict]]:
    """The trained model (training runs simulated and processed, reused from the cache) and
    each test seed's ``furrow run`` metrics (``args``: see :func:`add_arguments`)."""
    seeds = [int(s) for s in args.seeds.split(",")]
    res = tuple(int(v) for v in args.resolution.split("x"))
    cache = args.cache
    runs = []
    for i, (name, route) in enumerate(training_routes(args.train_passes).items()):
        sim = simulated(name, 100 + i, args.train_duration, res, cache, route)
        processed(sim, cache / "runs" / name, cfg)
        runs.append(cache / "runs" / name)
    spec = feature_spec(args, cfg)
    model = cache / f"model-{spec}"
    stamp = model / "model.json"
    if not stamp.is_file() or any(
        (r / "metrics.json").stat().st_mtime > stamp.stat().st_mtime for r in runs
    ):
        t0 = time.perf_counter()
        trained = train_model(runs, model, spec, cfg)
        print(
            f"  furrow train: {trained.features} on {trained.n_patches} patches, "
            f"{trained.far_range_tiles} far-range tiles, in {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
    tests = {}
    for seed in seeds:
        sim = simulated("parcels", seed, args.test_duration, res, cache)
        tests[seed] = processed(sim, test_dir(cache, spec, seed), cfg, model)
    return model, tests


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    args = parse_args(ap, QUICK)
    cfg = FurrowConfig()
    print(
        f"far-range bench: seeds {args.seeds}, {args.resolution}; load before {load()}", flush=True
    )
    model, tests = prepare(args, cfg)
    spec = feature_spec(args, cfg)
    rows, oracle = [], []
    for seed, m in tests.items():
        out = test_dir(args.cache, spec, seed)
        pacc = m.get("classification", {}).get("accuracy")
        rows.append((seed, m.get("far_range", {}), pacc))
        oracle.append((seed, with_true_near_labels(out, model), None))

    place = {}
    for seed in tests:
        sim = args.cache / "sims" / f"parcels-{seed}"
        place[seed] = {fs: placement(sim, cfg, far_stereo=fs) for fs in (False, True)}

    print(f"\nload after {load()}")
    table(rows, f"end to end: near-range labels from the {spec} patch classifier")
    table(oracle, "the far-range method alone: the true near-range labels (furrow map)")
    print("\ntile placement against the truth (true poses): 3-D error of the ground centre (m)")
    for fs, name in ((False, "plane beyond 8 m (before)"), (True, "stereo ground surface")):
        for seed, d in place.items():
            print(f"{seed:4d}  {name}: {placement_summary(d[fs])}")
        pooled = pd.concat([d[fs] for d in place.values()])
        print(f"pool  {name}: {placement_summary(pooled)}")


if __name__ == "__main__":
    main()
