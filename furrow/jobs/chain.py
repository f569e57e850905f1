"""The chain from raw input to FeatureTables, in one place of the jobs layer: a folder of
terrain photographs (class sub-folders), an output folder of ``furrow run`` / ``furrow features``
(its ``patches.csv``), or anything a furrow reader reads (a proprio CSV tree, a bag, ...), one
table per run; a run with stereo goes through VO and the factor graph first.

``furrow train``/``classify`` (:mod:`furrow.jobs.train`), ``furrow eval classifier``
(:mod:`furrow.eval.classifier`) and ``furrow features`` call it here."""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from furrow.config import FurrowConfig
from furrow.errors import FurrowError, ReaderError, UnusableRunError
from furrow.features.colour import image_folder_table, is_image_folder
from furrow.features.proprio import VehicleStates, proprio_feature_table
from furrow.features.table import concat_tables
from furrow.io.usable import RunUsage
from furrow.streams import Run

__all__ = [
    "FeaturesReport",
    "feature_table_from_paths",
    "check_usable",
    "features_to_folder",
    "usable_feature_table",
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
        from furrow.estimation.vo import vo_of_run
        from furrow.features.extract import run_features
        from furrow.graph import smooth_run

        return run_features(run, smooth_run(run, cfg, vo=vo_of_run(run, cfg)), cfg).table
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
    # a `furrow run` / `furrow features` output first: its map_*.tif rasters are no photographs
    if p.is_dir() and (p / RUN_PATCHES).is_file():
        return [read_patch_table(p / RUN_PATCHES)]
    if is_image_folder(p):
        return [image_folder_table(p)]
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
        ReaderError, DataError, EstimationError: see :func:`furrow.jobs.run.run_pipeline`.
    """
    from furrow.config import dump_config
    from furrow.features.extract import run_features
    from furrow.graph import smooth_run
    from furrow.io import read_run
    from furrow.io.atomic import atomic_write_text

    cfg = config or FurrowConfig()
    run = read_run(run_path, cfg)
    from furrow.estimation.vo import vo_of_run

    feats = run_features(run, smooth_run(run, cfg, vo=vo_of_run(run, cfg)), cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv = atomic_write_text(out / "patches.csv", feats.table.to_csv(index=False))
    atomic_write_text(out / "config.yaml", dump_config(cfg))
    return FeaturesReport(csv, feats.table)


def check_usable(
    table: pd.DataFrame, name: str, features: str | None, need_label: bool, flagged: str = "route"
) -> None:
    """Raise when the FeatureTable of run ``name`` cannot serve training or evaluation: no
    labelled patch (``need_label``), or no patch with the requested feature sets (any of them
    under the ``route`` policy, all under ``drop``).

    Raises:
        UnusableRunError: with the reason ``no label`` or ``no <modality> features``.
    """
    from furrow.classify.sets import parse_feature_sets
    from furrow.errors import DataError
    from furrow.features.table import MODALITIES, set_available

    if need_label and ("label" not in table.columns or table["label"].isna().all()):
        raise UnusableRunError(
            f"run {name!r}: no terrain label (name its folder after the class, or give ground "
            "truth labels)",
            "no label",
        )
    if features is None:
        return
    sets = parse_feature_sets(features)
    have = {}
    for s in sets:
        try:
            have[s] = bool(set_available(table, s).any())
        except DataError:
            have[s] = False
    ok = all(have.values()) if flagged == "drop" else any(have.values())
    if not ok:
        lacking = [s for s in sets if not have[s]]
        modality = MODALITIES[lacking[0]]
        raise UnusableRunError(
            f"run {name!r}: no patch has valid {', '.join(lacking)} features (of the "
            f"requested {features}); its {modality} data are missing or flagged",
            f"no {modality} features",
        )


def usable_feature_table(
    paths: Iterable[str | Path],
    config: FurrowConfig | None = None,
    features: str | None = None,
    *,
    need_label: bool = True,
    strict: bool = False,
    what: str = "runs",
) -> tuple[pd.DataFrame, RunUsage]:
    """All usable runs at ``paths`` as one FeatureTable, and which runs were used or skipped.

    Each run is read and featurised on its own (every imu_N/pro_N pair of a CSV tree
    separately, see :func:`furrow.io.run_sources`); one that cannot serve (unreadable, no
    patch, no label when ``need_label``, none of the ``features`` sets) is skipped with one
    warning line, or, with ``strict``, its error is raised. A path that does not exist or is
    no recognised input is an error either way (it names no run).

    Raises:
        ReaderError: a path is missing or not a recognised input.
        ClassifierError: an unknown feature set in ``features``.
        FurrowError: with ``strict``, the first unusable run's error; else when no run is left
            (``what`` names the command in the message).
    """
    from furrow.classify.sets import parse_feature_sets
    from furrow.io import run_sources

    cfg = config or FurrowConfig()
    if features is not None:
        parse_feature_sets(features)  # a misspelt set name fails here, not once per run
    usage = RunUsage(strict=strict)
    flagged = cfg.classifier.flagged
    tables: list[pd.DataFrame] = []

    def accept(t: pd.DataFrame, name: str) -> None:
        try:
            check_usable(t, name, features, need_label, flagged)
        except FurrowError as err:
            usage.skip(name, err)
            return
        tables.append(t)
        usage.use(name)

    for raw in paths:
        p = Path(raw)
        if not p.exists():  # a path as typed is a mistake to fix, not a run to skip
            raise ReaderError(f"{p}: no such file or folder; check the path")
        if is_image_folder(p) or (p.is_dir() and (p / RUN_PATCHES).is_file()):
            for t in usage.attempt(str(p), lambda p=p: feature_tables_from_path(p, cfg)) or []:
                accept(t, str(pd.unique(t["run"])[0]) if len(t) else str(p))
            continue
        for src in run_sources(p, cfg):  # an unrecognised input fails: it holds no run
            for run in usage.attempt(src.name, src.load) or []:
                t = usage.attempt(run.name, lambda run=run: run_feature_table(run, cfg))
                if t is not None:
                    accept(t, run.name)
    usage.require_some(what)
    return concat_tables(tables), usage
