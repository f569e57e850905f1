"""Terrain classifier on the real Vulpi Husky runs (../shared/data/vulpi_husky).

Proprioceptive features on 0.70 m patches (wheel-speed travel, tilt from the low-passed
accelerometer; no slip in these logs). Prints, each with the paper's per-class tables:

- a plain reference: f_r with F_z = W/4, RMS and std of the raw f_z - g (no attitude, no
  filter), a linear SVM;
- the paper's set (f_r, RMS a_z, std a_z) with furrow's defaults, and the ablation over the
  load compensation (none / paper / extended) and the a_z low-pass (none / 2 Hz);
- the extended set ``proprio_ext`` and its ablation; ``proprio_dist`` (the vibration per metre
  of travel, speed-normalised); each without the run balancing of ``classifier.balance_runs``;
- ``proprio_ext`` under ``patches.mode: auto`` and ``time`` (2-s windows, none and half
  overlap);
- protocols: stratified 5-fold (the paper's), 5-fold grouped by run (DIRT_ROAD has one run
  and is left out: 3 classes), and a held-out test on the last run of each class.

Usage: .venv/bin/python bench/classify_vulpi.py [--data DIR] [--out DIR] [--quiet]
[--runs-per-class N] [--folds 5] (``--quick``: 2 runs per class, 2 folds, every section with
the first variant of each ablation)
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
from _common import data_default, parse_args, real_data

from furrow.classify import cross_validate, holdout
from furrow.config import FurrowConfig
from furrow.eval.classifier import evaluate_classifier, report_from_predictions, write_report
from furrow.features import table as ft
from furrow.features.proprio import (
    GRAVITY_M_S2,
    PROPRIO_FEATURES,
    grouped_stats,
    patch_index,
    proprio_feature_table,
)
from furrow.features.table import concat_tables
from furrow.io import read_runs
from furrow.metrics.classifier import expected_calibration_error


def tables_for(runs, cfg: FurrowConfig) -> pd.DataFrame:
    return concat_tables([proprio_feature_table(r, cfg) for r in runs])


def add_plain_reference(table: pd.DataFrame, runs) -> pd.DataFrame:
    """The plain reference: uncompensated f_r and the raw accelerometer z minus g."""
    parts = []
    for r in runs:
        t = table[table["run"] == r.name].copy()
        bounds = np.r_[t["t_start_ns"].to_numpy(), t["t_end_ns"].to_numpy()[-1]]
        st = grouped_stats(
            r.imu.accel_m_s2[:, 2] - GRAVITY_M_S2, patch_index(r.imu.t_ns, bounds), len(t)
        )
        t["ref_az_rms"], t["ref_az_std"] = st["rms"], st["std"]
        parts.append(t)
    # a bench-only named set, so that it runs through the same classifier and protocols
    ft.FEATURE_SETS["plain_reference"] = ["fr_uncomp", "ref_az_rms", "ref_az_std"]
    ft.MODALITIES["plain_reference"] = "proprio"
    return pd.concat(parts, ignore_index=True)


def first_runs_per_class(runs, n: int) -> list:
    """The first ``n`` runs of each class, in the order read."""
    seen: dict[str, int] = {}
    out = []
    for r in runs:
        seen[r.label] = seen.get(r.label, 0) + 1
        if seen[r.label] <= n:
            out.append(r)
    return out


def holdout_split(table: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Test = the last run of each class that has two or more runs; train = the rest."""
    runs = table.groupby("label")["run"].unique()
    test_runs = {sorted(v)[-1] for v in runs if len(v) >= 2}
    is_test = table["run"].isin(test_runs)
    return table[~is_test], table[is_test]


