"""The jobs behind ``furrow train`` and ``furrow classify`` (jobs layer: they extract the
features of raw runs through :mod:`furrow.jobs.chain`): each returns a result object."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from furrow.classify.model import TerrainClassifier
from furrow.classify.persist import load_model, save_model
from furrow.config import FurrowConfig, config_hash, dump_config
from furrow.errors import WriterError
from furrow.io.usable import RunUsage
from furrow.jobs.chain import feature_table_from_paths, usable_feature_table

__all__ = [
    "ClassifyResult",
    "TrainResult",
    "classify_paths",
    "exclude_turning_from_proprio",
    "train_model",
]

log = logging.getLogger(__name__)


@dataclass
class TrainResult:
    """What ``furrow train`` produced."""

    model_dir: Path
    features: str
    classes: list[str]
    n_patches: int
    n_runs: int
    submodels: list[str] = field(default_factory=list)
    class_counts: dict[str, int] = field(default_factory=dict)
    usage: RunUsage = field(default_factory=RunUsage)
    far_range_tiles: int = 0
    cv_accuracy: dict[str, float | None] = field(default_factory=dict)
    """Accuracy grouped by run (the headline) and stratified k-fold (beside it) of the same
    settings on the same patches; None where the runs do not allow it (``cv_notes``)."""
    cv_notes: list[str] = field(default_factory=list)
    n_splits: int = 5

    def headline(self) -> str:
        """``accuracy grouped by run X % (5-fold Y %)``."""
        from furrow.classify.cv import headline_line

        return headline_line(self.cv_accuracy, f"{self.n_splits}-fold")


@dataclass
class ClassifyResult:
    """What ``furrow classify`` produced: ``patches.csv`` with every feature, the predicted
    label, the sub-model used and the class scores."""

    patches_csv: Path
    n_patches: int
    label_counts: dict[str, int]
    n_unclassified: int
    table: pd.DataFrame = field(repr=False)


def exclude_turning_from_proprio(table: pd.DataFrame, cfg: FurrowConfig) -> pd.DataFrame:
    """``table`` with the proprio features of its turning patches flagged invalid
    (``valid_proprio`` false) when ``cfg.patches.turning_exclude``: proprio training keeps to
    straight motion (the paper's condition), colour and geometry still train on them. Time
    windows (``patch_kind == "time"``) are kept: they are cut where the vehicle stands or
    spins on the spot, and a spin run has nothing else under ``patches.mode: auto``."""
    if not cfg.patches.turning_exclude or "turning" not in table or "valid_proprio" not in table:
        return table
    out = table.copy()
    turning = out["turning"].fillna(False).astype(bool)
    if "patch_kind" in out:
        turning &= out["patch_kind"].ne("time")
    out.loc[turning, "valid_proprio"] = False
    return out


def train_model(
    paths: Sequence[str | Path],
    out_dir: str | Path,
    features: str | None = None,
    config: FurrowConfig | None = None,
    strict: bool = False,
    cross_validate: bool = True,
) -> TrainResult:
    """Extract features from the labelled runs at ``paths``, train a classifier on
    ``features`` (default ``config.classifier.features``) and save it to ``out_dir``.

    A run that cannot serve (unreadable, no patch, no label, none of the sets) is skipped
    with a warning (:func:`furrow.jobs.chain.usable_feature_table`); ``model.json`` and
    the result's ``usage`` say which. ``strict``: fail on the first such run instead.
    Training balances the runs (``classifier.balance_runs``). ``cross_validate``: the same
    settings are also cross-validated on the same patches, grouped by run (the headline
    figure: a new run is what a user has) and stratified k-fold beside it, into the result's
    ``cv_accuracy`` and ``model.json``.

    Raises:
        FurrowError: no usable run (or, with ``strict``, the first unusable run's error).
        ClassifierError: cannot train on these sets.  WriterError: ``out_dir`` cannot be written.
    """
    cfg = config or FurrowConfig()
    spec = features or cfg.classifier.features
    table, usage = usable_feature_table(paths, cfg, spec, strict=strict, what="train")
    table = exclude_turning_from_proprio(table, cfg)
    model = TerrainClassifier.from_config(cfg.classifier, spec).fit(table)
    labelled = table[table["label"].notna()]
    cv, cv_notes = {}, []
    if cross_validate:
        from furrow.classify.cv import cv_accuracies

        cv, cv_notes = cv_accuracies(table, spec, cfg.classifier)
        for note in cv_notes:
            log.info("train: %s", note)
    model.cv_accuracy_ = cv  # travels with the model into every run's metrics and report
    out = save_model(
        model,
        out_dir,
        config_hash=config_hash(cfg),
        extra={
            "trained_on": [str(p) for p in paths],
            "runs": sorted(labelled["run"].unique()),
            "run_usage": usage.to_dict(),
            "cv_accuracy": cv,
            "cv_notes": cv_notes,
        },
    )
    try:
        (out / "config.yaml").write_text(dump_config(cfg))
    except OSError as err:
        raise WriterError(f"{out}: cannot write config.yaml ({err})") from None
    # the run folders' labelled far-range tiles go with the model: each later `furrow run`
    # fits its far-range appearance model on them and on its own (furrow.jobs.map)
    from furrow.jobs.map import SAMPLES_FILE, gather_samples

    samples = gather_samples(paths)
    if samples is not None:
        samples.save(out / SAMPLES_FILE)
    return TrainResult(
        model_dir=out,
        features=model.features,
        classes=model.classes_,
        n_patches=len(labelled),
        n_runs=labelled["run"].nunique(),
        submodels=[s.name for s in model.submodels_.values()],
        class_counts={str(k): int(v) for k, v in labelled["label"].value_counts().items()},
        usage=usage,
        far_range_tiles=len(samples) if samples is not None else 0,
        cv_accuracy=cv,
        cv_notes=cv_notes,
        n_splits=cfg.classifier.n_splits,
    )


def classify_paths(
    paths: Sequence[str | Path],
    model_dir: str | Path,
    out_dir: str | Path,
    config: FurrowConfig | None = None,
) -> ClassifyResult:
    """Classify every patch of the runs at ``paths`` with the model in ``model_dir``; write
    ``out_dir/patches.csv`` (features, ``label`` when known, ``predicted_label``,
    ``predicted_by``, ``score_<class>``).

    Raises:
        ClassifierError: the model is missing or does not match the data's features.
        WriterError: ``out_dir`` cannot be written.
    """
    cfg = config or FurrowConfig()
    model, _meta = load_model(model_dir)
    model.reject_below = cfg.classifier.reject_below  # the setting of this classification
    table = feature_table_from_paths(paths, cfg)
    result = table.join(model.predict(table))
    out = Path(out_dir)
    csv = out / "patches.csv"
    try:
        out.mkdir(parents=True, exist_ok=True)
        result.to_csv(csv, index=False)
        (out / "config.yaml").write_text(dump_config(cfg))
    except OSError as err:
        raise WriterError(f"{out}: cannot write patches.csv ({err})") from None
    counts = result["predicted_label"].value_counts()
    return ClassifyResult(
        patches_csv=csv,
        n_patches=len(result),
        label_counts={str(k): int(v) for k, v in counts.items()},
        n_unclassified=int(result["predicted_label"].isna().sum()),
        table=result,
    )
