"""furrow.graph.simeval's yardsticks: the hindsight smoothing of the naive per-patch slip and
the merging of lost VO steps into gaps."""

from __future__ import annotations

import numpy as np
import pytest

from furrow.errors import DataError
from furrow.graph.inputs import RelativeMotions
from furrow.graph.simeval import hindsight_smoothed_naive, lost_spans, path_length_errors


def test_hindsight_smoothing_pools_white_noise_on_a_steady_slip():
    rng = np.random.default_rng(0)
    truth = np.full(300, 0.003)
    naive = truth + rng.normal(0, 0.002, truth.size)
    h = hindsight_smoothed_naive(truth, naive)
    assert h["ratio"] < 0.15  # a constant is pooled over the whole run
    assert h["lambda"] > 100


def test_hindsight_smoothing_cannot_pool_a_slip_that_varies_like_the_noise():
    rng = np.random.default_rng(1)
    truth = 0.003 + rng.normal(0, 0.002, 300)  # independent from patch to patch
    naive = truth + rng.normal(0, 0.002, truth.size)
    h = hindsight_smoothed_naive(truth, naive)
    assert 0.6 < h["ratio"] <= 1.0  # the Wiener bound for equal variances is 0.71


def test_hindsight_smoothing_leaves_a_common_error_unless_told_in_hindsight():
    truth = 0.003 + 0.001 * np.sin(np.arange(200) / 10.0)
    naive = truth + 0.0015  # a VO scale error moves every patch the same way
    assert hindsight_smoothed_naive(truth, naive)["ratio"] == pytest.approx(1.0, abs=1e-6)
    assert hindsight_smoothed_naive(truth, naive, debias=True)["ratio"] < 1e-6


def test_hindsight_smoothing_skips_nan_patches_and_needs_three():
    truth = np.array([0.1, np.nan, 0.2, 0.3, 0.4])
    naive = np.array([0.1, 0.5, np.nan, 0.3, np.nan])
    with pytest.raises(DataError, match="at least 3 patches"):
        hindsight_smoothed_naive(truth, naive)


def test_lost_spans_merge_consecutive_steps():
    t0 = np.array([0, 10, 20, 30, 40, 50], np.int64)
    t1 = t0 + 10
    T = np.tile(np.eye(4), (6, 1, 1))
    vo = RelativeMotions(t0, t1, T, np.tile(np.eye(6), (6, 1, 1)), np.ones(6, bool))
    lost = np.array([False, True, True, False, True, False])
    assert lost_spans(vo, lost) == [(10, 30), (40, 50)]
    assert lost_spans(vo, np.zeros(6, bool)) == []


def test_path_length_errors_read_a_scaled_vo_as_its_scale():
    from types import SimpleNamespace

    from furrow.streams import GroundTruth

    t = np.arange(0, 101, dtype=np.int64) * 100_000_000  # 10 s at 10 Hz, 0.5 m/s straight
    x = 0.05 * np.arange(101)
    gt = GroundTruth(
        t_ns=t,
        position_xyz_m=np.column_stack([x, np.zeros(101), np.zeros(101)]),
        quat_wxyz=np.tile([1.0, 0, 0, 0], (101, 1)),
        slip=np.full(101, 0.01),
        extra={"speed": np.full(101, 0.5), "distance": x},
    )
    T = np.tile(np.eye(4), (101, 1, 1))
    T[:, 0, 3] = x
    T_vo = T.copy()
    T_vo[:, 0, 3] *= 0.993  # a VO 0.7 % short
    res = SimpleNamespace(t_ns=t, T_world_body=T, vo_only=T_vo)
    run = SimpleNamespace(name="line", ground_truth=gt)
    e = path_length_errors(res, run)
    assert e["fused"] == pytest.approx(0.0, abs=1e-12)
    assert e["vo"] == pytest.approx(-0.007, abs=1e-9)
