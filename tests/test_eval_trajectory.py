"""Trajectory metrics: APE/RPE/association against evo (GPL, tests only), KITTI drift against an
independent devkit loop and hand-made cases, NEES against its chi-square expectation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from furrow.errors import DataError
from furrow.io.kitti import read_kitti_poses
from furrow.io.trajectory import Trajectory
from furrow.metrics.trajectory import (
    KITTI_SEGMENT_LENGTHS_M,
    align_trajectory,
    ape,
    associate,
    choose_segment_lengths,
    compare_trajectories,
    end_point_error,
    evaluate_trajectory,
    kitti_drift,
    relative_pose_nees,
    rpe,
    se3_exp,
    se3_log,
    umeyama,
)

evo_traj = pytest.importorskip("evo.core.trajectory")
from evo.core import metrics, sync  # noqa: E402
from evo.core.units import Unit  # noqa: E402

# ---------------------------------------------------------------------------------------
# fixtures


def _to_evo(traj: Trajectory):
    return evo_traj.PoseTrajectory3D(
        positions_xyz=np.array(traj.position_xyz_m),
        orientations_quat_wxyz=np.array(traj.quat_wxyz),
        timestamps=np.array(traj.t_s),
    )


def _curvy_reference(n: int = 400, dt_s: float = 0.1) -> Trajectory:
    """A 3-D path with turns and some climbing: yaw follows the heading."""
    t = np.arange(n) * dt_s
    yaw = 0.6 * np.sin(0.05 * t) + 0.02 * t
    speed = 1.5 + 0.5 * np.sin(0.1 * t)
    v = np.stack([speed * np.cos(yaw), speed * np.sin(yaw), 0.1 * np.sin(0.2 * t)], axis=1)
    p = np.cumsum(v * dt_s, axis=0)
    rot = Rotation.from_euler("zyx", np.stack([yaw, 0.05 * np.sin(0.3 * t), 0.03 * t / t[-1]], 1))
    return Trajectory(np.round(t * 1e9).astype(np.int64), p, rot.as_quat(scalar_first=True))


def _perturb(
    ref: Trajectory, seed: int, sigma_m=0.05, sigma_rad=0.01, scale=1.0, drift=True
) -> Trajectory:
    """Noisy estimate: random-walk drift + white noise, a scale error, then an arbitrary
    rigid transform (so alignment matters)."""
    rng = np.random.default_rng(seed)
    n = len(ref)
    p = ref.position_xyz_m * scale
    if drift:
        p = p + np.cumsum(rng.normal(0, sigma_m / 5, (n, 3)), axis=0)
    p = p + rng.normal(0, sigma_m, (n, 3))
    rot = Rotation.from_rotvec(rng.normal(0, sigma_rad, (n, 3))) * ref.rotation
    G = Rotation.from_euler("zyx", [0.7, -0.1, 0.2])
    return Trajectory(ref.t_ns, G.apply(p) + [3.0, -2.0, 1.0], (G * rot).as_quat(scalar_first=True))


@pytest.fixture(scope="module")
def synthetic() -> tuple[Trajectory, Trajectory]:
    ref = _curvy_reference()
    return _perturb(ref, seed=1, scale=1.02), ref


@pytest.fixture(scope="module")
def kitti(data_root) -> tuple[Trajectory, Trajectory]:
    T = read_kitti_poses(data_root / "kitti_stereo_seq1" / "poses.txt")
    ref = Trajectory.from_matrices(np.arange(len(T), dtype=np.int64) * 100_000_000, T)
    return _perturb(ref, seed=2, sigma_m=0.03, sigma_rad=0.003, scale=0.97), ref


def _evo_ape(est, ref, align, relation):
    e, r = _to_evo(est), _to_evo(ref)
    if align in ("se3", "sim3"):
        e.align(r, correct_scale=align == "sim3")
    elif align == "origin":
        e.align_origin(r)
    m = metrics.APE(relation)
    m.process_data((r, e))
    return m.get_all_statistics()


def _evo_rpe(est, ref, delta, unit, all_pairs, relation):
    # furrow measures the path of the reference (as KITTI does); evo's default is the estimate
    m = metrics.RPE(
        relation, delta=delta, delta_unit=unit, all_pairs=all_pairs, pairs_from_reference=True
    )
    m.process_data((_to_evo(ref), _to_evo(est)))
    return m.get_all_statistics()


def _check_stats(ours, theirs, rtol=1e-9, atol=1e-12):
    for k in ("rmse", "mean", "median", "std", "min", "max"):
        assert getattr(ours, k) == pytest.approx(theirs[k], rel=rtol, abs=atol), k


# ---------------------------------------------------------------------------------------
# APE, RPE, association vs evo


@pytest.mark.parametrize("align", ["se3", "sim3", "origin", "none"])
def test_ape_matches_evo_on_synthetic(synthetic, align):
    est, ref = synthetic
    res = ape(est, ref, align=align)
    _check_stats(
        res.translation_m, _evo_ape(est, ref, align, metrics.PoseRelation.translation_part)
    )
    _check_stats(
        res.rotation_deg, _evo_ape(est, ref, align, metrics.PoseRelation.rotation_angle_deg)
    )


def test_sim3_alignment_recovers_the_scale(synthetic):
    est, ref = synthetic
    _, al = align_trajectory(est, ref, "sim3")
    assert al.scale == pytest.approx(1 / 1.02, rel=2e-3)
    _, al3 = align_trajectory(est, ref, "se3")
    assert al3.scale == 1.0


@pytest.mark.parametrize(
    ("delta", "unit", "all_pairs"),
    [(1, "frames", False), (5, "frames", False), (7, "frames", True), (10.0, "m", False)],
)
def test_rpe_matches_evo_on_synthetic(synthetic, delta, unit, all_pairs):
    est, ref = synthetic
    res = rpe(est, ref, delta=delta, delta_unit=unit, all_pairs=all_pairs)
    evo_unit = Unit.frames if unit == "frames" else Unit.meters
    PR = metrics.PoseRelation
    _check_stats(
        res.translation_m, _evo_rpe(est, ref, delta, evo_unit, all_pairs, PR.translation_part)
    )
    _check_stats(
        res.rotation_deg, _evo_rpe(est, ref, delta, evo_unit, all_pairs, PR.rotation_angle_deg)
    )


def test_association_matches_evo():
    ref = _curvy_reference(300)
    rng = np.random.default_rng(5)
    # estimate at ~7 Hz with jitter, on a window that overlaps the reference only in part
    t_est = np.arange(3.0, 40.0, 1 / 7)
    t_est = t_est + rng.uniform(-0.004, 0.004, t_est.size)
    t_est_ns = np.round(t_est * 1e9).astype(np.int64)
    idx = np.clip(np.round(t_est / 0.1).astype(int), 0, len(ref) - 1)
    est = Trajectory(t_est_ns, ref.position_xyz_m[idx] + 0.01, ref.quat_wxyz[idx])
    e, r = associate(est, ref, max_diff_s=0.01)
    ee, rr = sync.associate_trajectories(_to_evo(est), _to_evo(ref), max_diff=0.01)
    np.testing.assert_array_equal(e.t_ns, np.round(ee.timestamps * 1e9).astype(np.int64))
    np.testing.assert_allclose(r.t_s, rr.timestamps, atol=1e-9)
    assert 0 < len(e) < len(est)


def test_association_without_overlap_says_how_to_fix():
    ref = _curvy_reference(50)
    late = Trajectory(ref.t_ns + 10**12, ref.position_xyz_m, ref.quat_wxyz)
    with pytest.raises(DataError, match="same clock"):
        associate(late, ref)


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_ape_and_rpe_match_evo_on_real_kitti(kitti, align):
    est, ref = kitti
    PR = metrics.PoseRelation
    res = ape(est, ref, align=align)
    _check_stats(res.translation_m, _evo_ape(est, ref, align, PR.translation_part))
    _check_stats(res.rotation_deg, _evo_ape(est, ref, align, PR.rotation_angle_deg))
    # RPE on the aligned estimate, as evo_rpe --align [--correct_scale] does
    aligned, _ = align_trajectory(est, ref, align)
    for delta, unit in ((1, Unit.frames), (10.0, Unit.meters)):
        ours = rpe(est, ref, delta=delta, delta_unit=unit.value, align=align)
        _check_stats(
            ours.translation_m, _evo_rpe(aligned, ref, delta, unit, False, PR.translation_part)
        )
        _check_stats(
            ours.rotation_deg, _evo_rpe(aligned, ref, delta, unit, False, PR.rotation_angle_deg)
        )


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(50, 3))
    R = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    dst = 2.5 * src @ R.T + [1.0, 2.0, 3.0]
    R_, t_, s_ = umeyama(src, dst, with_scale=True)
    np.testing.assert_allclose(R_, R, atol=1e-12)
    np.testing.assert_allclose(t_, [1, 2, 3], atol=1e-12)
    assert s_ == pytest.approx(2.5)
    with pytest.raises(DataError, match="at least 2"):
        umeyama(src[:1], dst[:1])


# ---------------------------------------------------------------------------------------
# KITTI drift


def _devkit_drift(P: np.ndarray, Q: np.ndarray, lengths, step: int):
    """Straightforward transcription of the devkit's calcSequenceErrors loop (P est, Q gt)."""
    dist = [0.0]
    for i in range(1, len(Q)):
        dist.append(dist[-1] + float(np.linalg.norm(Q[i, :3, 3] - Q[i - 1, :3, 3])))
    t_errs, r_errs, used = [], [], set()
    for first in range(0, len(Q), step):
        for L in lengths:
            last = -1
            for i in range(first, len(dist)):
                if dist[i] > dist[first] + L:
                    last = i
                    break
            if last == -1:
                continue
            d_gt = np.linalg.inv(Q[first]) @ Q[last]
            d_res = np.linalg.inv(P[first]) @ P[last]
            err = np.linalg.inv(d_res) @ d_gt
            d = 0.5 * (err[0, 0] + err[1, 1] + err[2, 2] - 1.0)
            r_errs.append(math.acos(max(min(d, 1.0), -1.0)) / L)
            t_errs.append(float(np.linalg.norm(err[:3, 3])) / L)
            used.add(L)
    return 100 * np.mean(t_errs), math.degrees(np.mean(r_errs)), len(t_errs), sorted(used)


