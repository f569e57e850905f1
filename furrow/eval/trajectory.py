"""``furrow eval trajectory EST --ref REF``: APE, RPE, KITTI drift and end-point error of a
trajectory file against a reference file (TUM or KITTI), the figures optionally as JSON.

The metrics are pure functions in :mod:`furrow.metrics.trajectory`; this module reads the
files (:mod:`furrow.io.trajectory`) and writes the JSON.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from furrow.metrics.trajectory import ALIGNMENTS, TrajectoryEvaluation, evaluate_trajectory

__all__ = ["ALIGNMENTS", "evaluate_trajectory_files"]


def evaluate_trajectory_files(
    est_path: str | Path,
    ref_path: str | Path,
    *,
    out_json: str | Path | None = None,
    kitti_rate_hz: float | None = 10.0,
    est_times_path: str | Path | None = None,
    ref_times_path: str | Path | None = None,
    **kwargs: Any,
) -> TrajectoryEvaluation:
    """Read two trajectory files (TUM or KITTI, see :func:`furrow.io.trajectory.read_trajectory`),
    run :func:`~furrow.metrics.trajectory.evaluate_trajectory` (``kwargs`` passed on) and,
    when ``out_json`` is given, write the result's ``as_dict()`` there.

    KITTI files without a times file are timed at ``kitti_rate_hz`` (10 Hz, the rate the KITTI
    reader assumes, so a VO estimate of a KITTI folder matches its ``poses.txt``).
    """
    from furrow.io.trajectory import read_trajectory, write_json

    est = read_trajectory(est_path, times_path=est_times_path, kitti_rate_hz=kitti_rate_hz)
    ref = read_trajectory(ref_path, times_path=ref_times_path, kitti_rate_hz=kitti_rate_hz)
    result = evaluate_trajectory(est, ref, **kwargs)
    if out_json is not None:
        data = result.as_dict()
        data["est_path"], data["ref_path"] = str(est_path), str(ref_path)
        write_json(out_json, data)
    return result
