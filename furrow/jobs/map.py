"""The far-range map as a job (issue 16): inside ``furrow run``, in ``furrow train``, and as
``furrow map OUT_DIR`` on an existing output folder.

In a run with stereo (``map.far_range``), :func:`run_far_range` tiles the keyframes, labels the
tiles of patches seen before they were felt (:mod:`furrow.farrange`), fits the range-aware
appearance model on them together with the training runs' samples when the terrain model
brought some (``far_range_samples.npz`` in the model folder), and fuses the tiles' class
probabilities into the world grid. :func:`write_far_range` writes the ``map_*.tif`` layers
(:mod:`furrow.mapping.farrange`), :func:`far_range_metrics` the figures of
``metrics.json["far_range"]`` (against the simulator's truth raster ``label_map.npz`` when one
lies beside the input). Every run writes its labelled tiles as ``far_range_samples.npz``;
``furrow train`` gathers them from the run folders it trains on (:func:`gather_samples`).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.config import FurrowConfig
from furrow.errors import FurrowError, ReaderError

__all__ = [
    "FarRange",
    "RANGE_BINS_M",
    "SAMPLES_FILE",
    "TrainingSamples",
    "far_range_metrics",
    "gather_samples",
    "map_output_dir",
    "run_far_range",
    "write_far_range",
]

log = logging.getLogger(__name__)

SAMPLES_FILE = "far_range_samples.npz"
"""A run's labelled far-range tiles (features, range, label), and the model folder's union."""
TRUTH_FILE = "label_map.npz"
"""The simulator's truth raster beside a simulated run (furrow.jobs.simulate)."""
RANGE_BINS_M = ((0.0, 5.0), (5.0, 10.0), (10.0, 20.0))
"""The accuracy bins of ``far_range.accuracy_by_range`` (nearest range a cell was seen at)."""
DEM_CHECK_M = 10.0


@dataclass
class TrainingSamples:
    """Labelled far-range tiles: features (N, F), range (N,), labels (N,) str, by feature name."""

    features: np.ndarray
    range_m: np.ndarray
    labels: np.ndarray
    feature_names: list[str]

    def __len__(self) -> int:
        return int(self.labels.size)

    def save(self, path: str | Path) -> Path:
        import io

        from furrow.io.atomic import atomic_write_bytes

        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            features=self.features.astype(np.float32),
            range_m=self.range_m.astype(np.float32),
            labels=np.asarray(self.labels, dtype=str),
            feature_names=np.asarray(self.feature_names, dtype=str),
        )
        return atomic_write_bytes(path, buf.getvalue())

    @staticmethod
    def load(path: str | Path) -> TrainingSamples:
        """Raises ReaderError when the file is missing or not a sample file."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                return TrainingSamples(
                    z["features"].astype(float),
                    z["range_m"].astype(float),
                    z["labels"].astype(str),
                    [str(n) for n in z["feature_names"]],
                )
        except (OSError, ValueError, KeyError) as err:
            raise ReaderError(
                f"{p}: not a far-range sample file ({err}); rerun `furrow run` on its log"
            ) from None

    @staticmethod
    def concatenate(parts: Sequence[TrainingSamples]) -> TrainingSamples:
        names = parts[0].feature_names
        for p in parts[1:]:
            if p.feature_names != names:
                raise ReaderError(
                    "far-range samples of different furrow versions (their tile features "
                    "differ); rerun `furrow run` on the older runs"
                )
        return TrainingSamples(
            np.concatenate([p.features for p in parts]),
            np.concatenate([p.range_m for p in parts]),
            np.concatenate([p.labels for p in parts]),
            list(names),
        )


@dataclass
class FarRange:
    """A run's far-range map and what came with it (see :func:`run_far_range`)."""

    result: Any  # furrow.farrange.FarRangeResult
    samples: TrainingSamples
    n_training_samples: int
    seconds: float
    notes: list[str] = field(default_factory=list)

    @property
    def map(self):
        return self.result.map