@pytest.mark.parametrize("step", [1, 10])
def test_drift_matches_devkit_loop_on_synthetic(synthetic, step):
    est, ref = synthetic
    lengths = (10.0, 20.0, 40.0, 80.0)
    res = kitti_drift(est, ref, lengths, step_frames=step)
    t, r, n, used = _devkit_drift(est.T_world_body, ref.T_world_body, lengths, step)
    assert res.t_err_pct == pytest.approx(t, rel=1e-9)
    assert res.r_err_deg_per_m == pytest.approx(r, rel=1e-6)
    assert res.n_subsequences == n
    assert list(res.segment_lengths_m) == used


def test_drift_matches_devkit_loop_on_real_kitti(kitti):
    est, ref = kitti
    res = kitti_drift(est, ref)  # lengths chosen for a ~60 m log
    assert res.segment_lengths_m == (10.0, 20.0, 30.0, 40.0, 50.0)
    t, r, n, _ = _devkit_drift(est.T_world_body, ref.T_world_body, res.segment_lengths_m, 1)
    assert res.t_err_pct == pytest.approx(t, rel=1e-9)
    assert res.r_err_deg_per_m == pytest.approx(r, rel=1e-6)
    assert res.n_subsequences == n
    print(
        f"KITTI seq1 perturbed (scale 0.97): drift {res.t_err_pct:.3f} %, "
        f"{res.r_err_deg_per_m:.5f} deg/m over {res.segment_lengths_m} m"
    )


