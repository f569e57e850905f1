"""furrow.eval: studies and evaluations over many runs (classifier, slip, localisation), and
``furrow eval trajectory`` (:mod:`furrow.eval.trajectory`).

The trajectory metrics (APE, RPE, KITTI drift, end-point error, NEES) live low, in
:mod:`furrow.metrics.trajectory`, and are re-exported here with
:func:`~furrow.eval.trajectory.evaluate_trajectory_files`; readers and writers of trajectory
files are in :mod:`furrow.io.trajectory`.
"""

from __future__ import annotations

from furrow.eval.trajectory import evaluate_trajectory_files
from furrow.metrics.trajectory import *  # noqa: F403
from furrow.metrics.trajectory import __all__ as _METRICS

__all__ = [*_METRICS, "evaluate_trajectory_files"]
