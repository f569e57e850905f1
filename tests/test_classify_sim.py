"""The terrain classifier on furrow.sim runs, features from the chain (issue 7, simulated).

A small version of bench/classify_sim.py: one 10 m training run and one independent test
run (other seed: texture, lighting, soil) per class, rendered at 320x240, smoothed without
VO (encoders, IMU, GNSS), stitched and classified; a held-out test as the paper's Tables
2-5. The bench prints the full-size tables (59 training patches per class, the paper's test
mix)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import simruns

from furrow.classify import holdout
from furrow.config import FurrowConfig
from furrow.eval.classifier import report_from_predictions
from furrow.features.extract import run_features
from furrow.features.table import concat_tables
from furrow.graph import smooth_run
from furrow.sim import build_run

PRESETS = {
    "ploughed": "train-ploughed",
    "dirt_road": "train-dirt-road",
    "unploughed": "train-unploughed",
    "gravel": "train-gravel",
}
COMPLETE = ["valid_colour", "valid_geometric", "valid_proprio"]


def _route(preset: str, role: str) -> dict:
    # the look of before issue 16: the colour figure (holdout on one run per class) was
    # measured on it; bench/appearance_sim.py measures colour on the new look
    data = simruns.appearance_off(preset).model_dump(mode="json")
    data["segments"][0]["length_m"] = 10.0
    data["name"] = f"{preset}-{role}"
    return data


@pytest.fixture(scope="module")
def sim_tables() -> tuple[pd.DataFrame, pd.DataFrame]:
    parts = {"train": [], "test": []}
    for role, base in (("train", 31), ("test", 41)):
        for k, preset in enumerate(PRESETS.values()):
            sim = build_run(_route(preset, role), seed=base + k, resolution=(320, 240))
            smoothed = smooth_run(sim.run, sim.config)
            parts[role].append(run_features(sim.run, smoothed, sim.config).table)
    out = []
    for role in ("train", "test"):
        t = concat_tables(parts[role])
        out.append(t[t[COMPLETE].all(axis=1)].reset_index(drop=True))
    return out[0], out[1]


@pytest.mark.slow
def test_every_class_has_complete_patches_with_true_labels(sim_tables):
    for t in sim_tables:
        counts = t["label"].value_counts()
        assert set(counts.index) == set(PRESETS)
        assert counts.min() >= 10  # 10 m: 14 patches, the first without colour


@pytest.mark.slow
def test_holdout_tables_on_independent_runs(sim_tables):
    train, test = sim_tables
    cfg = FurrowConfig().classifier
    acc = {}
    for fs in ("colour", "geometric", "proprio", "colour+proprio", "all"):
        rep = report_from_predictions(holdout(train, test, fs, cfg))
        acc[fs] = rep.overall_accuracy
        pc = rep.per_class_table()
        assert list(pc.columns[:5]) == [
            "Recall (%)",
            "Specificity (%)",
            "Precision (%)",
            "Accuracy (%)",
            "F1-score (%)",
        ]
        assert int(pc["Patches"].sum()) == len(test)
    # measured (seeds 31-34 / 41-44, 13 patches per class and side): colour 98.1, geometric
    # 59.6, proprio 75.0, colour+proprio 78.8, all 86.5 %. With so few training patches from
    # one run per class, the per-run accelerometer z bias in az_rms_m_s2 drags the combined
    # sets below colour here; the bench's 59 per class does not show it (see its report).
    assert acc["colour"] >= 0.9
    assert acc["all"] >= max(acc["geometric"], acc["proprio"])
    assert acc["proprio"] >= 0.5 and acc["geometric"] >= 0.4  # chance: 25 %
    assert np.isfinite(list(acc.values())).all()
