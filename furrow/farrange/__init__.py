"""Far-range terrain map (issue 16): near-range labels carried to all the ground the camera sees.

Training samples are image tiles of ground that the vehicle later felt (patches labelled by the
near-range classifier, or the training runs' labels), seen from keyframes before the vehicle got
there, at several ranges; an appearance model told the range labels the tiles covering the
visible ground out to ``map.far_range_m``; the tiles' class probabilities are fused into a
world-frame grid of ``map.cell_m`` cells (log-odds over views).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from furrow.config import FurrowConfig
from furrow.farrange.errors import FarRangeError
from furrow.farrange.fusion import (
    FarRangeMap,
    accuracy_by_range,
    build_far_range_map,
    dem_rmse,
    fuse_log_odds,
    patch_evidence,
    view_weight,
)
from furrow.farrange.labels import UNLABELLED, label_column, label_tiles
from furrow.farrange.model import FarRangeModel
from furrow.farrange.tiles import TILE_FEATURES, TileLayout, TileSet, tile_layout, tile_run
from furrow.streams import Run

__all__ = [
    "TILE_FEATURES",
    "FarRangeError",
    "FarRangeMap",
    "FarRangeModel",
    "FarRangeResult",
    "TileLayout",
    "TileSet",
    "UNLABELLED",
    "accuracy_by_range",
    "build_far_range_map",
    "dem_rmse",
    "far_range_map",
    "fuse_log_odds",
    "label_column",
    "label_tiles",
    "tile_layout",
    "tile_run",
    "view_weight",
]

log = logging.getLogger(__name__)


@dataclass
class FarRangeResult:
    """What :func:`far_range_map` made: the fused ``map``, the run's ``tiles`` with their
    ``labels`` (seen-before-felt, "" = none; save them with ``tiles.save`` to train on), the
    ``model`` used, the label ``column`` learnt from (None with a given model and no refit),
    ``notes`` for the report and ``stats`` (timings, counts)."""

    map: FarRangeMap
    tiles: TileSet
    labels: np.ndarray
    model: FarRangeModel
    column: str | None
    notes: list[str] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)


def far_range_map(
    run: Run,
    smoothed: Any,
    patches: pd.DataFrame | None,
    cfg: FurrowConfig,
    model: FarRangeModel | None = None,
    on_frame: Callable[[int, int], None] | None = None,
    refit: bool = False,
    training: Any = None,
) -> FarRangeResult:
    """The far-range terrain map of one run.

    Tiles every ``map.far_range_spacing_m`` of the smoothed path (``smoothed``: a
    :class:`furrow.graph.result.SmoothedRun`, or anything with ``interpolate(t_ns)
    ["T_world_body"]`` and ``position_xyz_m``), labels them from ``patches`` (the run's
    ``patches.csv`` table: ``predicted_label`` when the classifier ran, else ``label``) by
    the seen-before-felt rule, and classifies every tile with ``model`` (a trained far-range
    model; with ``refit`` it is fitted again on the run's labelled tiles instead) or, without
    one, with a range-aware model fitted on the run's own labelled tiles (self-supervised);
    the tile probabilities are fused into the grid of ``map.cell_m``. ``training`` (anything
    with ``features``, ``range_m`` and ``labels`` arrays: other runs' labelled tiles) joins the
    run's own labelled tiles when the model is fitted here.

    Raises:
        FarRangeError: the run has no stereo, or no model was given and no tile got a label.
    """
    if run.stereo is None or len(run.stereo) == 0:
        raise FarRangeError(
            f"{run.name}: no stereo images, so no far-range map; record stereo or set "
            "map.far_range: false"
        )
    notes: list[str] = []

    def pose_at(t_ns: np.ndarray) -> np.ndarray:
        return smoothed.interpolate(np.asarray(t_ns, np.int64))["T_world_body"]

    tiles = tile_run(run.stereo, pose_at, cfg, on_frame=on_frame)
    column = label_column(patches) if patches is not None and len(patches) else None
    labels = np.full(len(tiles), UNLABELLED, dtype=object)
    if column is not None:
        labels = label_tiles(tiles, patches, column)
    n_lab = int((labels != UNLABELLED).sum())
    n_extra = 0 if training is None else int((np.asarray(training.labels) != UNLABELLED).sum())
    classified = model is not None or n_lab + n_extra > 0
    if not classified:  # nothing felt to learn from: orthophoto and height only
        notes.append(
            "No far-range classes: no tile lies on a labelled patch seen before it was driven "
            "over and no far-range model was given, so only the orthophoto (map_rgb.tif) and the "
            "DEM (map_dem.tif) were made; run with a terrain model (--model) for the class layers."
        )
        column = None
        names, proba = ["unclassified"], np.ones((len(tiles), 1))
    else:
        if model is None or refit:
            if n_lab + n_extra == 0:
                raise FarRangeError(
                    f"{run.name}: no far-range tile lies on a labelled patch seen before it was "
                    "driven over, and the refit has nothing else to learn from; classify the "
                    "patches first or keep the given far-range model"
                )
            model = (
                FarRangeModel(kind=cfg.map.far_range_model)
                if model is None
                else FarRangeModel(
                    range_aware=model.range_aware,
                    kind=model.kind,
                    range_edges_m=model.range_edges_m,
                )
            )
            x, r, y = tiles.features, tiles.range_m, labels
            if n_extra:
                x = np.concatenate([x, np.asarray(training.features, float)])
                r = np.concatenate([r, np.asarray(training.range_m, float)])
                y = np.concatenate([y, np.asarray(training.labels, dtype=object)])
            model.fit(x, r, y)
            learnt = [f"the run's own {n_lab} labelled tiles ({column})"] if n_lab else []
            learnt += [f"{n_extra} tiles of the training runs"] if n_extra else []
            classes = ", ".join(model.class_names)
            notes.append(f"Far-range model fitted on {' and '.join(learnt)}: {classes}.")
            if len(model.class_names) == 1:
                notes.append(
                    f"Only {model.class_names[0]} was felt on this run, so the whole far-range "
                    "map is that class."
                )
        else:
            column = None
        names, proba = model.class_names, model.predict_proba(tiles.features, tiles.range_m)
    xy = np.asarray(smoothed.position_xyz_m, float)[:, :2]
    felt = patch_evidence(patches, names) if classified and patches is not None else None
    fmap = build_far_range_map(tiles, proba, names, xy, cfg.patches.width_m, patches=felt)
    fmap.classified = classified
    stats = {
        **tiles.stats,
        "n_tiles": len(tiles),
        "n_labelled_tiles": n_lab,
        "n_views": int(tiles.view_tile.size),
        "mapped_area_m2": float(fmap.seen.sum() * fmap.cell_m**2),
        "path_strip_area_m2": float(fmap.on_path.sum() * fmap.cell_m**2),
    }
    log.info(
        "%s: far-range map %d x %d cells from %d tiles (%.3f s per keyframe)",
        run.name,
        *fmap.shape,
        len(tiles),
        tiles.stats.get("seconds_per_keyframe", float("nan")),
    )
    return FarRangeResult(fmap, tiles, labels, model, column, notes, stats)