def _straight_line(length_m=100.0, step_m=0.01, speed_m_s=1.0):
    n = int(round(length_m / step_m)) + 1
    x = np.arange(n) * step_m
    t_ns = np.round(x / speed_m_s * 1e9).astype(np.int64)
    p = np.stack([x, np.zeros(n), np.zeros(n)], axis=1)
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    return Trajectory(t_ns, p, q)


def test_drift_of_a_one_percent_scale_error_is_one_percent():
    ref = _straight_line()
    est = Trajectory(ref.t_ns, ref.position_xyz_m * 1.01, ref.quat_wxyz)
    res = kitti_drift(est, ref, [10, 20, 50])
    assert res.t_err_pct == pytest.approx(1.0, abs=2e-3)
    assert res.r_err_deg_per_m < 1e-9


def test_drift_of_a_constant_yaw_rate_error():
    speed = 2.0
    ref = _straight_line(speed_m_s=speed)
    eps_rad_s = 0.01  # gyro bias: the estimated heading turns at 0.01 rad/s
    est = Trajectory(
        ref.t_ns,
        ref.position_xyz_m,
        Rotation.from_euler("z", eps_rad_s * ref.t_s[:, None]).as_quat(scalar_first=True),
    )
    res = kitti_drift(est, ref, [10, 20, 50])
    expected_deg_per_m = math.degrees(eps_rad_s) / speed
    assert res.r_err_deg_per_m == pytest.approx(expected_deg_per_m, rel=2e-3)