def evaluate_all(table, features, cfg, show, out, label=None):
    rows = []
    for protocol in ("kfold", "grouped", "holdout"):
        if protocol == "holdout":
            tr, te = holdout_split(table)
            rep = report_from_predictions(holdout(tr, te, features, cfg.classifier))
        else:
            rep = report_from_predictions(cross_validate(table, features, protocol, cfg.classifier))
        if show:
            print(rep.to_text())
        if out is not None:
            write_report(rep, out, stem=f"vulpi_{label or features}_{protocol}")
        rows.append(rep)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=data_default(), help="default: FURROW_DATA")
    ap.add_argument("--out", type=Path, default=None, help="write CSV/Markdown/PNG reports")
    ap.add_argument("--quiet", action="store_true", help="summary lines only")
    ap.add_argument(
        "--runs-per-class", type=int, default=0, help="the first N runs of each class (0: all)"
    )
    ap.add_argument("--folds", type=int, default=5, help="folds of the cross-validations")
    args = parse_args(ap, {"runs_per_class": 2, "folds": 2})
    show = not args.quiet

    def base() -> FurrowConfig:  # furrow's defaults with --folds
        c = FurrowConfig()
        c.classifier.n_splits = args.folds
        return c

    def variants_of(items) -> list:  # --quick: the first variant of each ablation
        return list(items)[:1] if args.quick else list(items)

    t0 = time.perf_counter()
    runs = read_runs(real_data("vulpi_husky", root=args.data))
    if args.runs_per_class > 0:
        runs = first_runs_per_class(runs, args.runs_per_class)
    t_read = time.perf_counter() - t0
    cfg = base()
    t0 = time.perf_counter()
    table = tables_for(runs, cfg)
    t_feat = time.perf_counter() - t0
    table = add_plain_reference(table, runs)
    dist = table.groupby("label")["run"].agg(["nunique", "size"])
    print(f"Vulpi Husky: {len(runs)} runs, {len(table)} patches of {cfg.patches.travel_m} m")
    print(dist.rename(columns={"nunique": "runs", "size": "patches"}).to_string())
    print(
        f"read {t_read:.2f} s, features {t_feat:.2f} s ({1e3 * t_feat / len(table):.2f} ms/patch)"
    )

    # signal magnitudes per class, against the paper's Fig. 12 (std of a_z, m/s^2)
    mags = table.groupby("label")[["fr_uncomp", "fr", "ref_az_std", "az_std_m_s2"]].mean()
    mags.columns = ["f_r (W/4)", "f_r (default)", "a_z std raw", "a_z std 2 Hz"]
    print(
        "\nper-class means (paper Fig. 12: a_z std dirt road 0.026, unploughed 0.053, "
        "gravel 0.063, ploughed 0.084 m/s^2)"
    )
    print(mags.round(3).to_string())

    summary = []

    def record(name, reps):
        summary.append([name] + [100 * r.overall_accuracy for r in reps])

    print("\n=== plain reference: f_r (W/4), raw f_z - g RMS and std, linear SVM ===")
    record(
        "plain reference (3 features)", evaluate_all(table, "plain_reference", cfg, show, args.out)
    )
    print("\n=== the paper's set, furrow defaults (extended compensation, a_z 2 Hz) ===")
    record("paper set [f_r, RMS a_z, std a_z]", evaluate_all(table, "proprio", cfg, show, args.out))
    print("\n=== proprio_ext (default C = 1) ===")
    record("proprio_ext", evaluate_all(table, "proprio_ext", cfg, show, args.out))
    print("\n=== proprio_dist (vibration per metre of travel, not per second) ===")
    record("proprio_dist", evaluate_all(table, "proprio_dist", cfg, show, args.out))
    record(
        "proprio_ext+proprio_dist",
        evaluate_all(table, "proprio_ext+proprio_dist", cfg, False, None, "ext_dist"),
    )

    # reliability of the calibrated probabilities on runs the model did not see
    ece = []
    for name in ("proprio", "proprio_ext", "proprio_dist"):
        pt = cross_validate(table, name, "grouped", cfg.classifier).table
        pt = pt[pt["predicted_label"].notna()]
        sc = pt[[c for c in pt.columns if c.startswith("score_")]].to_numpy()
        ok = (pt["predicted_label"] == pt["label"]).to_numpy()
        ece.append(f"{name} {100 * expected_calibration_error(np.nanmax(sc, axis=1), ok):.1f} %")
    print(f"\ncalibration, grouped CV, top-label ECE (10 bins): {', '.join(ece)}")

    print("\n=== ablations (summary lines) ===")
    for comp, lp in variants_of((c, f) for c in ("none", "paper", "extended") for f in (0.0, 2.0)):
        c = base()
        c.features.load_compensation, c.features.az_lowpass_hz = comp, lp
        t = tables_for(runs, c)
        reps = evaluate_all(t, "proprio", c, False, None)
        record(f"paper set, compensation {comp}, a_z low-pass {lp:g} Hz", reps)
    ext_cols = ft.FEATURE_SETS["proprio_ext"]
    variants = {
        "proprio_ext without band energies": [c for c in ext_cols if "_band" not in c],
        "paper set + band energies of a_z only": [
            c for c in ext_cols if c in PROPRIO_FEATURES or c.startswith("az_band")
        ],
        "paper set + accelerometer bands": [
            c for c in ext_cols if c in PROPRIO_FEATURES or c.startswith(("az_b", "ax_b", "ay_b"))
        ],
        "paper set + gyro bands": [
            c for c in ext_cols if c in PROPRIO_FEATURES or c.startswith(("gx_b", "gy_b", "gz_b"))
        ],
    }
    for name, cols in variants_of(variants.items()):
        ft.FEATURE_SETS["ablation"], ft.MODALITIES["ablation"] = cols, "proprio"
        record(
            f"{name} ({len([c for c in cols if c in table])} features)",
            evaluate_all(table, "ablation", cfg, False, None),
        )
    for mode, overlap in variants_of((("auto", 0.0), ("time", 0.0), ("time", 0.5))):
        cm = base()
        cm.patches.mode, cm.patches.window_overlap = mode, overlap
        tm = tables_for(runs, cm)
        kinds = tm["patch_kind"].value_counts().to_dict()
        reps = evaluate_all(tm, "proprio_ext", cm, False, None)
        record(f"proprio_ext, patches.mode {mode}, overlap {overlap:g} ({kinds})", reps)
    cb = base()
    cb.classifier.balance_runs = False
    for name in ("proprio", "proprio_ext", "proprio_dist"):
        reps = evaluate_all(table, name, cb, False, None)
        record(f"{name}, runs not balanced (classifier.balance_runs false)", reps)
    c01 = base()
    c01.classifier.C = 0.1
    record("proprio_ext, C = 0.1", evaluate_all(table, "proprio_ext", c01, False, None))
    for seed in variants_of((1, 2)):
        cs = base()
        cs.classifier.random_state = seed
        record(f"paper set, fold seed {seed}", evaluate_all(table, "proprio", cs, False, None))
        record(
            f"proprio_ext, fold seed {seed}", evaluate_all(table, "proprio_ext", cs, False, None)
        )

    print("\n=== summary: overall accuracy (%) ===")
    s = pd.DataFrame(
        summary, columns=["features", f"{args.folds}-fold", "grouped by run", "held-out runs"]
    )
    with pd.option_context("display.width", 200, "display.max_colwidth", 60):
        print(s.round(1).to_string(index=False))
    grouped_check = evaluate_classifier(table, "proprio", "grouped", cfg.classifier)
    print(f"\ngrouped CV left out: {', '.join(grouped_check.dropped_classes)} (one run)")
    la = os.getloadavg()
    print(
        f"load average (1/5/15 min): {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
