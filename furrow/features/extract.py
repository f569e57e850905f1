"""The FeatureTable of one run on its optimised poses: proprioceptive features per patch of
travel, footprints on the smoothed path, and colour/geometry of the stitched stereo points."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from furrow.config import FurrowConfig
from furrow.features.patch_images import PATCH_IMAGE_FEATURES, crop_features, plan_patch_crops
from furrow.features.patches import (
    GroundPointCloud,
    assign_points_to_patches,
    exteroceptive_features,
    patch_footprints,
    select_frames,
    stereo_ground_points,
)
from furrow.features.proprio import VehicleStates, proprio_feature_table
from furrow.features.table import finalize_table
from furrow.graph.result import SmoothedRun
from furrow.streams import Run

__all__ = ["RunFeatures", "run_features", "with_stereo_features"]

log = logging.getLogger(__name__)


@dataclass
class RunFeatures:
    """A run's FeatureTable (one row per patch, footprints included), the stitched ground
    points and the patch index of each point (-1: in no patch)."""

    table: pd.DataFrame
    points: GroundPointCloud
    point_patch: object  # np.ndarray (N,) int64


def run_features(
    run: Run,
    smoothed: SmoothedRun,
    config: FurrowConfig | None = None,
    frame_spacing_m: float = 1.05,
    on_frame: Callable[[int, int], None] | None = None,
) -> RunFeatures:
    """Patches every ``patches.travel_m`` along the smoothed path with the proprioceptive set
    P (load-compensated f_r with the smoothed tilt, slip from the graph, a_z statistics), the
    footprint of each, and, when the run has stereo, the exteroceptive set E from ground
    points triangulated every ``frame_spacing_m`` of travel (one and a half patches: the
    ground is matched out to 6 m, so each footprint is seen from three or four viewpoints
    before the vehicle reaches it). On the simulator's runs (``bench/features_sim.py``,
    640x480, haze-free control) 98.6-100 % of the footprints' c1c2c3 means were within
    0.01 rad of the truth at 1.05 m, the 90th percentile of the error 0.0024-0.0032 rad
    (0.0017-0.0028 rad at 0.7 m), and feature extraction for a 10-minute run took 7.7-8.4 s
    at 1.05 m against 11.8-13.7 s at 0.7 m (about half of it reading and decoding the PNG
    pairs from the bag).

    Raises:
        DataError: the run lacks IMU or wheel data, or travels less than one patch.
    """
    cfg = config or FurrowConfig()
    table = proprio_feature_table(run, cfg, VehicleStates.from_smoothed(smoothed))
    T_at = lambda t: smoothed.interpolate(t)["T_world_body"]  # noqa: E731
    table = patch_footprints(table, smoothed.t_ns, smoothed.T_world_body, cfg, interpolate=T_at)
    return with_stereo_features(run, smoothed, table, cfg, frame_spacing_m, on_frame)


def with_stereo_features(
    run: Run,
    smoothed: SmoothedRun,
    table: pd.DataFrame,
    config: FurrowConfig | None = None,
    frame_spacing_m: float = 1.05,
    on_frame: Callable[[int, int], None] | None = None,
) -> RunFeatures:
    """The patches of ``table`` (footprints on the smoothed path) with the exteroceptive set E
    from the stitched stereo ground points (see :func:`run_features`; matched out to
    ``features.ground_range_m``), and the points themselves: all that needs only stereo and
    the smoothed poses. A run without stereo gets no points and invalid colour/geometry.
    The light-invariant ``colour_inv`` features come from each footprint cut out of the
    nearest keyframe image that saw it whole
    (:mod:`furrow.features.patch_images`)."""
    cfg = config or FurrowConfig()
    T_at = lambda t: smoothed.interpolate(t)["T_world_body"]  # noqa: E731
    points = GroundPointCloud.empty()
    inv = np.full((len(table), len(PATCH_IMAGE_FEATURES)), np.nan)
    if run.stereo is not None:
        inside = (run.stereo.t_ns >= smoothed.t_ns[0]) & (run.stereo.t_ns <= smoothed.t_ns[-1])
        candidates = inside.nonzero()[0]
        picked = select_frames(
            run.stereo.t_ns[candidates], smoothed.t_ns, smoothed.T_world_body, frame_spacing_m
        )
        frames = candidates[picked]
        log.info(
            "stitching ground points from %d of %d stereo frames", len(frames), len(run.stereo)
        )
        T_body_cam = cfg.sensors.T_body_cam()
        plan = plan_patch_crops(
            run.stereo.t_ns[frames], T_at, T_body_cam, run.stereo.calibration, table
        )

        def on_left(k: int, left: np.ndarray) -> None:
            if k in plan:
                crop_features(left, plan[k], inv)

        points = stereo_ground_points(
            run.stereo,
            frames,
            T_at,
            cfg,
            max_range_m=cfg.features.ground_range_m,
            on_frame=on_frame,
            on_left=on_left,
        )
    group = assign_points_to_patches(points, table)
    ext = exteroceptive_features(points, group, len(table), cfg.patches.min_points)
    ext[PATCH_IMAGE_FEATURES] = inv
    table = table.drop(columns=[c for c in ext.columns if c in table.columns])
    table = pd.concat([table.reset_index(drop=True), ext], axis=1)
    if run.stereo is None:
        table["valid_colour"] = False
        table["valid_geometric"] = False
    return RunFeatures(table=finalize_table(table), points=points, point_patch=group)
