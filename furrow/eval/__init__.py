"""furrow.eval: studies and evaluations over many runs (classifier, slip, localisation).

The trajectory metrics (APE, RPE, KITTI drift, end-point error, NEES) live low, in
:mod:`furrow.metrics.trajectory`, and are re-exported here; readers and writers of trajectory
files are in :mod:`furrow.io.trajectory`.
"""

from __future__ import annotations

from furrow.metrics.trajectory import (
    ALIGNMENTS,
    KITTI_SEGMENT_LENGTHS_M,
    Alignment,
    ApeResult,
    ComparisonResult,
    DriftResult,
    EndPointResult,
    ErrorStats,
    NeesResult,
    RpeResult,
    TrajectoryEvaluation,
    align_trajectory,
    ape,
    associate,
    choose_segment_lengths,
    compare_trajectories,
    end_point_error,
    evaluate_trajectory,
    evaluate_trajectory_files,
    format_table,
    kitti_drift,
    match_timestamps,
    relative_pose_nees,
    rpe,
    se3_exp,
    se3_log,
    umeyama,
)

__all__ = [
    "ALIGNMENTS",
    "KITTI_SEGMENT_LENGTHS_M",
    "Alignment",
    "ApeResult",
    "ComparisonResult",
    "DriftResult",
    "EndPointResult",
    "ErrorStats",
    "NeesResult",
    "RpeResult",
    "TrajectoryEvaluation",
    "align_trajectory",
    "ape",
    "associate",
    "choose_segment_lengths",
    "compare_trajectories",
    "end_point_error",
    "evaluate_trajectory",
    "evaluate_trajectory_files",
    "format_table",
    "kitti_drift",
    "match_timestamps",
    "relative_pose_nees",
    "rpe",
    "se3_exp",
    "se3_log",
    "umeyama",
]