def test_segment_lengths_fit_the_log():
    assert choose_segment_lengths(59.9) == (10.0, 20.0, 30.0, 40.0, 50.0)
    assert choose_segment_lengths(100.0) == tuple(10.0 * k for k in range(1, 9))
    assert choose_segment_lengths(8.0) == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
    assert choose_segment_lengths(3700.0) == KITTI_SEGMENT_LENGTHS_M
    with pytest.raises(DataError, match="too short"):
        choose_segment_lengths(0.001)


def test_drift_reports_the_lengths_used_and_rejects_lengths_that_do_not_fit(kitti):
    est, ref = kitti
    res = kitti_drift(est, ref, [20, 100, 200])
    assert res.segment_lengths_m == (20.0,)
    assert res.requested_m == (20.0, 100.0, 200.0)
    with pytest.raises(DataError, match="give shorter segment lengths"):
        kitti_drift(est, ref, [100, 200])


# ---------------------------------------------------------------------------------------
# end point, evaluation, comparison


def test_end_point_error_uses_the_start_pose(kitti):
    _, ref = kitti
    T = ref.T_world_body
    T[:, :3, 3] *= 1.01
    res = end_point_error(Trajectory.from_matrices(ref.t_ns, T), ref)
    assert res.error_m == pytest.approx(0.01 * np.linalg.norm(ref.position_xyz_m[-1]), rel=1e-9)


def test_evaluate_and_compare(synthetic):
    est, ref = synthetic
    ev = evaluate_trajectory(est, ref, align="se3", rpe_delta=5)
    assert ev.n_matched == len(ref)
    assert ev.drift is not None and ev.drift.segment_lengths_m == choose_segment_lengths(
        ref.path_length_m()
    )
    d = json.loads(json.dumps(ev.as_dict()))
    assert d["ape"]["translation_m"]["rmse"] == pytest.approx(ev.ape.translation_m.rmse)
    assert any("KITTI drift" in k for k, _ in ev.table_rows())

    fused = _perturb(ref, seed=7, sigma_m=0.01, sigma_rad=0.002)
    wheel = _perturb(ref, seed=8, sigma_m=0.2, sigma_rad=0.02, scale=1.05)
    cmp = compare_trajectories({"vo": est, "wheel": wheel, "fused": fused}, ref)
    rmse = {k: v.ape.translation_m.rmse for k, v in cmp.evaluations.items()}
    assert rmse["fused"] < rmse["vo"] < rmse["wheel"]
    text = cmp.format()
    assert "fused" in text and "drift segment lengths" in text
    assert [r[0] for r in cmp.rows()] == ["vo", "wheel", "fused"]
    json.dumps(cmp.as_dict())


def test_mismatched_lengths_and_unknown_alignment(synthetic):
    est, ref = synthetic
    with pytest.raises(DataError, match="associate them first"):
        ape(est.select(slice(0, 10)), ref)
    with pytest.raises(DataError, match="unknown alignment"):
        ape(est, ref, align="sim2")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------
