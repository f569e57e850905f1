"""``furrow vo RUN --out DIR``: stereo VO of one log (:mod:`furrow.estimation.vo`, which does
no file I/O) and its files, the VO trajectory, per-pair quality and the motions
(``furrow run`` writes the same ``vo_quality.csv``):

- ``vo_tum.txt``: keyframe poses (TUM: t x y z qx qy qz qw), of the left camera (world = first
  keyframe's camera frame) or of the body (world = body frame at the first keyframe).
- ``vo_quality.csv``: one row per stereo pair (:data:`QUALITY_COLUMNS`).
- ``vo_motions.csv``: one row per relative motion: times, ``x y z qx qy qz qw`` of
  ``T_from_to`` in the same frame as the TUM file, and the 21 upper-triangle entries of the
  6x6 covariance (GTSAM Pose3 tangent ``[rot, trans]``, row-major ``c00 c01 .. c55``).
- ``config.yaml``: the resolved configuration.
"""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from furrow.config import FurrowConfig, dump_config
from furrow.errors import ConfigError, DataError, WriterError
from furrow.estimation.vo import VOResult, run_vo, vo_settings
from furrow.io.atomic import atomic_write_text
from furrow.io.trajectory import Trajectory, write_tum

__all__ = [
    "MOTION_COLUMNS",
    "QUALITY_COLUMNS",
    "VOOutputs",
    "motions_csv",
    "quality_csv",
    "vo_from_run",
    "write_vo_outputs",
]

log = logging.getLogger(__name__)

QUALITY_COLUMNS = (
    "index",
    "t_ns",
    "keyframe",
    "failed",
    "reason",
    "tracked",
    "pnp_inliers",
    "stereo",
    "inliers",
    "mean_reproj_px",
    "motion_m",
    "segment",
)
_IU = np.triu_indices(6)
MOTION_COLUMNS = (
    "t_from_ns",
    "t_to_ns",
    "x",
    "y",
    "z",
    "qx",
    "qy",
    "qz",
    "qw",
    "inliers",
    "sigma_px",
    *(f"c{i}{j}" for i, j in zip(*_IU, strict=True)),
)

Frame = Literal["auto", "camera", "body"]


@dataclass(frozen=True)
class VOOutputs:
    """What ``furrow vo`` produced: the result, the frame of the files and their paths."""

    result: VOResult
    frame: str
    tum: Path
    quality: Path
    motions: Path
    config: Path


def quality_csv(result: VOResult) -> str:
    """The ``vo_quality.csv`` text: one row per stereo pair, columns :data:`QUALITY_COLUMNS`."""
    buf = io.StringIO()
    buf.write(",".join(QUALITY_COLUMNS) + "\n")
    for q in result.quality:
        reason = q.reason.replace(",", ";")
        buf.write(
            f"{q.index},{q.t_ns},{int(q.keyframe)},{int(q.failed)},{reason},{q.tracked},"
            f"{q.pnp_inliers},{q.stereo},{q.inliers},{q.mean_reproj_px:.4f},"
            f"{q.motion_m:.6f},{q.segment}\n"
        )
    return buf.getvalue()


def motions_csv(result: VOResult, T_body_cam: np.ndarray | None = None) -> str:  # noqa: N803
    """The ``vo_motions.csv`` text (columns :data:`MOTION_COLUMNS`); camera-frame motions, or
    body-frame ones through ``T_body_cam``."""
    buf = io.StringIO()
    buf.write(",".join(MOTION_COLUMNS) + "\n")
    for m in result.motions:
        T, C = (m.T_from_to, m.cov_6x6) if T_body_cam is None else m.in_body(T_body_cam)
        q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w
        nums = [*T[:3, 3], *q]
        cov = C[_IU]
        buf.write(
            f"{m.t_from_ns},{m.t_to_ns},"
            + ",".join(f"{x:.9g}" for x in nums)
            + f",{m.inliers},{m.sigma_px:.4f},"
            + ",".join(f"{x:.6e}" for x in cov)
            + "\n"
        )
    return buf.getvalue()


def write_vo_outputs(
    result: VOResult,
    out_dir: str | Path,
    config: FurrowConfig,
    frame: Literal["camera", "body"] = "camera",
) -> VOOutputs:
    """Write ``vo_tum.txt``, ``vo_quality.csv``, ``vo_motions.csv`` and ``config.yaml``.

    ``frame="body"`` writes body poses and motions through ``config.sensors.T_body_cam()``.

    Raises:
        WriterError: the folder cannot be created or written.
        DataError: the result has no keyframe (nothing to write as a trajectory).
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise WriterError(f"{out}: cannot create the output folder ({err.strerror})") from None
    if len(result) == 0:
        raise DataError(
            "VO found no keyframe: every stereo pair failed (see the log); check the images "
            "and the calibration"
        )
    T_bc = config.sensors.T_body_cam() if frame == "body" else None
    T = result.T_world_cam if T_bc is None else result.T_world_body(T_bc)
    tum = out / "vo_tum.txt"
    write_tum(tum, Trajectory.from_matrices(result.t_ns, T))
    quality = atomic_write_text(out / "vo_quality.csv", quality_csv(result))
    motions = atomic_write_text(out / "vo_motions.csv", motions_csv(result, T_bc))
    cfg = atomic_write_text(out / "config.yaml", dump_config(config))
    return VOOutputs(result, frame, tum, quality, motions, cfg)


def vo_from_run(
    run_path: str | Path,
    out_dir: str | Path,
    config: FurrowConfig | None = None,
    frame: Frame = "auto",
) -> VOOutputs:
    """Read a run, run stereo VO on it and write the VO files into ``out_dir``.

    ``frame="auto"`` writes camera poses when the run's ground truth is of the left camera
    (KITTI) and body poses otherwise, so that ``furrow eval trajectory`` compares like with like.

    Raises:
        DataError: the run has no stereo stream, or VO found no keyframe.
        ConfigError: unknown ``frame``.
        ReaderError, WriterError: from reading the run or writing the files.
    """
    from furrow.io import read_run

    cfg = config or FurrowConfig()
    if frame not in ("auto", "camera", "body"):
        raise ConfigError(f"--frame {frame}: use auto, camera or body")
    run = read_run(run_path, cfg)
    if run.stereo is None:
        raise DataError(
            f"{run_path}: the run has no stereo images; VO needs left and right image topics "
            "(set sensors.topics.left_image / right_image)"
        )
    if frame == "auto":
        gt_frame = run.metadata.get("ground_truth_frame", "")
        frame = "camera" if gt_frame == "left_camera_optical" else "body"
    result = run_vo(run.stereo, vo_settings(run.stereo, cfg))
    return write_vo_outputs(result, out_dir, cfg, frame)
