"""Multi-run commands skip a run that cannot serve, say why, and carry the count in their
outputs; ``--strict`` fails on the first. Time windows (``patches.mode``) let a run that
turns on the spot take part.

The Vulpi-layout folder is built from the real runs (tests/vulpi_layout.py): two good runs of
CONCRETE and PLOUGHED each, and in PLOUGHED a spin on the spot (7), a too-short run (8) and a
corrupt one (9).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import simruns
import vulpi_layout

from furrow.config import config_from_dict
from furrow.errors import FurrowError, NoPatchError, ReaderError, UnusableRunError
from furrow.features.proprio import interval_index, patch_spans, proprio_feature_table
from furrow.io import run_sources
from furrow.io.usable import RunUsage


@pytest.fixture(scope="module")
def layout(data_root, tmp_path_factory):
    root = tmp_path_factory.mktemp("vulpi_layout")
    vulpi_layout.build(data_root, root)
    return root


@pytest.fixture(scope="module")
def auto_yaml(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "auto.yaml"
    p.write_text("patches:\n  mode: auto\n")
    return p


def _warnings(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("WARNING")]


def test_eval_classifier_skips_and_says_why(layout, tmp_path):
    out = tmp_path / "eval"
    proc = simruns.furrow_cli(
        "eval", "classifier", str(layout), "--features", "proprio_ext", "--out", str(out)
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    warn = _warnings(proc.stderr)
    assert len(warn) == 3, proc.stderr
    assert "PLOUGHED/7" in warn[0] and "travels 0.00 m" in warn[0] and "patches.mode" in warn[0]
    assert "PLOUGHED/8" in warn[1] and "less than one patch" in warn[1]
    assert "PLOUGHED/9" in warn[2] and "pro_9.csv: cannot read CSV" in warn[2]
    line = "4 of 7 runs used; 3 skipped (no patch 2, unreadable 1)"
    assert line in proc.stdout
    md = (out / "classifier_proprio_ext_kfold.md").read_text()
    assert line in md and "skipped PLOUGHED/9" in md
    runs = pd.read_csv(out / "classifier_proprio_ext_kfold_runs.csv")
    assert runs["status"].tolist() == ["used"] * 4 + ["skipped"] * 3 + ["summary"]
    assert runs["reason"].iloc[4:7].tolist() == ["no patch", "no patch", "unreadable"]
    assert runs["message"].iloc[-1] == line


def test_train_skips_and_records_the_runs(layout, tmp_path):
    out = tmp_path / "model"
    proc = simruns.furrow_cli("train", str(layout), "--features", "proprio_ext", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert len(_warnings(proc.stderr)) == 3
    assert "4 of 7 runs used; 3 skipped (no patch 2, unreadable 1)" in proc.stdout
    meta = json.loads((out / "model.json").read_text())
    usage = meta["extra"]["run_usage"] if "extra" in meta else meta["run_usage"]
    assert [s["run"] for s in usage["skipped"]] == ["PLOUGHED/7", "PLOUGHED/8", "PLOUGHED/9"]


def test_auto_mode_uses_the_spin_run(layout, auto_yaml, tmp_path):
    out = tmp_path / "eval"
    proc = simruns.furrow_cli(
        "eval", "classifier", str(layout), "-f", "proprio_ext", "-c", str(auto_yaml),
        "--out", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "5 of 7 runs used; 2 skipped (no patch 1, unreadable 1)" in proc.stdout
    pred = pd.read_csv(out / "classifier_proprio_ext_kfold_predictions.csv")
    spin = pred[pred["run"] == "PLOUGHED/7"]
    assert len(spin) >= 15 and spin["predicted_label"].notna().all()
    train = simruns.furrow_cli(
        "train", str(layout), "-f", "proprio_ext", "-c", str(auto_yaml), "--out",
        str(tmp_path / "m"),
    )  # fmt: skip
    assert train.returncode == 0 and "5 of 7 runs used" in train.stdout


def test_strict_fails_on_the_first(layout, tmp_path):
    for cmd in (["eval", "classifier"], ["train", "--out", str(tmp_path / "m")]):
        proc = simruns.furrow_cli(*cmd, str(layout), "-f", "proprio_ext", "--strict")
        assert proc.returncode == 1
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert lines[0].startswith("furrow: error: run 'PLOUGHED/7': travels 0.00 m")
    assert not (tmp_path / "m").exists()


def test_nothing_usable_is_one_line(layout, tmp_path):
    bad = tmp_path / "bad" / "PLOUGHED"
    src = layout / "PLOUGHED"
    bad.mkdir(parents=True)
    for n in (8, 9):
        for k in ("imu", "pro"):
            (bad / f"{k}_{n}.csv").write_bytes((src / f"{k}_{n}.csv").read_bytes())
    proc = simruns.furrow_cli("eval", "classifier", str(bad.parent), "-f", "proprio")
    assert proc.returncode == 1
    err = [ln for ln in proc.stderr.splitlines() if not ln.startswith("WARNING")]
    assert err == [
        "furrow: error: eval classifier: no usable run (0 of 2 runs used; 2 skipped (no patch 1,"
        " unreadable 1)); first: PLOUGHED/8: run 'PLOUGHED/8': travels 0.56 m, less than one "
        "patch (0.7 m); use a longer run or a smaller patches.travel_m, or patches.mode: auto "
        "for time windows"
    ]


def test_a_class_too_small_for_the_folds_is_named(layout, tmp_path):
    small = tmp_path / "small"
    for cls, n in (("CONCRETE", 1), ("PLOUGHED", 1)):
        vulpi_layout.copy_run(layout / cls, small / cls, n)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("classifier:\n  n_splits: 15\n")
    proc = simruns.furrow_cli("eval", "classifier", str(small), "-f", "proprio", "-c", str(cfg))
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        "furrow: error: 15-fold needs >= 15 patches per class; class 'CONCRETE' has 14; add "
        "runs of it or lower classifier.n_splits"
    ]


# ------------------------------------------------------------------ library level


def test_run_sources_read_pairs_one_by_one(layout):
    srcs = run_sources(layout)
    assert [s.name for s in srcs] == [
        "CONCRETE/1", "CONCRETE/2", "PLOUGHED/1", "PLOUGHED/2", "PLOUGHED/7", "PLOUGHED/8",
        "PLOUGHED/9",
    ]  # fmt: skip
    assert srcs[0].load()[0].label == "CONCRETE"
    with pytest.raises(ReaderError, match=r"pro_9\.csv: cannot read CSV"):
        srcs[-1].load()


def test_run_usage_summary_and_strict():
    u = RunUsage()
    u.use("a")
    u.skip("b", NoPatchError("run 'b': travels 0.1 m"))
    u.skip("c", ReaderError("c.bag: cannot read the bag"))
    u.skip("d", UnusableRunError("run 'd': no terrain label", "no label"))
    u.skip("e", NoPatchError("run 'e': travels 0.2 m"))
    assert u.summary_line() == "1 of 5 runs used; 4 skipped (no patch 2, no label 1, unreadable 1)"
    assert u.to_csv().splitlines()[-1].startswith(",summary,,")
    strict = RunUsage(strict=True)
    with pytest.raises(NoPatchError):
        strict.skip("b", NoPatchError("run 'b': travels 0.1 m"))
    with pytest.raises(FurrowError, match=r"^train: no usable run \(0 of 0 runs used"):
        RunUsage().require_some("train")


# ------------------------------------------------------------------ time windows


def _cfg(**patches):
    return config_from_dict({"patches": patches})


def test_time_windows_overlap_in_layers():
    t = np.arange(0, 10_000_000_001, 50_000_000, dtype=np.int64)  # 10 s at 20 Hz
    d = np.zeros(t.size)
    s = patch_spans(t, d, _cfg(mode="time", window_s=2.0, window_overlap=0.5).patches)
    assert len(s) == 9 and set(s.kind) == {"time"}
    np.testing.assert_array_equal(s.t_start_ns, np.arange(9) * 1_000_000_000)
    assert (s.t_end_ns - s.t_start_ns == 2_000_000_000).all()
    for layer in np.unique(s.layer):  # rows of one layer never overlap
        rows = np.flatnonzero(s.layer == layer)
        assert (s.t_start_ns[rows][1:] >= s.t_end_ns[rows][:-1]).all()
    idx = interval_index(t, s.t_start_ns[::2], s.t_end_ns[::2])
    assert idx[0] == 0 and idx[-1] == -1 and (idx >= 0).sum() == 200


@pytest.fixture(scope="module")
def spin_and_stand(data_root, tmp_path_factory):
    """PLOUGHED/3 as a spin on the spot (run 7), and a copy that stands still for its first
    20 s and then drives (run 8)."""
    root = tmp_path_factory.mktemp("spin")
    src = data_root / "vulpi_husky" / "PLOUGHED"
    vulpi_layout.spin_run(src, root / "PLOUGHED", 3, 7)
    vulpi_layout.copy_run(src, root / "PLOUGHED", 3, 8)
    pro = pd.read_csv(root / "PLOUGHED" / "pro_8.csv")
    stand = pro["time"] < pro["time"].iloc[0] + 20
    pro.loc[stand, ["velL", "velR"]] = 0.0
    pro.to_csv(root / "PLOUGHED" / "pro_8.csv", index=False)
    return {s.name: s.load()[0] for s in run_sources(root)}


def test_spin_windows_have_current_not_slip(spin_and_stand):
    spin = spin_and_stand["PLOUGHED/7"]
    with pytest.raises(NoPatchError, match="patches.mode: auto"):
        proprio_feature_table(spin)
    t = proprio_feature_table(spin, _cfg(mode="auto"))
    assert set(t["patch_kind"]) == {"time"} and len(t) >= 15
    assert t["valid_proprio"].all()
    assert np.isfinite(t[["fr", "fr_left", "fr_right", "az_rms_m_s2"]].to_numpy()).all()
    assert (t["fr_left"] > 0).mean() > 0.9  # the backward side counts in its own direction
    assert (t["t_end_ns"] - t["t_start_ns"] == 2_000_000_000).all()


def test_spin_windows_are_not_turning_patches(spin_and_stand):
    """A time window is not flagged turning, so patches.turning_exclude keeps a spin run's
    windows in proprio training (the merge of issues 15 and 17); fr_net (issue 14) takes each
    side's net current in the direction its wheels turn, as fr does."""
    from dataclasses import replace

    from furrow.jobs.train import exclude_turning_from_proprio

    spin = spin_and_stand["PLOUGHED/7"]
    gyro = spin.imu.gyro_rad_s.copy()
    gyro[:, 2] = np.radians(30.0)  # spinning on the spot at 30 deg/s, in every frame
    spin = replace(spin, imu=replace(spin.imu, gyro_rad_s=gyro))
    cfg = config_from_dict(
        {
            "patches": {"mode": "auto", "turning_exclude": True},
            "calibration": {"calibrated": True, "loss_current_a": [0.5, 0.5]},
        }
    )
    t = proprio_feature_table(spin, cfg)
    assert set(t["patch_kind"]) == {"time"}
    assert (t["turn_rate_deg_s"].abs() > cfg.patches.turning_rate_deg_s).all()
    assert not t["turning"].any()
    assert exclude_turning_from_proprio(t, cfg)["valid_proprio"].equals(t["valid_proprio"])
    assert t["valid_proprio"].all()
    assert np.isfinite(t["fr_net"]).all() and (t["fr_net"] < t["fr"]).all()
    assert (t["fr_net"] > 0).mean() > 0.9


