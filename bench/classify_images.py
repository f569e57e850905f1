"""Colour classifier on the real terrain photographs (../shared/data/terrain_images: 5 classes
x 60 RGBA crops, alpha = surface mask). Stratified 5-fold cross-validation (every image is
independent, so grouped CV is the same protocol here).

Prints the paper's 12 c1c2c3 moments alone, the ``colour_ext`` set (moments on a 4x4-block
coarser scale, contrast-normalised gradient statistics, LBP^riu2 texture histogram) and the
light-invariant ``colour_inv`` set of issue 25 (alone and beside colour_ext), each grouped by
run and 5-fold with the per-class tables, then an ablation of the ``colour_ext`` groups and
three fold seeds.

Usage: .venv/bin/python bench/classify_images.py [--data DIR] [--out DIR] [--quiet]
[--per-class N] [--groups lbp,...] [--seeds 1,2] [--folds 5]
(``--quick``: 15 photographs per class, 2 folds, the LBP ablation, no further fold seed)
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
from _common import cache_dir, data_default, parse_args, real_data

from furrow.config import ClassifierConfig
from furrow.eval.classifier import evaluate_classifier, write_report
from furrow.features import table as ft
from furrow.features.colour import COLOUR_EXT_FEATURES, COLOUR_FEATURES, image_folder_table

GROUPS = {
    "coarse-scale moments": [c for c in COLOUR_EXT_FEATURES if c.endswith("_s4")],
    "gradient statistics": ["grad_mean", "grad_std"],
    "LBP texture histogram": [c for c in COLOUR_EXT_FEATURES if c.startswith("lbp_")],
}
SETS = ("colour", "colour_ext", "colour_inv", "colour_ext+colour_inv")
"""The paper's 12 moments, its extension of before issue 25 and the light-invariant set of
issue 25, alone and beside colour_ext."""
GROUP_KEYS = dict(zip(("s4", "gradients", "lbp"), GROUPS, strict=True))


def first_per_class(folder: Path, n: int) -> Path:
    """A folder of links to the first ``n`` photographs of each class sub-folder of ``folder``
    (in the temporary folder; made once)."""
    out = cache_dir(f"furrow_terrain_images_{n}")
    for d in sorted(p for p in folder.iterdir() if p.is_dir()):
        (out / d.name).mkdir(parents=True, exist_ok=True)
        for f in sorted(d.iterdir())[:n]:
            link = out / d.name / f.name
            try:
                link.symlink_to(f.resolve())
            except FileExistsError:  # made before (or by another bench at the same time)
                pass
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=data_default(), help="default: FURROW_DATA")
    ap.add_argument("--out", type=Path, default=None, help="write CSV/Markdown/PNG reports")
    ap.add_argument("--quiet", action="store_true", help="summary lines only")
    ap.add_argument("--per-class", type=int, default=0, help="photographs per class (0: all)")
    ap.add_argument("--groups", default=",".join(GROUP_KEYS), help="ablation groups")
    ap.add_argument("--seeds", default="1,2", help="further fold seeds")
    ap.add_argument("--folds", type=int, default=5, help="folds of the cross-validation")
    args = parse_args(ap, {"per_class": 15, "groups": "lbp", "seeds": "", "folds": 2})
    folds = ClassifierConfig(n_splits=args.folds)
    folder = real_data("terrain_images", root=args.data)
    if args.per_class > 0:
        folder = first_per_class(folder, args.per_class)
    t0 = time.perf_counter()
    table = image_folder_table(folder)
    t_feat = time.perf_counter() - t0
    print(f"terrain photographs: {len(table)} images, {table['label'].nunique()} classes")
    print(f"features {t_feat:.2f} s ({1e3 * t_feat / len(table):.1f} ms/image)\n")
    summary = []
    for features in SETS:
        accs = []
        for protocol in ("grouped", "kfold"):
            rep = evaluate_classifier(table, features, protocol, folds)
            accs.append(100 * rep.overall_accuracy)
            if protocol == "kfold" and not args.quiet:
                print(rep.to_text())
            if args.out is not None:
                write_report(rep, args.out, stem=f"images_{features}_{protocol}")
        n_feat = sum(len(ft.set_columns(table, s)) for s in features.split("+"))
        summary.append([f"{features} ({n_feat} features)", *accs, 100 * rep.macro_f1])
    for name in (GROUP_KEYS[k] for k in args.groups.split(",") if k):
        cols = GROUPS[name]
        ft.MODALITIES["ablation"] = "colour"
        ft.FEATURE_SETS["ablation"] = COLOUR_FEATURES + cols
        plus = evaluate_classifier(table, "ablation", "kfold", folds)
        ft.FEATURE_SETS["ablation"] = COLOUR_FEATURES + [
            c for c in COLOUR_EXT_FEATURES if c not in cols
        ]
        minus = evaluate_classifier(table, "ablation", "kfold", folds)
        summary.append(
            [f"colour + {name}", np.nan, 100 * plus.overall_accuracy, 100 * plus.macro_f1]
        )
        summary.append(
            [f"colour_ext - {name}", np.nan, 100 * minus.overall_accuracy, 100 * minus.macro_f1]
        )
    for seed in (int(x) for x in args.seeds.split(",") if x):
        cfg = ClassifierConfig(random_state=seed, n_splits=args.folds)
        for features in SETS:
            rep = evaluate_classifier(table, features, "kfold", cfg)
            summary.append(
                [
                    f"{features}, fold seed {seed}",
                    np.nan,
                    100 * rep.overall_accuracy,
                    100 * rep.macro_f1,
                ]
            )
    print(
        f"=== summary (%): grouped by run (each photograph its own run) and stratified "
        f"{args.folds}-fold; macro F1 of the {args.folds}-fold ==="
    )
    s = pd.DataFrame(summary, columns=["features", "grouped", "kfold", "macro F1"])
    print(s.round(1).astype(object).where(s.notna(), "-").to_string(index=False))
    la = os.getloadavg()
    print(
        f"load average (1/5/15 min): {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