# SE(3) log/exp and NEES


def test_se3_log_exp_match_gtsam():
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(11)
    xi = np.concatenate([rng.normal(0, 1.0, (20, 3)), rng.normal(0, 2.0, (20, 3))], axis=1)
    xi[0, :3] = 1e-9  # near-identity rotation
    T = se3_exp(xi)
    for k in range(len(xi)):
        np.testing.assert_allclose(T[k], gtsam.Pose3.Expmap(xi[k]).matrix(), atol=1e-10)
        np.testing.assert_allclose(
            se3_log(T[k : k + 1])[0], gtsam.Pose3.Logmap(gtsam.Pose3(T[k])), atol=1e-9
        )
    np.testing.assert_allclose(se3_log(T), xi, atol=1e-9)


def test_nees_of_samples_from_the_covariance_averages_six():
    rng = np.random.default_rng(12)
    n = 4000
    T_est = se3_exp(np.concatenate([rng.normal(0, 0.05, (n, 3)), rng.normal(0, 1.0, (n, 3))], 1))
    A = rng.normal(size=(n, 6, 6)) * np.array([0.01, 0.01, 0.01, 0.05, 0.05, 0.05])[:, None]
    cov = A @ np.swapaxes(A, 1, 2) + np.diag([1e-6] * 3 + [1e-4] * 3)
    xi = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 6)))
    T_true = T_est @ se3_exp(xi)
    res = relative_pose_nees(T_est, cov, T_true)
    assert res.mean == pytest.approx(6.0, abs=0.35)
    assert res.fraction_in_95 == pytest.approx(0.95, abs=0.02)
    # a covariance four times too large gives a mean NEES four times too small
    assert relative_pose_nees(T_est, 4 * cov, T_true).mean == pytest.approx(1.5, abs=0.1)


def test_nees_rejects_a_covariance_that_is_not_positive_definite():
    T = se3_exp(np.zeros((2, 6)))
    cov = np.stack([np.eye(6), -np.eye(6)])
    with pytest.raises(DataError, match="covariance 1 is not positive definite"):
        relative_pose_nees(T, cov, T)


# ---------------------------------------------------------------------------------------
# command line


def test_cli_eval_trajectory_prints_and_writes_the_figures(tmp_path, kitti):
    from typer.testing import CliRunner

    from furrow.cli import app
    from furrow.io.trajectory import write_kitti_trajectory, write_tum

    est_10hz, ref_10hz = kitti  # timed at 10 Hz, as the KITTI reader does
    write_tum(tmp_path / "vo_tum.txt", est_10hz)
    write_kitti_trajectory(tmp_path / "poses.txt", ref_10hz)  # KITTI: timed at 10 Hz
    out = tmp_path / "metrics.json"
    args = [
        "eval",
        "trajectory",
        str(tmp_path / "vo_tum.txt"),
        "--ref",
        str(tmp_path / "poses.txt"),
    ]
    res = CliRunner().invoke(
        app, [*args, "--align", "sim3", "--segments", "10,20,30", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    want = evaluate_trajectory(est_10hz, ref_10hz, align="sim3", segment_lengths_m=[10, 20, 30])
    d = json.loads(out.read_text())
    assert d["kitti_drift"]["segment_lengths_m"] == [10.0, 20.0, 30.0]
    assert d["kitti_drift"]["t_err_pct"] == pytest.approx(want.drift.t_err_pct, rel=1e-9)
    assert d["ape"]["translation_m"]["rmse"] == pytest.approx(want.ape.translation_m.rmse, rel=1e-6)
    assert d["ape"]["alignment"]["scale"] == pytest.approx(1 / 0.97, rel=0.01)
    assert f"{want.drift.t_err_pct:.3f}" in res.output
    assert "10, 20, 30" in res.output

    bad = CliRunner().invoke(app, [*args, "--align", "sim2"])
    assert bad.exit_code != 0 and "use one of se3, sim3, origin, none" in str(bad.exception)
