"""Saving and loading trained terrain models: ``model.joblib`` (the pipelines with their
score calibration, stacks and pools) plus a JSON sidecar ``model.json`` (feature sets and
names, classes, sub-models and how their scores are calibrated, the stacks' out-of-fold
accuracies, the late fusion's weights with theirs, the training's cross-validated accuracy,
config hash, versions) that can be read without unpickling anything."""

from __future__ import annotations

import json
import logging
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import joblib
import sklearn

from furrow import __version__
from furrow.classify.model import TerrainClassifier
from furrow.classify.sets import spec_name
from furrow.errors import ClassifierError, WriterError

__all__ = ["MODEL_FILE", "SIDECAR_FILE", "load_model", "read_sidecar", "save_model"]

log = logging.getLogger(__name__)

MODEL_FILE = "model.joblib"
SIDECAR_FILE = "model.json"
FORMAT = "furrow-terrain-model/1"


def _sidecar(model: TerrainClassifier, config_hash: str | None, extra: dict[str, Any]) -> dict:
    return {
        "format": FORMAT,
        "furrow_version": __version__,
        "sklearn_version": sklearn.__version__,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "config_hash": config_hash,
        "features": model.features,
        "feature_sets": list(model.sets),
        "feature_names": model.feature_names,
        "set_columns": model.columns_,
        "classes": model.classes_,
        "flagged": model.flagged,
        "C": model.C,
        "class_weight": model.class_weight,
        "submodels": [
            {
                "sets": list(s.sets),
                "features": s.columns,
                "n_train": s.n_train,
                "scores": "calibrated (sigmoid, internal 5-fold)"
                if s.calibrator is not None
                else "one-hot vote (too few patches to calibrate)",
            }
            for s in model.submodels_.values()
        ],
        "balance_runs": getattr(model, "balance_runs", False),
        "fusion": getattr(model, "fusion", "concat"),
        "reject_below": getattr(model, "reject_below", None),
        "stacks": [
            {
                "sets": list(combo),
                "members": [spec_name(m) for m in st.members],
                "chosen": st.chosen,
                "cv_protocol": st.protocol,
                "cv_accuracy": st.cv_accuracy,
            }
            for combo, st in getattr(model, "stacks_", {}).items()
        ],
        "pools": [
            {
                "sets": list(combo),
                "members": [spec_name(m) for m in pool.members],
                "weights": pool.weights,
                "cv_protocol": pool.protocol,
                "cv_accuracy": pool.cv_accuracy,
                "cv_log_loss": pool.cv_log_loss,
            }
            for combo, pool in getattr(model, "pools_", {}).items()
        ],
        **extra,
    }


def save_model(
    model: TerrainClassifier,
    out_dir: str | Path,
    config_hash: str | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model`` to ``out_dir`` (created) as model.joblib + model.json; returns the folder.

    Raises:
        ClassifierError: the model is not trained.
        WriterError: the folder cannot be written.
    """
    if not model.is_fitted:
        raise ClassifierError("cannot save an untrained classifier; call fit() first")
    d = Path(out_dir)
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / (MODEL_FILE + ".tmp")
        joblib.dump(model, tmp)
        os.replace(tmp, d / MODEL_FILE)
        (d / SIDECAR_FILE).write_text(
            json.dumps(_sidecar(model, config_hash, extra or {}), indent=2) + "\n"
        )
    except OSError as err:
        raise WriterError(f"{d}: cannot write the model ({err.strerror or err})") from None
    log.info("model written to %s", d)
    return d


def read_sidecar(model_dir: str | Path) -> dict[str, Any]:
    """The JSON sidecar of a saved model.

    Raises:
        ClassifierError: missing or unreadable sidecar, or not a furrow terrain model.
    """
    p = Path(model_dir) / SIDECAR_FILE
    if not p.is_file():
        raise ClassifierError(
            f"{p.parent}: no {SIDECAR_FILE}; give a folder written by `furrow train`"
        )
    try:
        meta = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ClassifierError(f"{p}: unreadable model sidecar ({err}); retrain the model") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ClassifierError(f"{p}: not a furrow terrain model (format {FORMAT} expected)")
    return meta


def load_model(model_dir: str | Path) -> tuple[TerrainClassifier, dict[str, Any]]:
    """Load a model saved by :func:`save_model`: (classifier, sidecar).

    Raises:
        ClassifierError: files missing or corrupt, or the pickle does not match its sidecar.
    """
    d = Path(model_dir)
    meta = read_sidecar(d)
    p = d / MODEL_FILE
    if not p.is_file():
        raise ClassifierError(f"{d}: no {MODEL_FILE} beside {SIDECAR_FILE}; retrain the model")
    try:
        model = joblib.load(p)
    except Exception as err:  # unpickling can raise nearly anything
        raise ClassifierError(f"{p}: cannot load the model ({type(err).__name__}: {err})") from None
    if not isinstance(model, TerrainClassifier):
        raise ClassifierError(f"{p}: holds a {type(model).__name__}, not a TerrainClassifier")
    if model.feature_names != meta.get("feature_names") or model.classes_ != meta.get("classes"):
        raise ClassifierError(
            f"{d}: {MODEL_FILE} does not match {SIDECAR_FILE} (features or classes differ); "
            "the folder was edited by hand: retrain the model"
        )
    if meta.get("sklearn_version") != sklearn.__version__:
        log.warning(
            "%s was trained with scikit-learn %s, this is %s",
            d,
            meta.get("sklearn_version"),
            sklearn.__version__,
        )
    return model, meta
