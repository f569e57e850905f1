"""furrow.jobs.map, the far-range map as a job: training samples carried from run folders to the
model, the near-range labels put on the felt cells, and ``furrow map`` refusing what it cannot
map with one line each."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from furrow.errors import FurrowError, ReaderError
from furrow.farrange import FarRangeMap
from furrow.jobs.map import (
    SAMPLES_FILE,
    TrainingSamples,
    gather_samples,
    map_output_dir,
    overlay_patches,
)


def _samples(n: int, label: str, names=("a", "b")) -> TrainingSamples:
    rng = np.random.default_rng(n)
    return TrainingSamples(
        rng.normal(size=(n, len(names))), rng.uniform(0, 20, n), np.full(n, label), list(names)
    )


def test_samples_round_trip_and_gather_from_run_folders(tmp_path):
    for k, lab in enumerate(("gravel", "ploughed")):
        run = tmp_path / f"run{k}"
        run.mkdir()
        _samples(5 + k, lab).save(run / SAMPLES_FILE)
    (tmp_path / "empty").mkdir()
    got = gather_samples([tmp_path / "run0", tmp_path / "run1", tmp_path / "empty"])
    assert len(got) == 11 and got.features.shape == (11, 2)
    assert sorted(set(got.labels)) == ["gravel", "ploughed"]
    back = TrainingSamples.load(tmp_path / "run1" / SAMPLES_FILE)
    np.testing.assert_allclose(back.range_m, _samples(6, "ploughed").range_m, rtol=1e-6)
    assert gather_samples([tmp_path / "empty"]) is None


def test_samples_of_different_tile_features_do_not_mix(tmp_path):
    with pytest.raises(ReaderError, match="different furrow versions"):
        TrainingSamples.concatenate([_samples(3, "x"), _samples(3, "y", names=("a", "c"))])
    bad = tmp_path / SAMPLES_FILE
    bad.write_bytes(b"not an npz")
    with pytest.raises(ReaderError, match="not a far-range sample file"):
        TrainingSamples.load(bad)


def _map(nx=40, ny=20, cell=0.25) -> FarRangeMap:
    shape = (nx, ny)
    return FarRangeMap(
        origin_xy_m=np.array([0.125, 0.125]),
        cell_m=cell,
        class_names=["dirt_road", "gravel"],
        proba=np.full((*shape, 2), 0.5, np.float32),
        label=np.ones(shape, np.int16),  # gravel everywhere from appearance
        confidence=np.full(shape, 0.6, np.float32),
        n_views=np.ones(shape, np.int32),
        nearest_range_m=np.full(shape, 3.0, np.float32),
        on_path=np.zeros(shape, bool),
        rgb=np.zeros((*shape, 3), np.uint8),
        rgb_valid=np.ones(shape, bool),
        dem_m=np.zeros(shape, np.float32),
    )


def test_felt_cells_take_the_patch_label_and_score():
    fmap = _map()
    patches = pd.DataFrame(
        {
            "patch_id": [0, 1],
            "t_start_ns": [10, 20],
            "t_end_ns": [20, 30],
            "centre_x_m": [2.0, 7.0],
            "centre_y_m": [2.5, 2.5],
            "yaw_rad": [0.0, 0.0],
            "length_m": [0.7, 0.7],
            "width_m": [0.7, 0.7],
            "predicted_label": ["dirt_road", "unknown_class"],
            "score_dirt_road": [0.9, 0.2],
            "score_gravel": [0.1, 0.8],
        }
    )
    n = overlay_patches(fmap, patches, "predicted_label")
    X, Y = fmap.cell_centres()
    inside0 = (np.abs(X - 2.0) < 0.35) & (np.abs(Y - 2.5) < 0.35)
    assert n == inside0.sum() > 0
    assert (fmap.label[inside0] == 0).all() and np.allclose(fmap.confidence[inside0], 0.9)
    assert (fmap.label[~inside0] == 1).all()  # a class the map does not know changes nothing


def test_furrow_map_refuses_a_folder_that_is_no_run_output(tmp_path):
    with pytest.raises(ReaderError, match="not a `furrow run` output folder"):
        map_output_dir(tmp_path)
    for name in ("trajectory_tum.txt", "patches.csv"):
        (tmp_path / name).write_text("")
    (tmp_path / "metrics.json").write_text(json.dumps({"input": str(tmp_path / "gone.mcap")}))
    with pytest.raises(ReaderError, match="is gone"):
        map_output_dir(tmp_path)
    assert issubclass(ReaderError, FurrowError)
