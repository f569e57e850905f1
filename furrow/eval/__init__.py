"""furrow.eval: studies and evaluations over many runs (classifier, slip, localisation).

The trajectory metrics (APE, RPE, KITTI drift, end-point error, NEES) live low, in
:mod:`furrow.metrics.trajectory`, and are re-exported here; readers and writers of trajectory
files are in :mod:`furrow.io.trajectory`.
"""

from __future__ import annotations

from furrow.metrics.trajectory import *  # noqa: F403
from furrow.metrics.trajectory import __all__  # noqa: F401
