"""KITTI odometry layout: ``image_l``/``image_r`` (or ``image_0``/``image_1``, colour
``image_2``/``image_3``), ``calib.txt`` (3x4 projection matrices), optional ``poses.txt``
(3x4 left camera to world per frame) and ``times.txt`` (s)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from furrow.config import FurrowConfig
from furrow.errors import ReaderError
from furrow.streams import GroundTruth, Run, StereoCalibration, StereoSequence

__all__ = ["KittiReader", "read_kitti_calib", "read_kitti_poses"]

_IMAGE_DIRS = (("image_l", "image_r"), ("image_0", "image_1"), ("image_2", "image_3"))
KITTI_RATE_HZ = 10.0


def read_kitti_calib(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The left and right 3x4 projection matrices of a KITTI ``calib.txt``.

    Lines may be labelled (``P0: ...``) or not; the first two matrices are left and right.
    """
    mats = []
    for line in path.read_text().splitlines():
        parts = line.split(":", 1)[-1].split()
        if len(parts) == 12:
            try:
                mats.append(np.array([float(x) for x in parts]).reshape(3, 4))
            except ValueError:
                continue
    if len(mats) < 2:
        raise ReaderError(f"{path}: needs two 3x4 projection matrices (12 numbers per line)")
    return mats[0], mats[1]


def read_kitti_poses(path: Path) -> np.ndarray:
    """(N, 4, 4) poses from a KITTI poses file (12 numbers per line, row-major 3x4)."""
    try:
        rows = np.loadtxt(path, ndmin=2)
    except ValueError as err:
        raise ReaderError(f"{path}: not a KITTI pose file ({err})") from None
    if rows.shape[1] != 12:
        raise ReaderError(
            f"{path}: KITTI pose files have 12 numbers per row, found {rows.shape[1]}"
        )
    T = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    return T


class KittiReader:
    """Reads one KITTI-style stereo sequence folder into a Run with a StereoSequence."""

    name = "kitti"

    def can_read(self, path: Path) -> bool:
        return path.is_dir() and (path / "calib.txt").is_file()

    def read(self, path: Path, config: FurrowConfig) -> list[Run]:
        calib_file = path / "calib.txt"
        if not calib_file.is_file():
            raise ReaderError(f"{path}: no calib.txt; a KITTI folder needs one")
        P_l, P_r = read_kitti_calib(calib_file)
        fx, fy, cx, cy = P_l[0, 0], P_l[1, 1], P_l[0, 2], P_l[1, 2]
        baseline = (P_l[0, 3] - P_r[0, 3]) / fx
        for left_dir, right_dir in _IMAGE_DIRS:
            if (path / left_dir).is_dir() and (path / right_dir).is_dir():
                break
        else:
            raise ReaderError(f"{path}: no image_l/image_r (or image_0/image_1) folders")
        lefts = sorted((path / left_dir).glob("*.png"))
        rights = sorted((path / right_dir).glob("*.png"))
        if not lefts:
            raise ReaderError(f"{path / left_dir}: no PNG images")
        if [p.name for p in lefts] != [p.name for p in rights]:
            raise ReaderError(f"{path}: {left_dir} and {right_dir} hold different file names")
        first = cv2.imread(str(lefts[0]), cv2.IMREAD_UNCHANGED)
        if first is None:
            raise ReaderError(f"{lefts[0]}: cannot decode image")
        h, w = first.shape[:2]
        calib = StereoCalibration(
            fx=fx, fy=fy, cx=cx, cy=cy, baseline_m=baseline, width=w, height=h
        )

        times_file = path / "times.txt"
        if times_file.is_file():
            t_s = np.loadtxt(times_file, ndmin=1)
        else:
            t_s = np.arange(len(lefts)) / KITTI_RATE_HZ
        if t_s.size != len(lefts):
            raise ReaderError(f"{times_file}: {t_s.size} times for {len(lefts)} image pairs")
        t_ns = np.round(t_s * 1e9).astype(np.int64)

        def load(i: int) -> tuple[np.ndarray, np.ndarray]:
            pair = []
            for f in (lefts[i], rights[i]):
                img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise ReaderError(f"{f}: cannot decode image")
                if img.ndim == 3:
                    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
                pair.append(img)
            return pair[0], pair[1]

        truth = None
        poses_file = path / "poses.txt"
        if poses_file.is_file():
            T = read_kitti_poses(poses_file)
            if len(T) != len(lefts):
                raise ReaderError(f"{poses_file}: {len(T)} poses for {len(lefts)} image pairs")
            from scipy.spatial.transform import Rotation

            q_xyzw = Rotation.from_matrix(T[:, :3, :3]).as_quat()
            truth = GroundTruth(
                t_ns=t_ns, position_xyz_m=T[:, :3, 3], quat_wxyz=q_xyzw[:, [3, 0, 1, 2]]
            )
        return [
            Run(
                name=path.name,
                source=path,
                stereo=StereoSequence(t_ns=t_ns, calibration=calib, load=load),
                ground_truth=truth,
                metadata={"ground_truth_frame": "left_camera_optical", "dataset": "kitti"},
            )
        ]
