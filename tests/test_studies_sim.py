"""The slip and localisation studies on simulated runs (issue 9).

Slip: 24 full single-terrain runs without images (six seeds per terrain, tests/simruns.py)
processed by `furrow batch` on a LocalCluster; the study must put the terrains in the
catalogue's order of slip, with 95 % CIs that contain the true mean slip of their patches.
Localisation: the test-sized demo's runs with stereo; the fused trajectory must beat VO alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import simruns

from furrow.eval.studies import write_localisation_study, write_slip_study
from furrow.jobs.batch import run_batch
from furrow.sim import default_catalogue

pytestmark = pytest.mark.slow


@pytest.fixture(scope="session")
def proprio_outputs(tmp_path_factory) -> list[Path]:
    sims = simruns.proprio_sims(tmp_path_factory)
    out = tmp_path_factory.mktemp("study_runs")
    res = run_batch(list(sims.values()), out, workers=2)
    assert res.n_failed == 0, [i.error for i in res.items if i.error]
    return [Path(i.out_dir) for i in res.items]


def test_slip_study_reproduces_the_catalogue_order(proprio_outputs, tmp_path):
    """Four classes at once: each CI at 1 - 0.05 / 4 (Bonferroni), so that all four contain
    their truth with probability >= 95 % (four 95 % CIs all do only about 81 % of the time)."""
    level = 1 - 0.05 / len(simruns.TERRAINS)
    res, files = write_slip_study(proprio_outputs, tmp_path / "study", by="label", level=level)
    t = res.table.set_index("label")
    cat = default_catalogue()
    t["catalogue"] = [cat.classes[c].slip.mean for c in t.index]
    t95 = write_slip_study(proprio_outputs, by="label")[0].table.set_index("label")
    t["ci95_low"], t["ci95_high"] = t95["ci_low"], t95["ci_high"]
    cols = ["mean", "ci_low", "ci_high", "ci95_low", "ci95_high", "true_mean", "catalogue"]
    print(
        f"\nslip %, CI at {100 * level:.2f} % and at 95 %:\n" + (100 * t[cols]).round(3).to_string()
    )
    # the catalogue's order (dirt road < unploughed < gravel < ploughed), by estimated mean
    assert list(t.index) == list(simruns.TERRAINS)
    assert sorted(t.index, key=lambda c: t.loc[c, "catalogue"]) == list(simruns.TERRAINS)
    assert (t["n_runs"] == simruns.SEEDS_PER_TERRAIN).all() and (t["n_patches"] >= 120).all()
    # every CI contains the true mean slip of its patches (from the simulator's ground truth)
    assert (t["ci_low"] <= t["true_mean"]).all() and (t["true_mean"] <= t["ci_high"]).all()
    assert np.all(t["ci_high"] - t["ci_low"] < 0.005)
    names = {"slip_study.csv", "slip_study.md", "slip_study.png"}
    names |= {"slip_study_differences.csv", "slip_study_runs.csv"}  # issues 14 and 17
    assert {f.name for f in files} == names
    assert "true_mean" in (tmp_path / "study" / "slip_study.md").read_text()


def test_localisation_study_fused_beats_vo(tmp_path_factory, tmp_path):
    demo = simruns.demo(tmp_path_factory)
    dirs = [*demo.training_runs.values(), demo.test.out_dir]
    res, files = write_localisation_study(dirs, tmp_path / "loc")
    t = res.table.pivot(index="run", columns="source", values="ape_m")
    print("\n" + t.round(4).to_string() + "\n" + res.to_markdown())
    with_vo = t.dropna(subset=["vo"])
    assert len(with_vo) >= 3  # VO may fail on the dark, low-texture ploughed ground
    assert (with_vo["fused"] < with_vo["vo"]).all()
    # on average also better than the wheels alone (not on every short straight run: over
    # 6 m of the ploughed run dead reckoning is as good as the GNSS-anchored estimate)
    assert t["fused"].mean() < t["wheel"].mean()
    summary = res.summary()
    assert summary.loc["fused", ("ape_m", "mean")] < summary.loc["vo", ("ape_m", "mean")]
    assert (tmp_path / "loc" / "localisation_study.png").is_file()
