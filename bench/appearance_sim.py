"""Is the simulated ground's appearance no easier than the real world's, and which colour
features hold on runs never seen? Colour sets on simulated near-range ground patches, grouped
by run (the headline) and 5-fold, against the real photographs.

No VO or graph: each run of the four training classes (presets ``train-<class>``: ploughed,
unploughed, dirt road, gravel; ``--seeds`` runs each, a different seed per run, so a
different sun, cloud cover, white balance and ground) is simulated with its truth poses, and
at a keyframe every ``--spacing`` m of travel the left camera's image is rendered and the
patch ``--ahead`` m in front of the body (``--half-width`` m to each side) is cut out along
its projected outline: the near-range patch the classifier sees. The crops are rendered once
and cached (``--cache``). Their features are those of the real photographs
(:func:`furrow.features.colour.image_colour_features`,
:func:`~furrow.features.colour.colour_ext_features`) and of issue 25's light-invariant set
(:func:`~furrow.features.colour.colour_inv_features`, the keyframe's ground below the patch
as the colour-constancy reference, as the pipeline's :mod:`furrow.features.patch_images`),
and the protocol is theirs: the same classifier and folds code
(:func:`furrow.eval.classifier.evaluate_classifier`). ``grouped`` (no run on both sides of a
fold: what a user with a new run has) is the headline, stratified ``kfold`` over patches
beside it, for each set in :data:`SETS`, the paper's ``colour`` first. The real photographs
(``FURROW_DATA``/terrain_images, 5 classes x 60) are classified in the same run when present
(each is its own run: kfold only).

Prints the simulated accuracy with the appearance effects of issue 16 off (``before``: the
look of before) and on (``after``, the defaults), and the real figure beside them.
``--real-stats`` prints the within-class spread of brightness and c1c2c3 over the real
photographs, from which the colour-drift defaults in furrow/sim/settings.py come.

Usage: .venv/bin/python bench/appearance_sim.py [--seeds 4] [--data DIR] [--real-stats]
[--photos-per-class N] [--folds 5] [--cache DIR] (``--quick``: the appearance of issue 16
only, 2 runs per class at 160x120, a keyframe every 2 m, 15 photographs per class, 2 folds)
"""

from __future__ import annotations

import argparse
import os
import pickle
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from _common import cache_dir, data_default, parse_args
from classify_images import first_per_class

from furrow.config import ClassifierConfig
from furrow.eval.classifier import evaluate_classifier
from furrow.features import table as ft
from furrow.features.colour import (
    COLOUR_EXT_FEATURES,
    COLOUR_FEATURES,
    COLOUR_INV_FEATURES,
    c1c2c3,
    colour_cc_features,
    colour_ext_features,
    colour_inv_features,
    image_colour_features,
    image_folder_table,
)
from furrow.features.table import finalize_table
from furrow.sim import build_run, load_route

CLASSES = ("ploughed", "unploughed", "dirt_road", "gravel")
LUMA = np.array([0.299, 0.587, 0.114])
CC_SET = "colour after constancy"
CC_COLUMNS = [f"{c}_cc12" for c in COLOUR_FEATURES]
"""The paper's 12 moments after the per-frame colour constancy (a bench-only set)."""
SETS = (
    ("colour", "the paper's 12 c1c2c3 moments, as the paper"),
    (CC_SET, "the same 12 after per-frame colour constancy (shades of grey, p = 6)"),
    ("colour_ext", "colour + coarse-scale moments, gradients, LBP (the set before issue 25)"),
    ("colour_inv", "the light-invariant set of issue 25 (44 values)"),
    ("colour_ext+colour_inv", "both"),
)


def patch_crop(sim, t_s: float, frame: int, ahead_m: tuple[float, float], half_width_m: float):
    """The left image at time ``t_s`` (frame ``frame``) cropped to the projected outline of
    the ground patch ``ahead_m`` in front of the body, +-``half_width_m`` aside: (rgb, mask,
    the whole image, the crop's top row), or None when the patch is not wholly in view."""
    r = sim.renderer
    T = sim.T_world_body(t_s)
    img = r.camera_image(T, 0, frame)
    u = np.linspace(ahead_m[0], ahead_m[1], 8)
    v = np.linspace(-half_width_m, half_width_m, 8)
    edge = np.concatenate(
        [
            np.column_stack([u, np.full(8, v[0])]),
            np.column_stack([np.full(8, u[-1]), v]),
            np.column_stack([u[::-1], np.full(8, v[-1])]),
            np.column_stack([np.full(8, u[0]), v[::-1]]),
        ]
    )
    xy = T[:2, 3] + edge @ T[:2, :2].T
    z = sim.terrain.geometry(xy[:, 0], xy[:, 1])[0]
    Tc = r.T_world_cam(T, 0)
    pc = (np.column_stack([xy, z]) - Tc[:3, 3]) @ Tc[:3, :3]
    cal = r.cal
    uv = np.column_stack(
        [cal.fx * pc[:, 0] / pc[:, 2] + cal.cx, cal.fy * pc[:, 1] / pc[:, 2] + cal.cy]
    )
    if (
        np.any(pc[:, 2] <= 0.1)
        or uv.min() < 0
        or np.any(uv.max(0) > [cal.width - 1, cal.height - 1])
    ):
        return None
    lo = np.floor(uv.min(0)).astype(int)
    hi = np.ceil(uv.max(0)).astype(int) + 1
    mask = np.zeros(img.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.round(uv).astype(np.int32)], 1)
    sl = (slice(lo[1], hi[1]), slice(lo[0], hi[0]))
    return img[sl], mask[sl] > 0, img, int(lo[1])


