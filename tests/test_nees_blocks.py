"""metrics.json's NEES per block (furrow.graph.api.nees_blocks) on hand-made cases whose NEES
is known: errors of exactly one sigma along each principal axis give the block's dof."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from furrow.graph.api import nees_blocks, roll_pitch_jacobian
from furrow.graph.lie import exp_so3, rpy_from_matrix
from furrow.graph.result import SmoothedRun
from furrow.streams import GnssData, GroundTruth, Run

N = 4
T_NS = np.arange(N, dtype=np.int64) * 100_000_000


def _rot(rpy):
    return Rotation.from_euler("ZYX", [rpy[2], rpy[1], rpy[0]]).as_matrix()


def _smoothed(T, cov):
    z = np.zeros(N)
    return SmoothedRun(
        t_ns=T_NS, T_world_body=T, speed_m_s=z, slip=z, slip_std=z + 0.01,
        gyro_bias_rad_s=np.zeros((N, 3)), pose_cov_6x6=cov, wheel_travel_m=z,
        travel_reduction=0.0, travel_reduction_std=None,
    )  # fmt: skip


def _run(T_true, gnss=True):
    q = Rotation.from_matrix(T_true[:, :3, :3]).as_quat()[:, [3, 0, 1, 2]]
    gt = GroundTruth(t_ns=T_NS, position_xyz_m=T_true[:, :3, 3], quat_wxyz=q)
    fixes = None
    if gnss:
        fixes = GnssData(T_NS, T_true[:, :3, 3], np.tile(np.eye(3), (N, 1, 1)), (40.0, 18.0, 0.0))
    return Run(name="hand-made", gnss=fixes, ground_truth=gt)


def test_roll_pitch_jacobian_against_numerical_differentiation():
    rpy = np.array([[0.3, -0.4, 1.2], [-0.1, 0.6, -2.5], [0.0, 0.0, 0.7]])
    J = roll_pitch_jacobian(rpy)
    h = 1e-6
    for k in range(len(rpy)):
        R = _rot(rpy[k])
        for i in range(3):
            d = np.zeros(3)
            d[i] = h
            num = (rpy_from_matrix(R @ exp_so3(d))[:2] - rpy_from_matrix(R @ exp_so3(-d))[:2]) / (
                2 * h
            )
            assert np.allclose(J[k, :, i], num, atol=1e-6), (k, i)


def test_position_blocks_give_their_dof_for_one_sigma_errors():
    yaw = np.radians([0.0, 30.0, 90.0, 200.0])
    T_true = np.tile(np.eye(4), (N, 1, 1))
    T_est = np.tile(np.eye(4), (N, 1, 1))
    cov = np.tile(np.eye(6) * 1e-4, (N, 1, 1))
    sig_body = np.array([0.1, 0.2, 0.3])
    for k in range(N):
        R = _rot([0.0, 0.0, yaw[k]])
        T_true[k, :3, :3] = T_est[k, :3, :3] = R
        T_true[k, :3, 3] = [k, 2.0 * k, 0.1]
        # one sigma along each body axis; GTSAM's covariance is in the body tangent
        T_est[k, :3, 3] = T_true[k, :3, 3] + R @ sig_body
        cov[k, 3:, 3:] = np.diag(sig_body**2)
    out = nees_blocks(_smoothed(T_est, cov), _run(T_true))
    assert out["nees_position_dof"] == 3 and out["nees_position_mean"] == pytest.approx(3.0)
    assert out["nees_position_h_dof"] == 2 and out["nees_position_h_mean"] == pytest.approx(2.0)
    assert out["nees_roll_pitch_mean"] == pytest.approx(0.0, abs=1e-12)  # attitude exact


def test_roll_pitch_block_and_the_mean_attitude_error():
    T_true = np.tile(np.eye(4), (N, 1, 1))
    T_est = np.tile(np.eye(4), (N, 1, 1))
    cov = np.tile(np.eye(6), (N, 1, 1))
    for k in range(N):
        T_true[k, :3, :3] = _rot([0.01, -0.02, 0.5 * k])  # the truth rolled and pitched
        T_est[k, :3, :3] = _rot([0.0, 0.0, 0.5 * k])  # the estimate level
        cov[k, :3, :3] = np.diag([0.01**2, 0.02**2, 1.0])
    out = nees_blocks(_smoothed(T_est, cov), _run(T_true, gnss=False))
    assert "nees_position_mean" not in out  # no GNSS: the frames differ by an unobserved pose
    assert out["nees_roll_pitch_dof"] == 2
    assert out["nees_roll_pitch_mean"] == pytest.approx(2.0, rel=1e-3)
    assert out["roll_error_mean_deg"] == pytest.approx(-np.degrees(0.01), rel=1e-3)
    assert out["pitch_error_mean_deg"] == pytest.approx(np.degrees(0.02), rel=1e-3)


def test_no_truth_or_no_covariance_gives_nothing():
    T = np.tile(np.eye(4), (N, 1, 1))
    fixes = GnssData(T_NS, T[:, :3, 3], np.tile(np.eye(3), (N, 1, 1)), (40.0, 18.0, 0.0))
    assert nees_blocks(_smoothed(T, np.tile(np.eye(6), (N, 1, 1))), Run("x", gnss=fixes)) == {}
    assert nees_blocks(_smoothed(T, None), _run(T)) == {}
