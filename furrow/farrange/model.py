"""Appearance model of far-range tiles that is told the range (issue 16).

The same ground looks different from 2 m and from 15 m: texture shrinks below a pixel, the
haze lifts and greys the colour, the tile grows along the ray. The model therefore sees the
range. Two kinds (``kind``):

* ``"linear"`` (default): the tile features standardised (NaN -> the training mean), and, when
  ``range_aware``, one-hot range bins (edges ``range_edges_m``) and the feature x bin
  interactions, into a multinomial logistic regression (L2, ``C``, balanced class weights):
  a linear model per range bin that shares strength through the common terms;
* ``"hgb"``: histogram gradient boosting on the features, plus the range itself when
  ``range_aware``.

The range-blind variant (``range_aware=False``) is the comparison. A model trained on one
class only predicts that class with probability 1. Tile sets of many runs are concatenated
before :meth:`FarRangeModel.fit` (``TileSet.concatenate``); features, ranges and labels are
plain arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from furrow.errors import ClassifierError, DataError

__all__ = ["FORMAT", "FORMAT_VERSION", "FarRangeModel"]

FORMAT = "furrow-farrange-model"
FORMAT_VERSION = 1


@dataclass
class FarRangeModel:
    """A tile classifier; ``class_names`` (sorted) once fitted."""

    range_aware: bool = True
    kind: str = "linear"
    range_edges_m: tuple[float, ...] = (4.0, 8.0, 12.0, 16.0)
    C: float = 1.0
    class_names: list[str] = field(default_factory=list)
    n_train: int = 0
    _mean: np.ndarray | None = field(default=None, repr=False)
    _std: np.ndarray | None = field(default=None, repr=False)
    _clf: Any = field(default=None, repr=False)

    def _design(self, features: np.ndarray, range_m: np.ndarray) -> np.ndarray:
        x = np.asarray(features, float)
        r = np.asarray(range_m, float).reshape(-1)
        if x.ndim != 2 or x.shape[0] != r.size:
            raise DataError(
                f"far-range model: features {x.shape} and range {r.shape} must be (N, F) and (N,)"
            )
        if self._mean is not None and x.shape[1] != self._mean.size:
            raise ClassifierError(
                f"far-range model: trained on {self._mean.size} features, given {x.shape[1]}; "
                "use tiles from the same furrow version or retrain"
            )
        if self.kind == "hgb":
            return np.column_stack([x, r]) if self.range_aware else x
        z = (x - self._mean) / self._std
        z = np.where(np.isfinite(z), z, 0.0)
        if not self.range_aware:
            return z
        b = np.searchsorted(np.asarray(self.range_edges_m), r, side="right")
        onehot = np.eye(len(self.range_edges_m) + 1)[b]
        inter = (z[:, :, None] * onehot[:, None, :]).reshape(len(z), -1)
        return np.column_stack([z, onehot, inter])

    def fit(self, features: np.ndarray, range_m: np.ndarray, labels: np.ndarray) -> FarRangeModel:
        """Fit on (N, F) tile features, (N,) ranges (m) and (N,) labels ("" = unlabelled,
        left out); returns self.

        Raises:
            DataError: no labelled tile, or inconsistent shapes.
        """
        lab = np.asarray(labels, dtype=object).reshape(-1).astype(str)
        x = np.asarray(features, float)
        r = np.asarray(range_m, float).reshape(-1)
        keep = (lab != "") & np.isfinite(r)
        if x.shape[0] != lab.size or r.size != lab.size:
            raise DataError(
                f"far-range model: {x.shape[0]} feature rows, {r.size} ranges, {lab.size} labels"
            )
        if not keep.any():
            raise DataError("far-range model: no labelled tile to learn from; label tiles first")
        x, r, lab = x[keep], r[keep], lab[keep]
        self.class_names = sorted(set(lab))
        self.n_train = int(lab.size)
        self._mean = np.nanmean(np.where(np.isfinite(x), x, np.nan), axis=0)
        self._mean = np.nan_to_num(self._mean)
        sd = np.nanstd(np.where(np.isfinite(x), x, np.nan), axis=0)
        self._std = np.where(np.isfinite(sd) & (sd > 0), sd, 1.0)
        if len(self.class_names) == 1:
            self._clf = None
            return self
        y = np.searchsorted(self.class_names, lab)
        X = self._design(x, r)
        if self.kind == "hgb":
            from sklearn.ensemble import HistGradientBoostingClassifier

            self._clf = HistGradientBoostingClassifier(
                max_iter=200, learning_rate=0.1, class_weight="balanced", random_state=0
            )
        elif self.kind == "linear":
            from sklearn.linear_model import LogisticRegression

            self._clf = LogisticRegression(C=self.C, max_iter=2000, class_weight="balanced")
        else:
            raise DataError(f"far-range model: kind {self.kind!r}; use 'linear' or 'hgb'")
        self._clf.fit(X, y)
        return self

    def predict_proba(self, features: np.ndarray, range_m: np.ndarray) -> np.ndarray:
        """(N, C) class probabilities of tiles (columns in ``class_names`` order).

        Raises:
            ClassifierError: the model is not fitted.
        """
        if not self.class_names:
            raise ClassifierError("far-range model: not fitted; call fit or load a saved model")
        n = np.asarray(features).shape[0]
        if self._clf is None:
            return np.ones((n, 1))
        out = np.zeros((n, len(self.class_names)))
        if n:
            out[:, self._clf.classes_] = self._clf.predict_proba(self._design(features, range_m))
        return out

    def predict(self, features: np.ndarray, range_m: np.ndarray) -> np.ndarray:
        """(N,) predicted class names."""
        p = self.predict_proba(features, range_m)
        return np.asarray(self.class_names, dtype=object)[np.argmax(p, axis=1)]

    def save(self, path: str | Path) -> Path:
        """Write the model with joblib (atomically), tagged with :data:`FORMAT_VERSION`."""
        import io

        import joblib

        from furrow.io.atomic import atomic_write_bytes

        buf = io.BytesIO()
        joblib.dump({"format": FORMAT, "version": FORMAT_VERSION, "model": self}, buf)
        return atomic_write_bytes(path, buf.getvalue())

    @staticmethod
    def load(path: str | Path) -> FarRangeModel:
        """Read a model written by :meth:`save`.

        Raises:
            ClassifierError: missing, unreadable, not a far-range model, or another version.
        """
        import joblib

        p = Path(path)
        try:
            obj = joblib.load(p)
        except Exception as err:  # joblib raises many kinds
            raise ClassifierError(f"{p}: cannot read the far-range model ({err})") from err
        if not isinstance(obj, dict) or obj.get("format") != FORMAT:
            raise ClassifierError(f"{p}: not a far-range model; train one with FarRangeModel.fit")
        if obj.get("version") != FORMAT_VERSION:
            raise ClassifierError(
                f"{p}: far-range model version {obj.get('version')}, this furrow reads "
                f"{FORMAT_VERSION}; retrain it"
            )
        return obj["model"]
