"""Range-aware against range-blind far-range tile models on simulated parcels (issue 16).

Tiles of the cached ``parcels`` runs of ``bench/far_range.py`` (their smoothed poses from the
``furrow run`` outputs), every tile labelled by the simulator's truth raster at its ground
centre; the models are fitted on the tiles of all but one seed and scored on the held-out
seed's tiles, per range bin. Both kinds of ``FarRangeModel`` (gradient boosting, the default,
and logistic regression) see the same features; range-aware, gradient boosting also gets the
range, and the linear model one-hot range bins and their interactions with the features.

Run after ``bench/far_range.py``, with the options it was run with (the runs it lacks are
made as that bench makes them): ``.venv/bin/python bench/far_range_model.py [--seeds 1,2,3]
[--cache /tmp/furrow_far_range]`` (``--quick``: bench/far_range.py's quick runs, seeds 1 and 2)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import parse_args
from far_range import QUICK, add_arguments, feature_spec, prepare, test_dir

from furrow.config import FurrowConfig, load_config
from furrow.farrange import FarRangeModel, tile_run
from furrow.io import read_run
from furrow.jobs.map import PosesFromFile, truth_raster

BINS = ((0.0, 5.0), (5.0, 10.0), (10.0, 20.0))


def tiles_with_truth(cache: Path, spec: str, seed: int):
    sim = cache / "sims" / f"parcels-{seed}"
    out = test_dir(cache, spec, seed)
    cfg = load_config([out / "config.yaml"])
    run = read_run(sim, cfg)
    poses = PosesFromFile(out / "trajectory_tum.txt")
    tiles = tile_run(run.stereo, lambda t: poses.interpolate(t)["T_world_body"], cfg)
    truth = truth_raster(sim)
    # the smoothed frame is the truth's up to the SE(3) the ATE removes: a few cm, far below
    # the truth raster's blur at class boundaries, so tiles are looked up directly
    o, cs, lab = truth["origin_xy_m"], float(truth["cell_size_m"]), truth["labels"]
    i = np.clip(np.rint((tiles.xyz_m[:, 0] - o[0]) / cs).astype(int), 0, lab.shape[0] - 1)
    j = np.clip(np.rint((tiles.xyz_m[:, 1] - o[1]) / cs).astype(int), 0, lab.shape[1] - 1)
    names = np.asarray([str(n) for n in truth["class_names"]], dtype=object)
    return tiles, names[lab[i, j]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    args = parse_args(ap, {**QUICK, "seeds": "1,2"})  # leave one seed out: two at least
    cfg = FurrowConfig()
    prepare(args, cfg)  # the runs of bench/far_range.py, from its cache
    spec = feature_spec(args, cfg)
    seeds = [int(s) for s in args.seeds.split(",")]
    data = {s: tiles_with_truth(args.cache, spec, s) for s in seeds}
    print(
        "held-out seed  model         "
        + "  ".join(f"{lo:g}-{hi:g} m" for lo, hi in BINS)
        + "   all"
    )
    kinds = ("hgb", "linear")
    total = {(k, a): [0, 0] for k in kinds for a in (True, False)}
    for test in seeds:
        train = [s for s in seeds if s != test]
        x = np.concatenate([data[s][0].features for s in train])
        r = np.concatenate([data[s][0].range_m for s in train])
        y = np.concatenate([data[s][1] for s in train])
        tt, ty = data[test]
        for kind, aware in total:
            model = FarRangeModel(range_aware=aware, kind=kind).fit(x, r, y)
            ok = model.predict(tt.features, tt.range_m) == ty
            cells = []
            for lo, hi in BINS:
                m = (tt.range_m >= lo) & (tt.range_m < hi)
                cells.append(f"{100 * ok[m].mean():6.1f} %" if m.any() else "    n/a")
            total[kind, aware][0] += int(ok.sum())
            total[kind, aware][1] += ok.size
            name = f"{kind} {'aware' if aware else 'blind'}"
            print(f"{test:13d}  {name:<12}  " + "  ".join(cells) + f"  {100 * ok.mean():5.1f} %")
    for (kind, aware), (c, n) in total.items():
        how = "range-aware" if aware else "range-blind"
        print(f"pooled {kind} {how}: {100 * c / n:.1f} % of {n}")


if __name__ == "__main__":
    main()
