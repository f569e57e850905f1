"""The paper's classifier tables on simulated runs (issue 7, Section 6.2, Tables 2-5).

Training: one straight single-terrain run per class (the ``train-*`` presets stretched to
46 m, 1 deg RMS undulation), 59 patches per class drawn from its patches that have every
modality (the paper's count). Test: independent runs (other seeds: other textures, lighting,
roughness and soil variation) sub-sampled to the paper's mix, 108 ploughed, 48 dirt road,
125 unploughed, 21 gravel. Features come from the real chain: ``furrow.jobs.simulate`` writes
a bag, which is read back, run through stereo VO, the factor graph and
``furrow.features.extract.run_features`` (``bench/features_sim.py``, ``run_chain``);
patch labels are the simulator's ground truth.

Prints, for each feature set of the ablation (colour, geometric, proprio, colour+proprio,
all), the paper's per-class table (recall, specificity, precision, accuracy, F1) and
confusion matrix on the held-out test set, then a summary over ``--draws`` random
sub-samples of the training and test patches (mean and spread of the overall accuracy), and
whether each combined set is at least as good as every single set.

Images are rendered at ``--resolution`` (default 320x240, half the simulator's default, to
fit the data budget of a shared 2-core machine: about 440 m of driving, 7,500 stereo pairs).
Bags and VO results are cached under ``--cache`` (default /tmp/furrow_sim_cache), so a rerun
costs the graph and the features only.

Run: ``.venv/bin/python bench/classify_sim.py [--resolution 320x240] [--draws 20]
[--out DIR] [--classes ploughed,...] [--runs-per-role N] [--duration S] [--patches N]``
(``--classes``, ``--runs-per-role``: part of the data set; ``--duration`` cuts every run;
``--patches``: N training and N test patches per class instead of the paper's counts;
``--quick``: ploughed and dirt road, one training and one test run each cut to 8 s at 160x120,
2 patches per class, 2 draws)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args  # noqa: E402
from features_sim import CACHE, cached_bag, route_variant, run_chain  # noqa: E402

from furrow.classify import holdout  # noqa: E402
from furrow.config import FurrowConfig  # noqa: E402
from furrow.eval.classifier import report_from_predictions, write_report  # noqa: E402
from furrow.features import table as ft  # noqa: E402
from furrow.features.table import concat_tables  # noqa: E402

CLASSES = ("ploughed", "dirt_road", "unploughed", "gravel")
PRESET = {
    "ploughed": "train-ploughed",
    "dirt_road": "train-dirt-road",
    "unploughed": "train-unploughed",
    "gravel": "train-gravel",
}
TRAIN_PER_CLASS = 59
TEST_COUNTS = {"ploughed": 108, "dirt_road": 48, "unploughed": 125, "gravel": 21}
FEATURE_SETS = ("colour", "geometric", "proprio", "colour+proprio", "all")


@dataclass(frozen=True)
class SimRun:
    """One simulated run of the data set: class, seed, length (m), role."""

    label: str
    seed: int
    length_m: float
    role: str  # "train" or "test"


DATASET: tuple[SimRun, ...] = (
    *(SimRun(c, 11 + k, 46.0, "train") for k, c in enumerate(CLASSES)),
    SimRun("ploughed", 21, 45.0, "test"),
    SimRun("ploughed", 22, 45.0, "test"),
    SimRun("dirt_road", 23, 45.0, "test"),
    SimRun("unploughed", 24, 50.0, "test"),
    SimRun("unploughed", 25, 50.0, "test"),
    SimRun("gravel", 26, 25.0, "test"),
)
"""Training runs (seeds 11-14, one per class) and test runs (seeds 21-26), sized so that
each class has more complete patches than the paper's count."""

COMPLETE = ("valid_colour", "valid_geometric", "valid_proprio")


