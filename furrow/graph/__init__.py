"""furrow.graph: the GTSAM factor graph of a run, with wheel slip as a latent variable.

Per keyframe k: the pose X_k (Pose3 T_world_body) and Z_k = [S_k, gyro bias]. Factors: VO
relative poses (robust), wheel-slip odometry (forward travel (1 - S_k) * integral of omega r,
non-holonomic, gyro rotation), IMU roll/pitch, GNSS with lever arm, slip and bias random walks,
priors. Batch or fixed-lag smoothing returns a :class:`SmoothedRun`.

Typical use::

    from furrow.graph import smooth_run
    result = smooth_run(run, config, vo=relative_motions)   # SmoothedRun
    result.write(out_dir)                                   # trajectory_tum.txt, states.csv, ...
"""

from __future__ import annotations

from furrow.graph.api import smooth_run
from furrow.graph.builder import GraphProblem, build_problem, select_keyframes
from furrow.graph.inputs import RelativeMotions
from furrow.graph.result import STATES_COLUMNS, SmoothedRun, read_states_csv
from furrow.graph.smoothers import SolveStats, batch_smooth, fixed_lag_smooth, smooth

__all__ = [
    "STATES_COLUMNS",
    "GraphProblem",
    "RelativeMotions",
    "SmoothedRun",
    "SolveStats",
    "batch_smooth",
    "build_problem",
    "fixed_lag_smooth",
    "read_states_csv",
    "select_keyframes",
    "smooth",
    "smooth_run",
]