def gather_samples(paths: Sequence[str | Path]) -> TrainingSamples | None:
    """The labelled tiles of every run folder among ``paths`` that has ``far_range_samples.npz``
    (``furrow run`` outputs), concatenated; None when none has any."""
    parts = []
    for p in paths:
        f = Path(p) / SAMPLES_FILE
        if Path(p).is_dir() and f.is_file():
            s = TrainingSamples.load(f)
            if len(s):
                parts.append(s)
    return TrainingSamples.concatenate(parts) if parts else None


def run_far_range(
    run,
    smoothed,
    patches: pd.DataFrame,
    cfg: FurrowConfig,
    model_dir: str | Path | None = None,
    on_frame: Callable[[int, int], None] | None = None,
) -> FarRange | None:
    """The far-range map of ``run``, or None (with the reason logged) when it cannot have one:
    ``map.far_range`` off, no stereo, or no labelled tile and no training samples.

    The appearance model is fitted here, on the run's own labelled tiles (the classifier's
    labels when a model ran, else the patches' truth labels) plus the training runs' samples
    saved with the terrain model in ``model_dir``: the training runs teach what the classes look
    like at every range, the run's own tiles how they look in this run's light."""
    from furrow.farrange import FarRangeError, far_range_map

    if not cfg.map.far_range or run.stereo is None or len(run.stereo) == 0:
        return None
    t0 = time.perf_counter()
    training = None
    if model_dir is not None and (Path(model_dir) / SAMPLES_FILE).is_file():
        training = TrainingSamples.load(Path(model_dir) / SAMPLES_FILE)
    try:
        res = far_range_map(run, smoothed, patches, cfg, on_frame=on_frame, training=training)
    except FarRangeError as err:
        log.warning("%s", err)
        return None
    overlay_patches(res.map, patches, res.column)
    keep = res.labels != ""
    own = TrainingSamples(
        res.tiles.features[keep],
        res.tiles.range_m[keep],
        np.asarray(res.labels[keep], dtype=str),
        list(res.tiles.feature_names),
    )
    notes = list(res.notes)  # far_range_map's note says what the model was fitted on
    return FarRange(
        res, own, len(training) if training is not None else 0, time.perf_counter() - t0, notes
    )


def overlay_patches(fmap, patches: pd.DataFrame, column: str | None) -> int:
    """Put the near-range labels on the cells of the patch footprints: ground that was felt
    takes the patch classifier's label (colour and proprioception), not the far-range
    appearance model's, so the class raster, the PLY and the GeoJSON's patches agree where they
    overlap. Confidence there is the patch's top class score when it has scores, else 1.
    Returns the number of cells set."""
    if not fmap.classified or column is None or patches is None or not len(patches):
        return 0
    from furrow.features.patches import GroundPointCloud, assign_points_to_patches

    X, Y = fmap.cell_centres()
    xyz = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    t = np.full(X.size, np.iinfo(np.int64).min, np.int64)  # "seen before" every patch
    group = assign_points_to_patches(
        GroundPointCloud(xyz, np.zeros((X.size, 3), np.uint8), t), patches.reset_index(drop=True)
    )
    names = list(fmap.class_names)
    lab = patches[column].fillna("").astype(str).to_numpy(object)
    idx = np.array([names.index(v) if v in names else -1 for v in lab], np.int64)
    scores = [f"score_{c}" for c in names]
    conf = np.ones(len(patches))
    if all(c in patches.columns for c in scores):
        conf = np.nanmax(patches[scores].to_numpy(float), axis=1)
    g = group.reshape(X.shape)
    hit = g >= 0
    hit[hit] = idx[g[hit]] >= 0
    fmap.label[hit] = idx[g[hit]]
    fmap.confidence[hit] = conf[g[hit]]
    return int(hit.sum())


def write_far_range(folder: Path, far: FarRange, origin_lla, yaw_deg: float, patches) -> Any:
    """The ``map_*.tif`` layers and ``far_range_samples.npz`` of ``far`` in ``folder``; returns
    the :class:`furrow.mapping.farrange.RasterFiles`."""
    from furrow.mapping.farrange import write_far_range_rasters

    files = write_far_range_rasters(
        folder,
        far.map,
        origin_lla=origin_lla,
        local_yaw_deg=yaw_deg,
        patches=patches,
        column=far.result.column,
    )
    far.samples.save(Path(folder) / SAMPLES_FILE)
    return files


