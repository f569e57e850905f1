"""`furrow vo RUN --out DIR` end to end on a small synthetic KITTI-layout folder: the files'
values (poses against the rendered truth, one quality row per pair, motions with
covariances), the frame option and the error for a run without stereo."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from furrow.cli import main
from furrow.config import FurrowConfig
from furrow.estimation.vo_refine import se3_exp, se3_inverse, se3_log
from furrow.estimation.vo_synthetic import synthetic_sequence
from furrow.io.trajectory import read_tum
from furrow.jobs.vo import MOTION_COLUMNS, QUALITY_COLUMNS, vo_from_run


@pytest.fixture(scope="module")
def kitti_dir(tmp_path_factory) -> tuple[Path, np.ndarray]:
    T = [np.eye(4)]
    for _ in range(9):
        T.append(T[-1] @ se3_exp(np.r_[0.0, 0.01, 0.0, 0.0, 0.0, 0.25]))
    T = np.array(T)
    f, b, w, h = 260.0, 0.12, 320, 240
    seq = synthetic_sequence(T, size=(w, h), f_px=f, baseline_m=b, seed=9)
    d = tmp_path_factory.mktemp("kitti_synth")
    (d / "image_l").mkdir()
    (d / "image_r").mkdir()
    for i in range(len(T)):
        left, right = seq.pair(i)
        cv2.imwrite(str(d / "image_l" / f"{i:06d}.png"), left)
        cv2.imwrite(str(d / "image_r" / f"{i:06d}.png"), right)
    c = seq.calibration
    P0 = [f, 0, c.cx, 0, 0, f, c.cy, 0, 0, 0, 1, 0]
    P1 = [f, 0, c.cx, -f * b, 0, f, c.cy, 0, 0, 0, 1, 0]
    (d / "calib.txt").write_text(
        "\n".join(" ".join(f"{x:.12e}" for x in P) for P in (P0, P1)) + "\n"
    )
    np.savetxt(d / "poses.txt", T[:, :3, :].reshape(len(T), 12), fmt="%.9e")
    return d, T


def test_furrow_vo_writes_trajectory_quality_and_motions(kitti_dir, tmp_path, monkeypatch):
    src, T = kitti_dir
    out = tmp_path / "vo"
    monkeypatch.setattr(sys, "argv", ["furrow", "-q", "vo", str(src), "--out", str(out)])
    main()
    for name in ("vo_tum.txt", "vo_quality.csv", "vo_motions.csv", "config.yaml"):
        assert (out / name).is_file()
    traj = read_tum(out / "vo_tum.txt")
    assert len(traj) == len(T)  # 0.25 m steps: every pair is a keyframe
    assert np.allclose(traj.position_xyz_m, T[:, :3, 3], atol=0.02)  # camera frame (KITTI)
    with open(out / "vo_quality.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == QUALITY_COLUMNS and len(rows) == len(T)
    assert all(r["failed"] == "0" and int(r["inliers"]) > 50 for r in rows)
    with open(out / "vo_motions.csv") as fh:
        motions = list(csv.DictReader(fh))
    assert tuple(motions[0]) == MOTION_COLUMNS and len(motions) == len(T) - 1
    for i, m in enumerate(motions):
        step = se3_inverse(T[i]) @ T[i + 1]
        xyz = np.array([float(m[k]) for k in ("x", "y", "z")])
        assert np.allclose(xyz, step[:3, 3], atol=0.01)
        assert float(m["c55"]) > 0 and float(m["c00"]) > 0  # variances of rot x and trans z


def test_vo_body_frame_uses_t_body_cam(kitti_dir, tmp_path):
    src, T = kitti_dir
    cfg = FurrowConfig()
    res = vo_from_run(src, tmp_path / "b", cfg, frame="body")
    assert res.frame == "body"
    traj = read_tum(res.tum)
    T_bc = cfg.sensors.T_body_cam()
    want = T_bc @ T @ se3_inverse(T_bc)  # body poses, world = body at the first keyframe
    got = traj.T_world_body
    err = [se3_log(se3_inverse(a) @ b) for a, b in zip(want, got, strict=True)]
    assert np.abs(np.array(err)[:, 3:]).max() < 0.02
    # relative motions in the body frame: forward (body x) travel of ~0.25 m per step
    m = res.result.motions[0]
    T_b, C_b = m.in_body(T_bc)
    assert abs(T_b[0, 3] - 0.25 * np.cos(np.radians(20.0))) < 0.02
    assert np.all(np.linalg.eigvalsh(C_b) > 0)


def test_vo_on_a_run_without_stereo_fails_with_one_line(tmp_path, monkeypatch, capsys):
    csv_dir = tmp_path / "proprio"
    csv_dir.mkdir()
    (csv_dir / "imu_1.csv").write_text(
        "time,wx,wy,wz,ax,ay,az\n" + "".join(f"{i * 0.02},0,0,0,0,0,9.8\n" for i in range(20))
    )
    (csv_dir / "pro_1.csv").write_text(
        "time,velL,velR,curL,curR\n" + "".join(f"{i * 0.066},0.5,0.5,1,1\n" for i in range(10))
    )
    monkeypatch.setattr(sys, "argv", ["furrow", "vo", str(csv_dir), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit) as ex:
        main()
    assert ex.value.code == 1
    err = capsys.readouterr().err
    assert "furrow: error:" in err and "stereo" in err
