"""Labels of far-range tiles from the patches the vehicle later drove over (issue 16).

The paper's two-step rule, "seen before felt": a tile takes a patch's label when its ground
centre lies in the patch's footprint (the oriented chassis rectangle) and the keyframe that saw
it came before the vehicle entered the patch (``t_ns < t_start_ns``); a tile in two footprints
(at a turn) takes the nearer centre's (:func:`furrow.features.patches.assign_points_to_patches`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from furrow.errors import DataError
from furrow.farrange.tiles import TileSet
from furrow.features.patches import GroundPointCloud, assign_points_to_patches
from furrow.metrics.classifier import UNKNOWN

__all__ = ["UNLABELLED", "label_tiles", "label_column"]

UNLABELLED = ""
"""Label of a tile no patch labels."""

_FOOTPRINT = ("t_start_ns", "centre_x_m", "centre_y_m", "yaw_rad", "length_m", "width_m")


def label_column(patches: pd.DataFrame) -> str | None:
    """The column to learn from: ``predicted_label`` (self-supervised from the run's
    classifier) when it holds a label, else ``label`` (training runs' truth), else None."""
    for col in ("predicted_label", "label"):
        if col in patches.columns:
            vals = patches[col].fillna("").astype(str)
            if (vals != "").any():
                return col
    return None


def label_tiles(
    tiles: TileSet, patches: pd.DataFrame, column: str = "predicted_label"
) -> np.ndarray:
    """(N,) object array: each tile's label from ``patches[column]`` under the seen-before-felt
    rule (module docstring), :data:`UNLABELLED` for tiles in no footprint, seen too late, or
    in a patch without a label or labelled ``"unknown"`` (rejected by the classifier).

    Raises:
        DataError: ``patches`` lacks a footprint column or ``column``.
    """
    missing = [c for c in (*_FOOTPRINT, column) if c not in patches.columns]
    if missing:
        raise DataError(
            f"label_tiles: the patch table lacks {', '.join(missing)}; give patches.csv rows "
            "with footprints (furrow.features.patches.patch_footprints)"
        )
    out = np.full(len(tiles), UNLABELLED, dtype=object)
    if len(tiles) == 0 or len(patches) == 0:
        return out
    pts = GroundPointCloud(tiles.xyz_m, np.zeros((len(tiles), 3), np.uint8), tiles.t_ns)
    group = assign_points_to_patches(pts, patches.reset_index(drop=True))
    lab = patches[column].fillna("").astype(str).to_numpy(object)
    lab[lab == UNKNOWN] = UNLABELLED  # a patch the classifier rejected teaches nothing
    hit = group >= 0
    out[hit] = lab[group[hit]]
    return out
