"""The inputs of the terrain map: per-keyframe layers, ground points and the patch table.

These are neutral numpy / pandas containers so that mapping does not depend on the graph or
feature code; the pipeline builds them from the SmoothedRun and the FeatureTable.

Frames and units: positions are in the world frame (ENU z-up, metres, about the run's local
origin); ``t_ns`` is int64 nanoseconds since the epoch of the log; slip is a fraction
(0.05 = 5 %), ``f_r`` is the dimensionless coefficient of motion resistance, ``az_rms_m_s2``
the RMS of the gravity-compensated vertical acceleration.

Labels: per keyframe as strings ("" = unlabelled; ``"unknown"``, the classifier's rejection,
is no class either); per point as int indices into ``class_names`` (-1 = unlabelled or
unknown), because PLY attributes are numeric.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from furrow.errors import DataError
from furrow.metrics.classifier import UNKNOWN

__all__ = [
    "PATCH_COLUMNS",
    "GroundPoints",
    "MapLayers",
    "encode_labels",
    "ground_points_from_layers",
    "label_runs",
    "run_vertices",
    "validate_patches",
]

UNLABELLED = ""
"""Label string of a keyframe without a label."""

PATCH_COLUMNS: tuple[str, ...] = (
    "patch_id",
    "t_start_ns",
    "t_end_ns",
    "centre_x_m",
    "centre_y_m",
    "yaw_rad",
)
"""Columns every patch table must have (names as in furrow.features / furrow.classify).
``yaw_rad`` is the direction of travel over the patch, from world x (East) counter-clockwise.
Optional: ``length_m`` (along the travel) and ``width_m`` (across), else the patch size given
to the writer; ``centre_z_m``; ``label`` (the true class, as in a FeatureTable),
``predicted_label`` and ``score_<class>`` (as the classifier writes them) and any feature
columns. Every column becomes a GeoJSON property."""


def _float_column(name: str, a: Any, n: int) -> np.ndarray | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (n,):
        raise DataError(f"map layers: {name} has shape {arr.shape}, expected ({n},)")
    return arr


def _label_column(name: str, a: Any, n: int) -> np.ndarray | None:
    if a is None:
        return None
    arr = np.asarray(
        [UNLABELLED if v is None or (isinstance(v, float) and np.isnan(v)) else str(v) for v in a],
        dtype=object,
    )
    if arr.shape != (n,):
        raise DataError(f"map layers: {name} has shape {arr.shape}, expected ({n},)")
    return arr


@dataclass(frozen=True)
class MapLayers:
    """The vehicle's path with the layers measured along it, one row per keyframe k.

    Attributes:
        t_ns: (K,) int64, strictly increasing keyframe times.
        position_xyz_m: (K, 3) optimised keyframe positions in the world frame (m).
        label: (K,) str, the terrain label attached to each pose ("" = unlabelled), or None
            when the run has no model.
        class_names: the classes in score-column / PLY-index order; when None they are the
            sorted distinct labels.
        scores: (K, C) classifier scores per class (columns in ``class_names`` order) or None.
        slip, slip_std: (K,) latent slip and its 1-sigma (fraction); NaN where unknown.
        f_r: (K,) coefficient of motion resistance (-); NaN where unknown.
        az_rms_m_s2: (K,) RMS of vertical acceleration (m/s^2); NaN where unknown.
        label_truth: (K,) str ground-truth labels or None.

    Raises:
        DataError: a field has the wrong shape, times do not increase, positions are not
            finite, or a label is not in ``class_names``.
    """

    t_ns: np.ndarray
    position_xyz_m: np.ndarray
    label: np.ndarray | None = None
    class_names: tuple[str, ...] | None = None
    scores: np.ndarray | None = None
    slip: np.ndarray | None = None
    slip_std: np.ndarray | None = None
    f_r: np.ndarray | None = None
    az_rms_m_s2: np.ndarray | None = None
    label_truth: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns)
        if t.ndim != 1 or t.size == 0 or not np.issubdtype(t.dtype, np.integer):
            raise DataError(
                f"map layers: t_ns must be a non-empty 1-D int64 array, got {t.dtype} {t.shape}"
            )
        t = t.astype(np.int64)
        if np.any(np.diff(t) <= 0):
            i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            raise DataError(f"map layers: t_ns must increase; keyframe {i} is not after {i - 1}")
        k = t.size
        xyz = np.asarray(self.position_xyz_m, dtype=np.float64)
        if xyz.shape != (k, 3) or not np.isfinite(xyz).all():
            raise DataError(
                f"map layers: position_xyz_m must be finite with shape ({k}, 3), got {xyz.shape}"
            )
        set_ = object.__setattr__
        set_(self, "t_ns", t)
        set_(self, "position_xyz_m", xyz)
        for name in ("slip", "slip_std", "f_r", "az_rms_m_s2"):
            set_(self, name, _float_column(name, getattr(self, name), k))
        for name in ("label", "label_truth"):
            set_(self, name, _label_column(name, getattr(self, name), k))
        names = self.class_names
        if names is None:
            seen = set()
            for col in (self.label, self.label_truth):
                if col is not None:
                    seen.update(str(v) for v in col if v != UNLABELLED)
            names = tuple(sorted(seen))
        names = tuple(str(c) for c in names)
        if len(set(names)) != len(names) or UNLABELLED in names:
            raise DataError(f"map layers: class_names must be distinct and non-empty: {names}")
        set_(self, "class_names", names)
        for name in ("label", "label_truth"):
            col = getattr(self, name)
            if col is not None:
                unknown = sorted({v for v in col if v not in (UNLABELLED, UNKNOWN)} - set(names))
                if unknown:
                    raise DataError(
                        f"map layers: {name} has {unknown} not in class_names {list(names)}; "
                        "add them to class_names"
                    )
        if self.scores is not None:
            s = np.asarray(self.scores, dtype=np.float64)
            if s.shape != (k, len(names)):
                raise DataError(
                    f"map layers: scores has shape {s.shape}, expected ({k}, {len(names)}) "
                    "(one column per class in class_names order)"
                )
            set_(self, "scores", s)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @property
    def label_index(self) -> np.ndarray:
        """(K,) int64 label as an index into ``class_names`` (-1 = unlabelled or no model)."""
        if self.label is None:
            return np.full(len(self), -1, dtype=np.int64)
        return encode_labels(self.label, self.class_names)

    @property
    def distance_m(self) -> np.ndarray:
        """(K,) distance travelled along the path from the first keyframe (m)."""
        step = np.linalg.norm(np.diff(self.position_xyz_m, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(step)])

    def to_frame(self) -> pd.DataFrame:
        """The layers as a table, one row per keyframe (for CSV export and the report)."""
        cols: dict[str, Any] = {
            "t_ns": self.t_ns,
            "x_m": self.position_xyz_m[:, 0],
            "y_m": self.position_xyz_m[:, 1],
            "z_m": self.position_xyz_m[:, 2],
            "distance_m": self.distance_m,
        }
        for name in ("slip", "slip_std", "f_r", "az_rms_m_s2", "label", "label_truth"):
            v = getattr(self, name)
            if v is not None:
                cols[name] = v
        if self.scores is not None:
            for j, c in enumerate(self.class_names):
                cols[f"score_{c}"] = self.scores[:, j]
        return pd.DataFrame(cols)


@dataclass(frozen=True)
class GroundPoints:
    """Stitched ground points in the world frame with colour and per-point layer values.

    Attributes:
        xyz_m: (N, 3) positions in the world frame (m).
        rgb: (N, 3) colour, uint8 0-255 or float 0-1; None for grey.
        label: (N,) int index into the map's class names, -1 = unlabelled; None = all -1.
        slip, f_r, az_rms_m_s2: (N,) layer values of the ground under the point (NaN where
            unknown); None = all NaN.
        t_ns: (N,) int64 time the layer values refer to (when the vehicle drove over the
            point); None = unknown.
        extra: further (N,) numeric attributes, written to the PLY under their key.

    Raises:
        DataError: a field has the wrong shape, or positions are not finite.
    """

    xyz_m: np.ndarray
    rgb: np.ndarray | None = None
    label: np.ndarray | None = None
    slip: np.ndarray | None = None
    f_r: np.ndarray | None = None
    az_rms_m_s2: np.ndarray | None = None
    t_ns: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        xyz = np.asarray(self.xyz_m, dtype=np.float64)
        if xyz.size == 0:
            xyz = xyz.reshape(0, 3)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.isfinite(xyz).all():
            raise DataError(f"ground points: xyz_m must be finite (N, 3), got {xyz.shape}")
        n = xyz.shape[0]
        set_ = object.__setattr__
        set_(self, "xyz_m", xyz)
        if self.rgb is not None:
            rgb = np.asarray(self.rgb)
            if rgb.shape != (n, 3):
                raise DataError(f"ground points: rgb has shape {rgb.shape}, expected ({n}, 3)")
            set_(self, "rgb", rgb)
        if self.label is not None:
            lab = np.asarray(self.label)
            if lab.shape != (n,) or not np.issubdtype(lab.dtype, np.integer):
                raise DataError(
                    f"ground points: label must be ({n},) integer class indices, "
                    f"got {lab.dtype} {lab.shape}"
                )
            set_(self, "label", lab.astype(np.int64))
        for name in ("slip", "f_r", "az_rms_m_s2"):
            v = getattr(self, name)
            if v is not None:
                set_(self, name, _points_column(name, v, n))
        if self.t_ns is not None:
            t = np.asarray(self.t_ns)
            if t.shape != (n,) or not np.issubdtype(t.dtype, np.integer):
                raise DataError(f"ground points: t_ns must be ({n},) int64, got {t.dtype}")
            set_(self, "t_ns", t.astype(np.int64))
        set_(self, "extra", {k: _points_column(k, v, n) for k, v in self.extra.items()})

    def __len__(self) -> int:
        return int(self.xyz_m.shape[0])

    def rgb_float(self) -> np.ndarray:
        """(N, 3) colour as float in [0, 1] (uint8 / 255; grey 0.5 when there is none)."""
        if self.rgb is None:
            return np.full((len(self), 3), 0.5)
        rgb = np.asarray(self.rgb)
        if np.issubdtype(rgb.dtype, np.integer):
            return rgb.astype(np.float64) / 255.0
        return np.clip(rgb.astype(np.float64), 0.0, 1.0)


def _points_column(name: str, a: Any, n: int) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (n,):
        raise DataError(f"ground points: {name} has shape {arr.shape}, expected ({n},)")
    return arr


def encode_labels(labels: Sequence[str] | np.ndarray, class_names: Sequence[str]) -> np.ndarray:
    """Int64 indices of ``labels`` in ``class_names``; "" / None / ``"unknown"`` become -1.

    Raises:
        DataError: a label is not in ``class_names``.
    """
    lookup = {c: i for i, c in enumerate(class_names)}
    lookup[UNLABELLED] = -1
    lookup.setdefault(UNKNOWN, -1)
    out = np.empty(len(labels), dtype=np.int64)
    for i, v in enumerate(labels):
        key = UNLABELLED if v is None else str(v)
        if key not in lookup:
            raise DataError(f"label {key!r} is not one of the classes {list(class_names)}")
        out[i] = lookup[key]
    return out


def label_runs(labels: np.ndarray | Sequence[Any]) -> list[tuple[int, int]]:
    """Runs of equal consecutive labels as half-open index ranges [start, stop).

    ``label_runs(["a", "a", "b", "a"]) == [(0, 2), (2, 3), (3, 4)]``.
    """
    lab = np.asarray(labels, dtype=object)
    if lab.size == 0:
        return []
    change = np.flatnonzero(lab[1:] != lab[:-1]) + 1
    edges = np.concatenate([[0], change, [lab.size]])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def run_vertices(xyz: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Polyline of the keyframes [start, stop) of a label run, extended to the midpoints with
    the neighbouring keyframes so that consecutive runs meet (``label_runs`` gives the ranges).
    """
    parts = []
    if start > 0:
        parts.append(0.5 * (xyz[start - 1] + xyz[start])[None])
    parts.append(xyz[start:stop])
    if stop < len(xyz):
        parts.append(0.5 * (xyz[stop - 1] + xyz[stop])[None])
    return np.concatenate(parts)