def truth_raster(source: str | Path | None) -> dict[str, np.ndarray] | None:
    """The simulator's ``label_map.npz`` beside (or inside) the input, as a dict, or None."""
    if source is None:
        return None
    p = Path(source)
    for cand in (p / TRUTH_FILE, p.parent / TRUTH_FILE):
        if cand.is_file():
            with np.load(cand, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
    return None


def _truth_alignment(smoothed, run) -> np.ndarray | None:
    """The SE(3) (4, 4) taking the smoothed world frame to the truth's, fitted on the keyframe
    positions as the ATE is (None without ground-truth poses)."""
    from furrow.graph.api import reference_at_keyframes
    from furrow.metrics.trajectory import umeyama

    ref, inside = reference_at_keyframes(smoothed, run)
    if ref is None or inside.sum() < 3:
        return None
    R, t, _ = umeyama(smoothed.position_xyz_m[inside], ref.position_xyz_m)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def far_range_metrics(far: FarRange, run, smoothed, vo_seconds: float | None, n_vo: int | None):
    """``metrics.json["far_range"]``: counts, areas, the stage's time per keyframe against the
    VO's and, with the simulator's truth raster, ``accuracy_by_range`` (bins of
    :data:`RANGE_BINS_M`, over cells the vehicle never drove on) and the DEM's error within
    10 m."""
    from furrow.farrange import accuracy_by_range, dem_rmse

    fmap, st = far.map, far.result.stats
    n_kf = int(st.get("n_keyframes", len(far.result.tiles.keyframe_t_ns)))
    out: dict[str, Any] = {
        "cell_m": float(fmap.cell_m),
        "class_names": list(fmap.class_names) if fmap.classified else [],
        "tiles": int(st.get("n_tiles", 0)),
        "labelled_tiles": int(st.get("n_labelled_tiles", 0)),
        "training_tiles": far.n_training_samples,
        "keyframes": n_kf,
        "mapped_area_m2": round(float(st["mapped_area_m2"]), 2),
        "path_strip_area_m2": round(float(st["path_strip_area_m2"]), 2),
        "time_s": round(far.seconds, 3),
        "time_per_keyframe_s": round(far.seconds / n_kf, 4) if n_kf else None,
    }
    if st["path_strip_area_m2"] > 0:
        out["area_ratio"] = round(st["mapped_area_m2"] / st["path_strip_area_m2"], 2)
    if vo_seconds is not None and n_vo:
        out["vo_time_per_keyframe_s"] = round(vo_seconds / n_vo, 4)
    out["classified"] = bool(fmap.classified)
    truth = truth_raster(run.source)
    if truth is None or not fmap.classified:
        return out
    T = _truth_alignment(smoothed, run)
    acc = accuracy_by_range(fmap, truth, T, RANGE_BINS_M)
    out["accuracy_by_range"] = {
        f"{lo:g}-{hi:g}": {
            "accuracy": b["accuracy"],
            "cells": b["n_cells"],
            "correct": int(round((b["accuracy"] or 0.0) * b["n_cells"])),
        }
        for (lo, hi), b in zip(RANGE_BINS_M, acc["bins"], strict=True)
    }
    out["accuracy_off_path"] = acc["accuracy"]
    out["cells_off_path"] = acc["n_cells"]
    if "height_m" in truth:
        dem = dem_rmse(fmap, truth, DEM_CHECK_M, T)
        out["dem_rmse_m"] = dem["rmse_m"]
        out["dem_median_abs_m"] = dem["median_abs_m"]
        out["dem_cells"] = dem["n_cells"]
    return out


class PosesFromFile:
    """The smoothed poses of an output folder (``trajectory_tum.txt``) with the interface the
    far-range map uses: ``t_ns``, ``position_xyz_m``, ``T_world_body``, ``interpolate``."""

    def __init__(self, path: Path) -> None:
        from furrow.io.trajectory import read_tum

        traj = read_tum(path)
        self.t_ns = traj.t_ns
        self.T_world_body = traj.T_world_body
        self.position_xyz_m = traj.position_xyz_m

    def interpolate(self, t_ns: np.ndarray) -> dict[str, np.ndarray]:
        from furrow.graph.lie import interpolate_poses

        t = np.clip(np.asarray(t_ns, np.int64), self.t_ns[0], self.t_ns[-1])
        return {"T_world_body": interpolate_poses(self.t_ns, self.T_world_body, t)}


def map_output_dir(
    out_dir: str | Path,
    model_dir: str | Path | None = None,
    config: FurrowConfig | None = None,
    on_frame: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """``furrow map OUT_DIR``: (re)make the far-range map of an existing ``furrow run`` output
    folder from its log (``metrics.json["input"]``), its configuration (``config.yaml``, unless
    ``config`` is given), its smoothed poses and its ``patches.csv``; writes the ``map_*.tif``
    layers, the class regions into the GeoJSON, ``far_range_samples.npz`` and
    ``metrics.json["far_range"]``. Returns that dict.

    Raises:
        ReaderError: the folder is not a ``furrow run`` output, or its log has moved.
        FurrowError: the log has no stereo, or no tile could be labelled.
    """
    from furrow.config import load_config
    from furrow.io import read_run
    from furrow.io.trajectory import write_json
    from furrow.mapping.export import resolve_origin

    out = Path(out_dir)
    need = [out / "metrics.json", out / "trajectory_tum.txt", out / "patches.csv"]
    missing = [p.name for p in need if not p.is_file()]
    if missing:
        raise ReaderError(
            f"{out}: not a `furrow run` output folder (no {', '.join(missing)}); run "
            "`furrow run LOG --out DIR` first"
        )
    metrics = json.loads((out / "metrics.json").read_text())
    src = Path(str(metrics.get("input", "")))
    if not src.exists():
        raise ReaderError(
            f"{out}: its log {src} is gone; the far-range map needs its stereo images (move the "
            "log back or rerun `furrow run`)"
        )
    cfg = config or (
        load_config([out / "config.yaml"]) if (out / "config.yaml").is_file() else FurrowConfig()
    )
    cfg = cfg.model_copy(update={"map": cfg.map.model_copy(update={"far_range": True})})
    run = read_run(src, cfg)
    if run.stereo is None:
        raise FurrowError(f"{src}: the log has no stereo images, so no far-range map")
    poses = PosesFromFile(out / "trajectory_tum.txt")
    patches = pd.read_csv(out / "patches.csv")
    far = run_far_range(run, poses, patches, cfg, model_dir, on_frame)
    if far is None:
        raise FurrowError(
            f"{out}: no far-range map: no tile lies on a labelled patch and no training samples "
            "were given; classify the run (`furrow run --model`) or pass --model"
        )
    origin, yaw = resolve_origin(run.gnss.origin_lla if run.gnss is not None else None, cfg.map)
    rasters = write_far_range(out, far, origin, yaw, patches)
    _append_regions(out, far, origin, yaw, rasters.grid)
    figures = far_range_metrics(far, run, poses, None, None)
    figures["rasters"] = sorted(p.name for p in rasters.paths.values())
    metrics["far_range"] = figures
    metrics.setdefault("notes", [])
    metrics["notes"] = [n for n in metrics["notes"] if not n.startswith("Far-range")] + far.notes
    write_json(out / "metrics.json", metrics)
    return figures


def _append_regions(out: Path, far: FarRange, origin, yaw, grid) -> None:
    """Replace the far-range class regions in the folder's GeoJSON by ``far``'s."""
    from furrow.io.atomic import atomic_write_text
    from furrow.mapping.farrange import far_range_features

    regions = far_range_features(far.map, origin, yaw, grid)
    for name in ("terrain_map.geojson", "terrain_map_local_enu.geojson"):
        p = out / name
        if p.is_file():
            doc = json.loads(p.read_text())
            kept = [
                f
                for f in doc.get("features", [])
                if f.get("properties", {}).get("feature_type") != "far_range_region"
            ]
            doc["features"] = kept + regions
            atomic_write_text(p, json.dumps(doc, allow_nan=False, separators=(",", ":")) + "\n")
