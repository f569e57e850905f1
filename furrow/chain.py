"""The chain from raw input to FeatureTables, in one place of the pipeline layer: a folder of
terrain photographs (class sub-folders), an output folder of ``furrow run`` / ``furrow features``
(its ``patches.csv``), or anything a furrow reader reads (a proprio CSV tree, a bag, ...), one
table per run; a run with stereo goes through VO and the factor graph first.

``furrow train``/``classify`` (:mod:`furrow.train`), ``furrow eval classifier``
(:mod:`furrow.eval.classifier`) and ``furrow features`` call it here."""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from furrow.config import FurrowConfig
from furrow.errors import ReaderError
from furrow.features.colour import image_folder_table, is_image_folder
from furrow.features.proprio import VehicleStates, proprio_feature_table
from furrow.features.table import concat_tables
from furrow.run import Run

__all__ = [
    "FeaturesReport",
    "feature_table_from_paths",
    "features_to_folder",
    "feature_tables_from_path",
    "read_patch_table",
    "run_feature_table",
]

log = logging.getLogger(__name__)


def run_feature_table(
    run: Run, config: FurrowConfig | None = None, states: VehicleStates | None = None
) -> pd.DataFrame:
    """The FeatureTable of one run from the streams it has. A run with stereo images is
    smoothed first (VO + factor graph) and gets the full table on the optimised poses
    (:func:`furrow.features.extract.run_features`: proprio, colour, geometry); a run without
    gets proprioceptive features on patches of ``patches.travel_m`` travelled.

    Raises:
        DataError: the run lacks the IMU or wheel data patches are cut from.
    """
    cfg = config or FurrowConfig()
    if run.stereo is not None and states is None:
        from furrow.estimation.vo import run_vo
        from furrow.features.extract import run_features
        from furrow.graph import smooth_run

        vo = run_vo(run.stereo, cfg.vo) if cfg.graph.use_vo else None
        return run_features(run, smooth_run(run, cfg, vo=vo), cfg).table
    return proprio_feature_table(run, cfg, states)


RUN_PATCHES = "patches.csv"


def read_patch_table(path: str | Path) -> pd.DataFrame:
    """A FeatureTable written as ``patches.csv`` by ``furrow run`` or ``furrow features``.

    Raises:
        ReaderError: the file is not a patch table (no ``patch_id``/``run`` columns).
    """
    from furrow.features.table import finalize_table

    p = Path(path)
    try:
        t = pd.read_csv(p)
    except (OSError, ValueError) as err:
        raise ReaderError(f"{p}: cannot read the patch table ({err})") from None
    missing = {"patch_id", "run"} - set(t.columns)
    if missing:
        raise ReaderError(f"{p}: not a furrow patch table (no {', '.join(sorted(missing))} column)")
    t = t.drop(
        columns=[
            c
            for c in t.columns
            if c == "predicted_label" or c == "predicted_by" or c.startswith("score_")
        ]
    )
    return finalize_table(t)


def feature_tables_from_path(
    path: str | Path, config: FurrowConfig | None = None
) -> list[pd.DataFrame]:
    """One FeatureTable per run at ``path``: an image folder is one table (one row per
    photograph); any other input is read with :func:`furrow.io.read_runs`.

    Raises:
        ReaderError: the path is missing or not a recognised input.
        DataError: a run cannot give features.
    """
    from furrow.io import read_runs

    p = Path(path)
    if not p.exists():
        raise ReaderError(f"{p}: no such file or folder; check the path")
    if is_image_folder(p):
        return [image_folder_table(p)]
    if p.is_dir() and (p / RUN_PATCHES).is_file():  # a `furrow run` / `furrow features` output
        return [read_patch_table(p / RUN_PATCHES)]
    cfg = config or FurrowConfig()
    return [run_feature_table(r, cfg) for r in read_runs(p, cfg)]


def feature_table_from_paths(
    paths: Iterable[str | Path], config: FurrowConfig | None = None
) -> pd.DataFrame:
    """All runs at all ``paths`` as one FeatureTable (run names must be unique)."""
    tables = [t for p in paths for t in feature_tables_from_path(p, config)]
    return concat_tables(tables)


@dataclass
class FeaturesReport:
    """What ``furrow features`` wrote: the patch table and where."""

    patches_csv: object  # Path
    table: pd.DataFrame


def features_to_folder(run_path, out_dir, config: FurrowConfig | None = None) -> FeaturesReport:
    """Read a log, smooth it (VO when it has stereo, GNSS when it has fixes) and write its
    FeatureTable as ``out_dir/patches.csv`` (one row per patch) with ``config.yaml``.

    Raises:
        ReaderError, DataError, EstimationError: see :func:`furrow.pipeline.run_pipeline`.
    """
    from furrow.config import dump_config
    from furrow.features.extract import run_features
    from furrow.graph import smooth_run
    from furrow.io import read_run
    from furrow.io.atomic import atomic_write_text

    cfg = config or FurrowConfig()
    run = read_run(run_path, cfg)
    vo = None
    if run.stereo is not None and cfg.graph.use_vo:
        from furrow.estimation.vo import run_vo

        vo = run_vo(run.stereo, cfg.vo)
    feats = run_features(run, smooth_run(run, cfg, vo=vo), cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv = atomic_write_text(out / "patches.csv", feats.table.to_csv(index=False))
    atomic_write_text(out / "config.yaml", dump_config(cfg))
    return FeaturesReport(csv, feats.table)