def validate_patches(patches: pd.DataFrame) -> pd.DataFrame:
    """Check the patch table has :data:`PATCH_COLUMNS` with finite geometry; return it.

    Raises:
        DataError: a required column is missing, geometry is not finite, a size is <= 0, or a
            patch_id repeats.
    """
    missing = [c for c in PATCH_COLUMNS if c not in patches.columns]
    if missing:
        raise DataError(
            f"patches: missing columns {missing}; a patch table needs {list(PATCH_COLUMNS)}"
        )
    cols = ["centre_x_m", "centre_y_m", "yaw_rad"]
    cols += [c for c in ("length_m", "width_m") if c in patches.columns]
    values = patches[cols].to_numpy(dtype=np.float64)
    if not np.isfinite(values).all():
        row = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise DataError(f"patches: row {row} has a non-finite {'/'.join(cols)}")
    if (values[:, 3:] <= 0).any():
        raise DataError("patches: length_m and width_m must be > 0")
    if patches["patch_id"].duplicated().any():
        raise DataError("patches: patch_id must be unique")
    return patches


def ground_points_from_layers(
    xyz_m: np.ndarray,
    layers: MapLayers,
    *,
    rgb: np.ndarray | None = None,
    max_distance_m: float = 1.0,
) -> GroundPoints:
    """Give each ground point the layer values of the keyframe nearest to it in the
    horizontal plane (the place the vehicle was when it drove over that ground).

    Points farther than ``max_distance_m`` from every keyframe (ground seen but not driven
    over) get label -1 and NaN layer values; their ``t_ns`` is still the nearest keyframe's.

    Args:
        xyz_m: (N, 3) stitched ground points in the world frame (m).
        layers: the path with its layers.
        rgb: (N, 3) colour (uint8 or float 0-1) or None.
        max_distance_m: horizontal search radius around the path (m).
    """
    from scipy.spatial import cKDTree

    xyz = np.asarray(xyz_m, dtype=np.float64)
    tree = cKDTree(layers.position_xyz_m[:, :2])
    dist, idx = tree.query(xyz[:, :2], k=1)
    idx = np.asarray(idx, dtype=np.int64)
    near = np.asarray(dist) <= max_distance_m

    def take(col: np.ndarray | None) -> np.ndarray | None:
        if col is None:
            return None
        return np.where(near, col[idx], np.nan)

    label = np.where(near, layers.label_index[idx], -1)
    return GroundPoints(
        xyz_m=xyz,
        rgb=rgb,
        label=label,
        slip=take(layers.slip),
        f_r=take(layers.f_r),
        az_rms_m_s2=take(layers.az_rms_m_s2),
        t_ns=layers.t_ns[idx],
    )
