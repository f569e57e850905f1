"""Real data floors: the Vulpi Husky runs (proprio features on 0.70 m patches) and the terrain
photographs (colour features). Each floor sits a few points under what bench/classify_vulpi.py
and bench/classify_images.py measure, so a regression fails CI."""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd
import pytest

from furrow.cli import main
from furrow.eval.classifier import evaluate_classifier, write_report
from furrow.jobs.chain import feature_table_from_paths

# measured (bench, seed 0, runs balanced): paper set 78.9 / 82.6, proprio_ext 93.7 / 95.7,
# proprio_dist 92.1 / 93.4; photographs colour 77.7, colour_ext 95.3
FLOORS = {
    ("proprio", "kfold"): 0.76,
    ("proprio", "grouped"): 0.79,
    ("proprio_ext", "kfold"): 0.90,
    ("proprio_ext", "grouped"): 0.93,
    ("proprio_dist", "kfold"): 0.89,
    ("proprio_dist", "grouped"): 0.90,
}


@pytest.fixture(scope="module")
def vulpi(data_root):
    return feature_table_from_paths([data_root / "vulpi_husky"])


@pytest.fixture(scope="module")
def photos(data_root):
    return feature_table_from_paths([data_root / "terrain_images"])


def test_vulpi_patches(vulpi):
    assert vulpi["run"].nunique() == 18
    assert 540 <= len(vulpi) <= 600  # 409 m of travel in 0.70 m patches
    assert vulpi["valid_proprio"].all()
    counts = vulpi.groupby("label")["run"].nunique().to_dict()
    assert counts == {"CONCRETE": 6, "DIRT_ROAD": 1, "PLOUGHED": 6, "UNPLOUGHED": 5}


@pytest.mark.parametrize(("features", "protocol"), sorted(FLOORS))
def test_vulpi_floors(vulpi, features, protocol):
    r = evaluate_classifier(vulpi, features, protocol)
    assert r.overall_accuracy >= FLOORS[(features, protocol)], r.summary_line()
    if protocol == "grouped":
        assert r.dropped_classes == ["DIRT_ROAD"] and len(r.classes) == 3
    # ploughed ground is the easy class with any proprio set (the paper's Table 3 too)
    assert r.per_class.loc["PLOUGHED", "f1"] > 0.9


@pytest.mark.slow
def test_photograph_floors(photos, tmp_path):
    assert len(photos) == 300 and photos["valid_colour"].all()
    paper = evaluate_classifier(photos, "colour", "kfold")
    ext = evaluate_classifier(photos, "colour_ext", "kfold")
    assert paper.overall_accuracy >= 0.74, paper.summary_line()
    assert ext.overall_accuracy >= 0.92, ext.summary_line()
    assert (ext.per_class["recall"] > 0.85).all()
    paths = write_report(ext, tmp_path)
    cm = pd.read_csv(paths["confusion"], index_col=0)
    assert cm.to_numpy().sum() == 300 and np.trace(cm.to_numpy()) == round(
        300 * ext.overall_accuracy
    )
    assert paths["png"].stat().st_size > 1000
    assert "| Terrain type |" in paths["markdown"].read_text()


def _cli(args, capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["furrow", "-q", *args])
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = int(exc.code or 0)
    return code, *capsys.readouterr()


@pytest.mark.slow
def test_cli_end_to_end(data_root, vulpi, tmp_path, capsys, monkeypatch):
    runs = str(data_root / "vulpi_husky")
    code, out, err = _cli(
        ["eval", "classifier", runs, "--features", "proprio", "--protocol", "grouped"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    expected = evaluate_classifier(vulpi, "proprio", "grouped").overall_accuracy
    assert f"overall accuracy: {expected:.3f}\n" in out
    assert "CONCRETE" in out and "DIRT_ROAD" not in out.split("\n\n")[1]  # left out (1 run)

    model = tmp_path / "model"
    code, out, err = _cli(
        ["train", runs, "--features", "proprio_ext", "--out", str(model)], capsys, monkeypatch
    )
    assert code == 0, err
    assert (model / "model.joblib").is_file() and (model / "model.json").is_file()
    assert f"on {len(vulpi)} patches of 18 runs" in out

    one = data_root / "vulpi_husky" / "PLOUGHED"
    code, out, err = _cli(
        ["classify", str(one), "--model", str(model), "--out", str(tmp_path / "cls")],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    patches = pd.read_csv(tmp_path / "cls" / "patches.csv")
    assert len(patches) == (vulpi["label"] == "PLOUGHED").sum()
    assert (patches["predicted_label"] == "PLOUGHED").mean() > 0.95  # its own training runs
    scores = patches[[c for c in patches.columns if c.startswith("score_")]]
    assert np.allclose(scores.sum(axis=1), 1.0)

    # a model whose features the data lack: one line, exit code 1
    photos_model = tmp_path / "photos"
    code, _, err = _cli(
        ["train", str(data_root / "terrain_images"), "-f", "colour", "--out", str(photos_model)],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    code, _, err = _cli(
        ["classify", str(one), "--model", str(photos_model), "--out", str(tmp_path / "x")],
        capsys,
        monkeypatch,
    )
    assert code == 1
    assert err.strip().startswith("furrow: error: the data lack the model's feature set(s) colour")