def sim_crops(
    appearance: bool,
    seeds: int,
    resolution: tuple[int, int],
    spacing_m: float,
    ahead_m,
    half_m,
    cache: Path | None = None,
) -> list[dict]:
    """Near-range patch crops of ``seeds`` runs per class, with the appearance effects on or
    off: per crop its class, run, frame, ``rgb`` and ``mask`` (:func:`patch_crop`) and
    ``ground``: the frame's rows from the patch's top edge down (the nearer ground the
    keyframe sees, 2x2-block averaged, uint8) for the per-frame colour constancy. Rendered
    once per setting and cached in ``cache`` (a pickle keyed by the arguments)."""
    key = (
        f"crops_{int(appearance)}_{seeds}_{resolution[0]}x{resolution[1]}_{spacing_m:g}_"
        f"{ahead_m[0]:g}-{ahead_m[1]:g}_{half_m:g}.pkl"
    )
    if cache is not None and (cache / key).is_file():
        with open(cache / key, "rb") as f:
            return pickle.load(f)
    crops = []
    for k, cls in enumerate(CLASSES):
        route = load_route(f"train-{cls.replace('_', '-')}")
        settings = route.settings.model_copy(update={"appearance": appearance})
        route = route.model_copy(update={"settings": settings})
        for j in range(seeds):
            seed = 100 * k + j + 1
            sim = build_run(route, seed=seed, resolution=resolution)
            m = sim.motion
            marks = np.arange(spacing_m, m.s_m[-1] - ahead_m[1], spacing_m)
            t_marks = np.interp(marks, m.s_m + 1e-9 * np.arange(m.s_m.size), m.t_s)
            for t in t_marks:
                frame = int(np.argmin(np.abs(sim.camera_t_s - t)))
                t_f = float(sim.camera_t_s[frame])
                got = patch_crop(sim, t_f, frame, ahead_m, half_m)
                if got is None:
                    continue
                rgb, mask, img, top = got
                below = img[top:].astype(np.float64)
                h, w = (below.shape[0] // 2) * 2, (below.shape[1] // 2) * 2
                ground = below[:h, :w].reshape(h // 2, 2, w // 2, 2, 3).mean(axis=(1, 3))
                crops.append(
                    {
                        "label": cls,
                        "run": f"{cls}-{seed}",
                        "frame": frame,
                        "rgb": rgb,
                        "mask": mask,
                        "ground": ground.round().astype(np.uint8),
                    }
                )
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        tmp = cache / f".{key}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            pickle.dump(crops, f, protocol=pickle.HIGHEST_PROTOCOL)
        tmp.replace(cache / key)
    return crops


def sim_table(crops: list[dict]) -> pd.DataFrame:
    """The FeatureTable of the crops (one row per patch): the ``colour``, ``colour_ext`` and
    ``colour_inv`` columns (the latter with the crop's keyframe ground as the colour-constancy
    reference, as the pipeline's :mod:`furrow.features.patch_images`), and the paper's 12
    moments after that per-frame colour constancy (:data:`CC_COLUMNS`)."""
    rows = []
    for c in crops:
        rgb, mask = c["rgb"], c["mask"]
        row = {
            "patch_id": len(rows),
            "run": c["run"],
            "source": f"sim:{c['run']}:{c['frame']}",
            "label": c["label"],
            "n_points": int(mask.sum()),
        }
        row.update(zip(COLOUR_FEATURES, image_colour_features(rgb, mask), strict=True))
        row.update(zip(COLOUR_EXT_FEATURES, colour_ext_features(rgb, mask), strict=True))
        ref = c["ground"]
        inv = colour_inv_features(rgb, mask, reference=ref)
        row.update(zip(COLOUR_INV_FEATURES, inv, strict=True))
        row.update(zip(CC_COLUMNS, colour_cc_features(rgb, mask, reference=ref), strict=True))
        rows.append(row)
    return finalize_table(pd.DataFrame(rows))


def spread(table: pd.DataFrame) -> pd.DataFrame:
    """Per class: the spread of the patches' mean c1c2c3 (std, rad)."""
    if table.empty:
        return pd.DataFrame()
    return table.groupby("label")[["c1_mean", "c2_mean", "c3_mean"]].std().round(4)


def real_stats(folder: Path) -> None:
    """Within-class spread of the real photographs' mean brightness (relative std) and mean
    c1c2c3 (std, rad): what the colour drift is set to match."""
    from furrow.features.colour import _load_rgba

    print("real photographs, per class: mean luma, its relative std; std of mean c1 c2 c3")
    for d in sorted(p for p in folder.iterdir() if p.is_dir()):
        lum, cc = [], []
        for f in sorted(d.iterdir()):
            rgb, m = _load_rgba(f)
            px = rgb[m].astype(float)
            lum.append((px @ LUMA).mean())
            cc.append(c1c2c3(px).mean(0))
        lum, cc = np.array(lum), np.array(cc)
        print(
            f"  {d.name:10s} {lum.mean():6.1f} {lum.std() / lum.mean():.3f}  "
            + " ".join(f"{v:.4f}" for v in cc.std(0))
        )


def accuracy_rows(table: pd.DataFrame, data: str, folds: ClassifierConfig, protocols, sets) -> list:
    """[data, set, patches, grouped, kfold] per set in ``sets`` (NaN: not run)."""
    rows = []
    for name in sets:
        acc = {}
        for protocol in protocols:
            rep = evaluate_classifier(table, name, protocol, folds)
            acc[protocol] = 100 * rep.overall_accuracy
        rows.append([data, name, len(table), acc.get("grouped", np.nan), acc.get("kfold", np.nan)])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=data_default(), help="default: FURROW_DATA")
    ap.add_argument("--seeds", type=int, default=4, help="runs per class")
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--spacing", type=float, default=0.7, help="keyframe spacing, m")
    ap.add_argument("--ahead", type=float, nargs=2, default=(1.3, 2.0), help="patch, m ahead")
    ap.add_argument(
        "--half-width",
        type=float,
        default=0.35,
        help="patch half width, m (the pipeline patch: 0.7 x 0.7 m)",
    )
    ap.add_argument("--only", choices=("before", "after"), default=None)
    ap.add_argument("--real-stats", action="store_true")
    ap.add_argument("--photos-per-class", type=int, default=0, help="real photographs (0: all)")
    ap.add_argument("--folds", type=int, default=5, help="folds of the cross-validations")
    ap.add_argument(
        "--cache",
        type=Path,
        default=cache_dir("furrow_appearance_sim"),
        help="folder of the rendered crops (default: in the temporary folder)",
    )
    quick = {
        "seeds": 2,
        "resolution": "160x120",
        "spacing": 2.0,
        "photos_per_class": 15,
        "folds": 2,
        "only": "after",
    }
    args = parse_args(ap, quick)
    from furrow.jobs.simulate import parse_resolution

    res = parse_resolution(args.resolution)
    folds = ClassifierConfig(n_splits=args.folds)
    ft.MODALITIES[CC_SET] = "colour"
    ft.FEATURE_SETS[CC_SET] = CC_COLUMNS
    summary = []
    photos = (args.data or Path("FURROW_DATA-not-set")) / "terrain_images"
    if photos.is_dir():
        if args.real_stats:
            real_stats(photos)
        if args.photos_per_class > 0:
            photos = first_per_class(photos, args.photos_per_class)
        real = image_folder_table(photos)
        # every photograph is its own run: grouped is the same protocol, not repeated; and
        # it has no wider view of the ground to take a colour-constancy reference from
        sets = [n for n, _ in SETS if n != CC_SET]
        summary += accuracy_rows(real, "real photographs (5 classes)", folds, ("kfold",), sets)
    else:
        print(f"{photos}: not found (set FURROW_DATA); the real figure is left out")
    modes = {"before": False, "after": True}
    for name, on in modes.items():
        if args.only and args.only != name:
            continue
        t0 = time.perf_counter()
        crops = sim_crops(
            on, args.seeds, res, args.spacing, args.ahead, args.half_width, args.cache
        )
        t1 = time.perf_counter()
        table = sim_table(crops)
        t2 = time.perf_counter()
        print(
            f"simulated, appearance {name}: {len(table)} patches (crops {t1 - t0:.0f} s, "
            f"features {t2 - t1:.0f} s); spread of the patches' mean c1c2c3 per class (rad):"
        )
        print(spread(table).to_string())
        data = f"simulated, appearance {name} (4 classes)"
        summary += accuracy_rows(table, data, folds, ("grouped", "kfold"), [n for n, _ in SETS])
        for set_name in ("colour_ext", "colour_inv"):
            rep = evaluate_classifier(table, set_name, "grouped", folds)
            conf = pd.DataFrame(rep.confusion, index=rep.classes, columns=rep.classes)
            print(f"confusion of {set_name} (rows true, columns predicted), grouped:")
            print(conf.to_string())
    print(
        f"=== accuracy (%): grouped by run (no run on both sides; the headline) and stratified "
        f"{args.folds}-fold over patches ==="
    )
    print("\n".join(f"  {n}: {d}" for n, d in SETS))
    s = pd.DataFrame(summary, columns=["data", "set", "patches", "grouped", "kfold"])
    print(s.round(1).astype(object).where(s.notna(), "-").to_string(index=False))
    la = os.getloadavg()
    print(
        f"load average (1/5/15 min): {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