def test_standing_start_gives_windows_then_patches(spin_and_stand):
    run = spin_and_stand["PLOUGHED/8"]
    travel = proprio_feature_table(run)
    auto = proprio_feature_table(run, _cfg(mode="auto"))
    kinds = auto["patch_kind"].tolist()
    n_win = kinds.count("time")
    assert 8 <= n_win <= 10 and kinds[:n_win] == ["time"] * n_win
    assert kinds[n_win:] == ["travel"] * (len(kinds) - n_win)
    win = auto[auto["patch_kind"] == "time"]
    assert win["fr"].isna().all() and not win["valid_proprio"].any()  # standing: no f_r
    assert np.isfinite(win["az_rms_m_s2"]).all()
    assert abs((len(kinds) - n_win) - len(travel)) <= 1
    assert (auto["t_start_ns"].diff().dropna() > 0).all()


# ------------------------------------------------------------------ studies


def _fake_outputs(root):
    rng = np.random.default_rng(0)
    dirs = []
    for k, label in enumerate(["dirt_road", "dirt_road", "ploughed", "ploughed"]):
        d = root / f"run{k}"
        d.mkdir(parents=True)
        slip = 0.01 + 0.02 * (label == "ploughed") + 0.002 * rng.standard_normal(12)
        pd.DataFrame({"patch_id": range(12), "slip_mean": slip, "label": label}).to_csv(
            d / "patches.csv", index=False
        )
        dirs.append(d)
    (root / "empty").mkdir()
    (root / "noslip").mkdir()
    pd.DataFrame({"patch_id": [0], "label": ["x"]}).to_csv(root / "noslip" / "patches.csv")
    return [*dirs[:2], root / "empty", *dirs[2:], root / "noslip"]


