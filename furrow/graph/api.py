"""Entry points: smooth a Run in memory, and the figures of a result against the run's truth.

The job that reads a log and writes a folder (``furrow smooth``) is
:func:`furrow.jobs.smooth.smooth_to_folder`."""

from __future__ import annotations

import logging
import time
from typing import Any, Literal

import numpy as np

from furrow.config import FurrowConfig
from furrow.graph.builder import build_problem
from furrow.graph.inputs import RelativeMotions
from furrow.graph.result import SmoothedRun
from furrow.graph.smoothers import smooth
from furrow.streams import GnssData, Run

__all__ = [
    "evaluate_against_truth",
    "nees_blocks",
    "reference_at_keyframes",
    "smooth_run",
]

log = logging.getLogger(__name__)


def smooth_run(
    run: Run,
    config: FurrowConfig | None = None,
    vo: Any = None,
    gnss: GnssData | None | Literal["run"] = "run",
) -> SmoothedRun:
    """Build the run's factor graph and smooth it (``graph.smoother``: batch or fixed_lag).
    A run without wheel data (no wheels, no wheel_odom) is smoothed from VO alone with a
    motion prior (:mod:`furrow.graph.vo_only`; slip and travel reduction NaN).

    ``vo``: :class:`~furrow.graph.inputs.RelativeMotions`, a VO result
    (:func:`RelativeMotions.from_vo_result`), or None. ``gnss``: ``"run"`` (the run's own
    fixes when ``graph.use_gnss``), None, or a GnssData subset.

    Raises:
        DataError: neither wheel data nor VO, streams that do not overlap.
        EstimationError: too little data to fix the trajectory.
    """
    cfg = config or FurrowConfig()
    rel = None if vo is None else RelativeMotions.from_vo_result(vo)
    t0 = time.perf_counter()
    if run.wheels is None and run.wheel_odom is None:  # stereo only: VO and a motion prior
        from furrow.graph.vo_only import smooth_vo_only

        result = smooth_vo_only(run, cfg, rel)
        result.stats["build_s"] = time.perf_counter() - t0
        return result
    problem = build_problem(run, cfg, rel, gnss)
    t_build = time.perf_counter() - t0
    result = smooth(problem, cfg)
    result.stats["build_s"] = t_build
    return result


def reference_at_keyframes(result: SmoothedRun, run: Run):
    """The ground-truth poses at the keyframe times inside the truth's time span (geodesic
    rotation, linear translation between truth samples), and the boolean (N,) mask of those
    keyframes; (None, None) without ground-truth poses. The ATE figures are computed on it, and
    ``reference_tum.txt`` holds it, so that evo's APE of a trajectory file against it (exact
    timestamp association) gives the same figures."""
    from furrow.graph.lie import interpolate_poses
    from furrow.io.trajectory import Trajectory

    gt = run.ground_truth
    if gt is None or gt.position_xyz_m is None or gt.quat_wxyz is None:
        return None, None
    T_ref = Trajectory(gt.t_ns, gt.position_xyz_m, gt.quat_wxyz).T_world_body
    inside = (result.t_ns >= gt.t_ns[0]) & (result.t_ns <= gt.t_ns[-1])
    t = result.t_ns[inside]
    return Trajectory.from_matrices(t, interpolate_poses(gt.t_ns, T_ref, t)), inside


def evaluate_against_truth(result: SmoothedRun, run: Run) -> dict[str, Any]:
    """ATE (SE(3)-aligned RMSE, m) of the fused, VO-only and wheel-only trajectories against
    the run's ground-truth poses, and slip RMSE / 2-sigma coverage against its true slip.
    Empty when the run has no ground truth."""
    from furrow.metrics.trajectory import ape

    gt = run.ground_truth
    out: dict[str, Any] = {}
    if gt is None:
        return out
    ref, inside = reference_at_keyframes(result, run)
    if ref is not None and inside.sum() >= 3:
        for name in ("fused", "vo", "wheel"):
            try:
                est = result.trajectory(name).select(np.flatnonzero(inside))
            except KeyError:
                continue
            out[f"ate_{name}_m"] = float(ape(est, ref, "se3", rotation=False).translation_m.rmse)
    if gt.slip is not None and np.isfinite(result.slip).any():  # no slip without wheels
        s_true = np.interp(result.t_ns.astype(float), gt.t_ns.astype(float), gt.slip)
        e = result.slip - s_true
        out["slip_rmse"] = float(np.sqrt(np.mean(e**2)))
        if np.all(np.isfinite(result.slip_std)):
            out["slip_within_2sigma"] = float(np.mean(np.abs(e) <= 2 * result.slip_std))
    return out