def az_rms_zero_mean(run, smoothed, table: pd.DataFrame, cfg: FurrowConfig) -> np.ndarray:
    """Per-patch RMS of the vertical acceleration as ``az_rms_m_s2`` (gravity removed with
    the graph's tilt, low-passed at ``features.az_lowpass_hz``) but about the run's mean: the
    mean of a_z over a run is the accelerometer's z bias (the body does not leave the ground),
    which ``az_rms_m_s2`` keeps (diagnosis for the ablation; computed here)."""
    from scipy import signal

    from furrow.features.proprio import grouped_stats, patch_index, vertical_acceleration

    imu = run.imu
    accel = imu.accel_m_s2 @ cfg.sensors.R_body_imu().T
    tilt = smoothed.interpolate(imu.t_ns)["rpy_rad"][:, :2]
    az = vertical_acceleration(accel, tilt)
    fs_hz = 1e9 / float(np.median(np.diff(imu.t_ns)))
    sos = signal.butter(2, cfg.features.az_lowpass_hz, btype="low", fs=fs_hz, output="sos")
    az = signal.sosfiltfilt(sos, az)
    az -= az.mean()
    bounds = np.r_[table["t_start_ns"].to_numpy(np.int64), table["t_end_ns"].to_numpy()[-1]]
    return grouped_stats(az, patch_index(imu.t_ns, bounds), len(table))["rms"]


def dataset_of(classes=CLASSES, runs_per_role: int = 0) -> tuple[SimRun, ...]:
    """The runs of :data:`DATASET` of ``classes``, the first ``runs_per_role`` of each class and
    role (0: all)."""
    out, seen = [], {}
    for r in DATASET:
        key = (r.label, r.role)
        seen[key] = seen.get(key, 0) + 1
        if r.label in classes and (runs_per_role <= 0 or seen[key] <= runs_per_role):
            out.append(r)
    return tuple(out)


def run_tables(
    resolution: tuple[int, int],
    cache: Path = CACHE,
    cfg: FurrowConfig | None = None,
    dataset: tuple[SimRun, ...] = DATASET,
    duration_s: float | None = None,
) -> tuple[pd.DataFrame, dict[str, float]]:
    """The FeatureTable of every run of ``dataset`` (simulated, cut to ``duration_s`` when
    given, VO, graph, features; bags and VO cached) with a ``role`` column, and the summed
    wall times per step."""
    cfg = cfg or FurrowConfig()
    parts, times = [], {"vo_s": 0.0, "graph_s": 0.0, "features_s": 0.0}
    for r in dataset:
        route = route_variant(PRESET[r.label], r.length_m)
        folder = cached_bag(route, r.seed, resolution, duration_s, cache=cache, versioned=False)
        ch = run_chain(folder, cfg)
        t = ch.features.table.copy()
        t["role"] = r.role
        t["az_rms_zero_mean"] = az_rms_zero_mean(ch.run, ch.smoothed, t, cfg)
        parts.append(t)
        for k in times:
            times[k] += getattr(ch, k)
    return concat_tables(parts), times