def test_slip_study_skips_folders(tmp_path):
    dirs = _fake_outputs(tmp_path / "runs")
    out = tmp_path / "study"
    proc = simruns.furrow_cli("study", "slip", *map(str, dirs), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    line = "4 of 6 runs used; 2 skipped (no patch table 1, no slip 1)"
    assert line in proc.stdout and line in (out / "slip_study.md").read_text()
    assert len(_warnings(proc.stderr)) == 2 and "empty: no patches.csv" in proc.stderr
    runs = pd.read_csv(out / "slip_study_runs.csv")
    assert runs.set_index("run").loc["noslip", "reason"] == "no slip"
    strict = simruns.furrow_cli("study", "slip", *map(str, dirs), "--strict")
    assert strict.returncode == 1
    assert strict.stderr.strip().splitlines() == [
        f"furrow: error: {dirs[2]}: no patches.csv; give folders written by `furrow run`"
    ]


def test_localisation_study_names_the_folders_it_left_out(tmp_path):
    dirs = _fake_outputs(tmp_path / "runs")
    proc = simruns.furrow_cli("study", "localisation", *map(str, dirs))
    assert proc.returncode == 1
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("WARNING")]
    assert len(lines) == 1 and "none of the 6 folders has reference_tum.txt" in lines[0]
    assert "0 of 6 runs used; 6 skipped (no reference 6)" in lines[0]
