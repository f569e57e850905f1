"""The demo's TUM files in evo (the reference implementation, a dev dependency): each loads,
all share the fused trajectory's world frame, and evo's SE(3)-aligned APE of each against
``reference_tum.txt`` is the ATE in metrics.json."""

from __future__ import annotations

import json

import numpy as np
import pytest
import simruns

evo_file = pytest.importorskip("evo.tools.file_interface")
from evo.core import metrics, sync  # noqa: E402

pytestmark = pytest.mark.slow

FILES = {"fused": "trajectory_tum.txt", "vo": "vo_tum.txt", "wheel": "wheel_tum.txt"}


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    return simruns.demo(tmp_path_factory).test.out_dir


def test_trajectories_start_together(out_dir):
    first = {
        k: evo_file.read_tum_trajectory_file(out_dir / f).positions_xyz[0] for k, f in FILES.items()
    }
    for name in ("vo", "wheel"):
        assert np.linalg.norm(first[name] - first["fused"]) < 0.01, name


def test_evo_ape_equals_metrics_json(out_dir):
    truth = json.loads((out_dir / "metrics.json").read_text())["truth"]
    ref_all = evo_file.read_tum_trajectory_file(out_dir / "reference_tum.txt")
    for name, file in FILES.items():
        est = evo_file.read_tum_trajectory_file(out_dir / file)
        ref, est = sync.associate_trajectories(ref_all, est, max_diff=1e-4)
        assert ref.num_poses == ref_all.num_poses  # every reference pose has its keyframe
        est.align(ref, correct_scale=False)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        rmse = ape.get_statistic(metrics.StatisticsType.rmse)
        assert rmse == pytest.approx(truth[f"ate_{name}_m"], abs=1e-6), name