def draw(
    table: pd.DataFrame, rng: np.random.Generator, counts: dict[str, tuple[int, int]] | None = None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Training (59 per class) and test (the paper's mix) patches drawn without replacement
    from the complete patches (every modality valid) of the training and test runs;
    ``counts``: class -> (training, test) patches instead."""
    counts = counts or {c: (TRAIN_PER_CLASS, TEST_COUNTS[c]) for c in CLASSES}
    ok = table[list(COMPLETE)].all(axis=1) & table["label"].isin(list(counts))
    t = table[ok]
    train, test = [], []
    for c, (n_train, n_test) in counts.items():
        for role, n, out in (("train", n_train, train), ("test", n_test, test)):
            pool = t[(t["role"] == role) & (t["label"] == c)]
            if len(pool) < n:
                raise RuntimeError(f"{c} ({role}): {len(pool)} complete patches, need {n}")
            out.append(pool.iloc[np.sort(rng.choice(len(pool), n, replace=False))])
    return pd.concat(train, ignore_index=True), pd.concat(test, ignore_index=True)


def ablation(
    table: pd.DataFrame,
    sets: tuple[str, ...],
    draws: int,
    cfg: FurrowConfig,
    seed: int = 0,
    counts: dict[str, tuple[int, int]] | None = None,
) -> dict[str, list[float]]:
    """Held-out overall accuracy of each feature set over ``draws`` random draws of the
    training and test patches (draw 0 is the one :func:`main` prints in full)."""
    rng = np.random.default_rng(seed)
    acc: dict[str, list[float]] = {fs: [] for fs in sets}
    for _ in range(draws):
        tr, te = draw(table, rng, counts)
        for fs in sets:
            rep = report_from_predictions(holdout(tr, te, fs, cfg.classifier))
            acc[fs].append(rep.overall_accuracy)
    return acc


def main() -> None:
    from furrow.jobs.simulate import parse_resolution

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--draws", type=int, default=20, help="random sub-samples for the spread")
    ap.add_argument("--cache", type=Path, default=CACHE)
    ap.add_argument("--out", type=Path, default=None, help="write CSV/Markdown/PNG reports here")
    ap.add_argument("--classes", default=",".join(CLASSES))
    ap.add_argument("--runs-per-role", type=int, default=0, help="runs per class and role")
    ap.add_argument("--duration", type=float, default=None, help="cut every run (s)")
    ap.add_argument("--patches", type=int, default=0, help="training and test patches per class")
    quick = {
        "resolution": "160x120",
        "draws": 2,
        "classes": "ploughed,dirt_road",
        "runs_per_role": 1,
        "duration": 8.0,
        "patches": 2,
    }
    args = parse_args(ap, quick)
    res = parse_resolution(args.resolution)
    cfg = FurrowConfig()
    classes = args.classes.split(",")
    dataset = dataset_of(classes, args.runs_per_role)
    n_patches = {
        c: (args.patches, args.patches) if args.patches else (TRAIN_PER_CLASS, TEST_COUNTS[c])
        for c in classes
    }
    print(f"load average at start (1, 5, 15 min): {os.getloadavg()}")
    t0 = time.perf_counter()
    table, times = run_tables(res, args.cache, cfg, dataset, args.duration)
    print(
        f"{len(dataset)} simulated runs at {args.resolution}: {len(table)} patches "
        f"(VO {times['vo_s']:.0f} s when first run, graph {times['graph_s']:.0f} s, "
        f"features {times['features_s']:.0f} s; {time.perf_counter() - t0:.0f} s in all)"
    )
    complete = table[list(COMPLETE)].all(axis=1)
    counts = table[complete].groupby(["role", "label"]).size().unstack(0)
    print(f"complete patches (every modality) per class and role:\n{counts.to_string()}")

    rng = np.random.default_rng(0)
    train, test = draw(table, rng, n_patches)
    print(
        f"\ndraw 0: {len(train)} training patches ({n_patches[classes[0]][0]} per class), "
        f"{len(test)} test patches {dict(test['label'].value_counts())}"
    )
    for fs in FEATURE_SETS:
        rep = report_from_predictions(holdout(train, test, fs, cfg.classifier))
        print(f"\n=== {fs} (held-out test runs) ===")
        print(rep.to_text())
        if args.out is not None:
            write_report(rep, args.out, stem=f"sim_{fs.replace('+', '_')}")
    ft.FEATURE_SETS["proprio_zm"] = ["fr", "slip_mean", "az_rms_zero_mean", "az_std_m_s2"]
    ft.MODALITIES["proprio_zm"] = "proprio"
    diag = ("proprio_zm", "colour+proprio_zm", "colour+geometric+proprio_zm")
    acc = ablation(table, FEATURE_SETS + diag, args.draws, cfg, counts=n_patches)
    print(
        f"\nablation: overall accuracy on the test mix, draw 0 and mean +- std over "
        f"{args.draws} draws of the training/test patches"
    )
    for fs in FEATURE_SETS + diag:
        a = 100 * np.asarray(acc[fs])
        print(
            f"  {fs:<28} {a[0]:5.1f} %   {a.mean():5.1f} +- {a.std():4.1f} %  "
            f"(min {a.min():.1f}, max {a.max():.1f})"
        )
    print(
        "  (*_zm: diagnosis, proprio with the RMS of a_z taken about the run's mean, i.e. "
        "without the accelerometer's z bias)"
    )
    singles = ("colour", "geometric", "proprio")
    for comb in ("colour+proprio", "all"):
        best = max(singles, key=lambda s: np.mean(acc[s]))
        ok0 = all(acc[comb][0] >= acc[s][0] for s in singles)
        okm = all(np.mean(acc[comb]) >= np.mean(acc[s]) for s in singles)
        wins = np.mean([all(acc[comb][d] >= acc[s][d] for s in singles) for d in range(args.draws)])
        print(
            f"  {comb} >= every single set: draw 0 {ok0}, on the mean {okm} (best single: "
            f"{best}); in {100 * wins:.0f} % of the draws"
        )
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
