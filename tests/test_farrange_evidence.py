"""The felt patches' calibrated probabilities in the far-range log-odds fusion, and patches
rejected as unknown in the tile labels (issue 25)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from furrow.classify import UNKNOWN
from furrow.farrange import TileSet, build_far_range_map, label_tiles, view_weight
from furrow.farrange.fusion import PATCH_WEIGHT, patch_cells, patch_evidence
from furrow.farrange.labels import UNLABELLED
from furrow.farrange.tiles import TILE_FEATURES


def _tiles() -> TileSet:
    ts = TileSet.empty(0.25)
    ts.features = np.zeros((1, len(TILE_FEATURES)))
    ts.xyz_m = np.array([[1.1, 0.1, 0.0]])
    ts.range_m = np.array([3.0])
    ts.t_ns = np.array([0], np.int64)
    ts.view_tile = np.array([0])
    ts.view_ij = np.array([[4, 0]])  # the cell [1.0, 1.25) x [0, 0.25)
    ts.view_range_m = np.array([3.0], np.float32)
    ts.view_cell_angle_rad = np.full(1, 0.5, np.float32)
    ts.view_rgb = np.zeros((1, 3), np.uint8)
    return ts


def _patches() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "patch_id": [0, 1],
            "t_start_ns": [10, 20],
            "t_end_ns": [20, 30],
            "centre_x_m": [0.35, 1.05],
            "centre_y_m": [0.0, 0.0],
            "yaw_rad": [0.0, 0.0],
            "length_m": [0.7, 0.7],
            "width_m": [0.7, 0.7],
            "predicted_label": ["a", UNKNOWN],
            "score_a": [0.9, 0.55],
            "score_b": [0.1, 0.45],
        }
    )


def test_patch_cells_cover_the_footprint():
    cells, owner = patch_cells(np.array([[0.35, 0.0, 0.0, 0.7, 0.7]]), 0.25)
    # centres (i + 0.5) 0.25 within x in [0, 0.7], y in [-0.35, 0.35]: i 0..2, j -1..0
    assert sorted(map(tuple, cells)) == [(i, j) for i in range(3) for j in range(-1, 1)]
    assert (owner == 0).all()


def test_felt_patches_enter_the_fusion_with_their_probabilities():
    ts, pt = _tiles(), _patches()
    felt = patch_evidence(pt, ["a", "b"])
    assert felt is not None and felt[1].shape == (2, 2)
    proba = np.array([[0.3, 0.7]])
    path = np.array([[0.0, 0.0], [1.4, 0.0]])
    plain = build_far_range_map(ts, proba, ["a", "b"], path, 0.7)
    fm = build_far_range_map(ts, proba, ["a", "b"], path, 0.7, patches=felt)
    # a cell only the first patch covers: its probabilities alone, as the patch gave them
    ix, iy, ok = fm.cell_of(np.array([[0.125, 0.125], [1.125, 0.125]]))
    assert ok.all()
    assert fm.proba[ix[0], iy[0]] == pytest.approx([0.9, 0.1], rel=1e-5)
    assert fm.label[ix[0], iy[0]] == -1  # unseen by the camera: no far-range view
    # the viewed cell under the second (rejected) patch: the view and the patch's scores
    w = float(view_weight(3.0, 0.5))
    pa, pb = 0.3**w * 0.55**PATCH_WEIGHT, 0.7**w * 0.45**PATCH_WEIGHT
    assert fm.proba[ix[1], iy[1]] == pytest.approx([pa / (pa + pb), pb / (pa + pb)], rel=1e-5)
    assert plain.proba[ix[1], iy[1]] == pytest.approx(
        np.array([0.3**w, 0.7**w]) / (0.3**w + 0.7**w)
    )
    # no scores, no evidence
    assert patch_evidence(pt.drop(columns=["score_a", "score_b"]), ["a", "b"]) is None


def test_unknown_patches_label_no_tile():
    ts, pt = _tiles(), _patches()
    ts.t_ns = np.array([0], np.int64)  # seen before either patch was entered
    assert label_tiles(ts, pt)[0] == UNLABELLED  # in the rejected patch's footprint
    pt.loc[1, "predicted_label"] = "b"
    assert label_tiles(ts, pt)[0] == "b"