def roll_pitch_jacobian(rpy_rad: np.ndarray) -> np.ndarray:
    """(N, 2, 3) d(roll, pitch) / d(theta) for a rotation perturbed in the body frame,
    R' = R Exp(theta), with R = Rz(yaw) Ry(pitch) Rx(roll) (Eq. 14): the first two rows of the
    Euler-rate map, [1, sin(roll) tan(pitch), cos(roll) tan(pitch)] and
    [0, cos(roll), -sin(roll)]."""
    r, p = rpy_rad[:, 0], rpy_rad[:, 1]
    J = np.zeros((len(rpy_rad), 2, 3))
    J[:, 0, 0] = 1.0
    J[:, 0, 1] = np.sin(r) * np.tan(p)
    J[:, 0, 2] = np.cos(r) * np.tan(p)
    J[:, 1, 1] = np.cos(r)
    J[:, 1, 2] = -np.sin(r)
    return J


def _mean_nees(e: np.ndarray, S: np.ndarray) -> float:
    return float(np.einsum("ni,ni->n", e, np.linalg.solve(S, e[..., None])[..., 0]).mean())


def nees_blocks(result: SmoothedRun, run: Run) -> dict[str, float]:
    """Mean NEES of the fused keyframes against the truth, block by block, each with its
    degrees of freedom (the mean a consistent estimate gives):

    - ``nees_position`` (3) and ``nees_position_h`` (2, east and north): only when GNSS
      anchored the graph in the truth's world frame (ENU): without it the two frames differ
      by an unobservable pose and a position NEES means nothing;
    - ``nees_roll_pitch`` (2): gravity observes roll and pitch whatever anchors the path; the
      error (truth - estimate, wrapped) against the pose covariance's rotation block taken
      through :func:`roll_pitch_jacobian`;

    with ``roll_error_mean_deg`` and ``pitch_error_mean_deg`` (estimate - truth, the bias a
    tilted load model or DEM would carry). Keys ``nees_<block>_mean`` and ``nees_<block>_dof``;
    empty without a truth with poses or pose covariances."""
    from furrow.graph.lie import rpy_from_matrix

    ref, inside = reference_at_keyframes(result, run)
    if ref is None or not inside.any() or result.pose_cov_6x6 is None:
        return {}
    T_true, cov = ref.T_world_body, result.pose_cov_6x6[inside]
    T_est = result.T_world_body[inside]
    out: dict[str, float] = {}
    if run.gnss is not None:
        e = T_est[:, :3, 3] - T_true[:, :3, 3]
        S = result.position_cov_world()[inside]
        out |= {"nees_position_mean": _mean_nees(e, S), "nees_position_dof": 3}
        out |= {"nees_position_h_mean": _mean_nees(e[:, :2], S[:, :2, :2])}
        out["nees_position_h_dof"] = 2
    rpy = rpy_from_matrix(T_est[:, :3, :3])
    e_rp = np.angle(np.exp(1j * (rpy_from_matrix(T_true[:, :3, :3])[:, :2] - rpy[:, :2])))
    J = roll_pitch_jacobian(rpy)
    S_rp = J @ cov[:, :3, :3] @ np.swapaxes(J, 1, 2)
    out |= {"nees_roll_pitch_mean": _mean_nees(e_rp, S_rp), "nees_roll_pitch_dof": 2}
    out["roll_error_mean_deg"] = float(np.degrees(-e_rp[:, 0].mean()))
    out["pitch_error_mean_deg"] = float(np.degrees(-e_rp[:, 1].mean()))
    return out
