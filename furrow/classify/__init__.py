"""furrow.classify: feature-set selection, the one-vs-one linear SVM terrain classifier,
evaluation protocols, the paper's per-class metrics, persistence, labels on poses."""

from furrow.classify.cv import PROTOCOLS, Predictions, cross_validate, holdout
from furrow.classify.model import TerrainClassifier, make_svm_pipeline, run_weights
from furrow.classify.persist import load_model, read_sidecar, save_model
from furrow.classify.poses import labels_at_poses
from furrow.classify.sets import parse_feature_sets
from furrow.metrics.classifier import (
    METRIC_COLUMNS,
    UNKNOWN,
    confusion_matrix,
    macro_f1,
    overall_accuracy,
    per_class_metrics,
)

__all__ = [
    "METRIC_COLUMNS",
    "PROTOCOLS",
    "Predictions",
    "TerrainClassifier",
    "UNKNOWN",
    "confusion_matrix",
    "cross_validate",
    "holdout",
    "labels_at_poses",
    "load_model",
    "macro_f1",
    "make_svm_pipeline",
    "overall_accuracy",
    "parse_feature_sets",
    "per_class_metrics",
    "read_sidecar",
    "run_weights",
    "save_model",
]
