"""Trajectory metrics: association, alignment, APE, RPE, KITTI drift, end-point error, NEES.

The metrics are pure numpy/scipy with no I/O (``furrow eval trajectory``, which reads the
files, is :func:`furrow.eval.trajectory.evaluate_trajectory_files`). Conventions:

- Poses are T_world_body (:class:`furrow.io.trajectory.Trajectory`); ``est`` is the estimate,
  ``ref`` the reference (ground truth or GNSS). Metric functions other than
  :func:`associate` and :func:`evaluate_trajectory` expect trajectories that are already
  associated (same length, pose ``i`` of one matches pose ``i`` of the other).
- Alignment (applied to ``est``): ``se3`` and ``sim3`` are Umeyama's least-squares fit of the
  positions (Umeyama 1991, without/with scale); ``origin`` maps the first estimated pose onto the
  first reference pose; ``none`` leaves the estimate as it is.
- APE translation error of pose i: ||p_est,i - p_ref,i|| (m); rotation error: the angle of
  R_ref,i^T R_est,i (deg). RPE of a pair (i, j): E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) with Q the
  reference and P the estimate; translation ||t(E)|| (m), rotation angle(E) (deg). These are
  evo's definitions (Grupp 2017); furrow computes them itself (evo is GPL-3) and its tests
  check the figures against evo.
- KITTI drift follows the KITTI odometry devkit (``evaluate_odometry.cpp``, Geiger et al. 2012).
- Tangent vectors are ordered as in GTSAM's Pose3: xi = [omega (rad), v (m)], with
  T = Expmap(xi) the full SE(3) exponential.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from furrow.errors import DataError
from furrow.io.trajectory import Trajectory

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
    "format_table",
    "kitti_drift",
    "match_timestamps",
    "relative_pose_nees",
    "rpe",
    "se3_exp",
    "se3_log",
    "umeyama",
]

log = logging.getLogger(__name__)

AlignMethod = Literal["se3", "sim3", "origin", "none"]
ALIGNMENTS: tuple[str, ...] = ("se3", "sim3", "origin", "none")
KITTI_SEGMENT_LENGTHS_M: tuple[float, ...] = (
    100.0,
    200.0,
    300.0,
    400.0,
    500.0,
    600.0,
    700.0,
    800.0,
)
"""The KITTI odometry benchmark's segment lengths (m)."""

_NS_PER_S = 1_000_000_000
_RPE_UNITS = ("frames", "m", "meters", "metres")


def _f(x: Any) -> float:
    return float(x)


# ---------------------------------------------------------------------------------------
# SE(3) helpers (batched)


def _inv(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _angle_rad(R: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) of (..., 3, 3) rotation matrices."""
    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).magnitude().reshape(shape)


def _hat(w: np.ndarray) -> np.ndarray:
    W = np.zeros((*w.shape[:-1], 3, 3))
    W[..., 0, 1], W[..., 0, 2] = -w[..., 2], w[..., 1]
    W[..., 1, 0], W[..., 1, 2] = w[..., 2], -w[..., 0]
    W[..., 2, 0], W[..., 2, 1] = -w[..., 1], w[..., 0]
    return W


def _v_coeffs(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a = (1 - cos t) / t^2 and b = (t - sin t) / t^3, with series for small t."""
    t2 = theta**2
    small = theta < 1e-4
    ts = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    b = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / ts**3)
    return a, b


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(N, 4, 4) = Exp(xi) for (N, 6) tangent vectors xi = [omega (rad), v (m)] (GTSAM's
    Pose3.Expmap: rotation Exp(omega), translation V(omega) v)."""
    xi = np.atleast_2d(np.asarray(xi, dtype=np.float64))
    w, v = xi[:, :3], xi[:, 3:]
    theta = np.linalg.norm(w, axis=1)
    W = _hat(w)
    a, b = _v_coeffs(theta)
    V = np.eye(3) + a[:, None, None] * W + b[:, None, None] * (W @ W)
    T = np.zeros((len(xi), 4, 4))
    T[:, :3, :3] = Rotation.from_rotvec(w).as_matrix()
    T[:, :3, 3] = np.einsum("nij,nj->ni", V, v)
    T[:, 3, 3] = 1.0
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """(N, 6) tangent vectors [omega (rad), v (m)] with Exp(xi) = T, for (N, 4, 4) rigid
    transforms (GTSAM's Pose3.Logmap; rotations near pi are not handled specially)."""
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    w = Rotation.from_matrix(T[:, :3, :3]).as_rotvec()
    theta = np.linalg.norm(w, axis=1)
    W = _hat(w)
    # V^-1 = I - W/2 + c W^2, c = (1 - (t/2) cot(t/2)) / t^2 (series 1/12 + t^2/720 near 0)
    small = theta < 1e-4
    ts = np.where(small, 1.0, theta)
    c = np.where(
        small, 1.0 / 12.0 + theta**2 / 720.0, (1.0 - (ts / 2.0) / np.tan(ts / 2.0)) / ts**2
    )
    Vinv = np.eye(3) - 0.5 * W + c[:, None, None] * (W @ W)
    v = np.einsum("nij,nj->ni", Vinv, T[:, :3, 3])
    return np.concatenate([w, v], axis=1)


# ---------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class ErrorStats:
    """Summary of a non-negative error sample (evo's statistics; std is the population std)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int

    @classmethod
    def of(cls, errors: np.ndarray) -> ErrorStats:
        e = np.asarray(errors, dtype=np.float64)
        if e.size == 0:
            raise DataError("no errors to summarise")
        return cls(
            rmse=_f(np.sqrt(np.mean(e**2))),
            mean=_f(np.mean(e)),
            median=_f(np.median(e)),
            std=_f(np.std(e)),
            min=_f(np.min(e)),
            max=_f(np.max(e)),
            n=int(e.size),
        )

    def as_dict(self) -> dict[str, float | int]:
        return {k: getattr(self, k) for k in ("rmse", "mean", "median", "std", "min", "max", "n")}


@dataclass(frozen=True)
class Alignment:
    """A similarity p -> scale * R p + t applied to the estimate (R_world_body -> R R_wb)."""

    method: str
    rotation: np.ndarray
    translation_m: np.ndarray
    scale: float = 1.0

    def apply(self, traj: Trajectory) -> Trajectory:
        """The trajectory with this alignment applied."""
        p = self.scale * traj.position_xyz_m @ self.rotation.T + self.translation_m
        r = Rotation.from_matrix(self.rotation) * traj.rotation
        return Trajectory(traj.t_ns, p, r.as_quat(scalar_first=True))

    def as_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "rotation": np.asarray(self.rotation).tolist(),
            "translation_m": np.asarray(self.translation_m).tolist(),
            "scale": _f(self.scale),
        }


@dataclass(frozen=True)
class ApeResult:
    """Absolute pose error after ``alignment``: translation (m) and rotation (deg) per pose."""

    translation_m: ErrorStats
    rotation_deg: ErrorStats | None
    alignment: Alignment
    errors_m: np.ndarray = field(repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {
            "translation_m": self.translation_m.as_dict(),
            "rotation_deg": None if self.rotation_deg is None else self.rotation_deg.as_dict(),
            "alignment": self.alignment.as_dict(),
        }


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error over pose pairs ``delta`` frames or metres apart."""

    delta: float
    delta_unit: str
    all_pairs: bool
    translation_m: ErrorStats
    rotation_deg: ErrorStats
    pairs: np.ndarray = field(repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {
            "delta": _f(self.delta),
            "delta_unit": self.delta_unit,
            "all_pairs": self.all_pairs,
            "n_pairs": int(len(self.pairs)),
            "translation_m": self.translation_m.as_dict(),
            "rotation_deg": self.rotation_deg.as_dict(),
        }


@dataclass(frozen=True)
class DriftResult:
    """KITTI-style drift: relative-pose errors over sub-sequences of fixed path length.

    ``t_err_pct`` (%) and ``r_err_deg_per_m`` (deg/m) are means over all sub-sequences of all
    lengths in ``segment_lengths_m`` (the lengths that fitted the reference; ``requested_m``
    are those asked for). ``per_segment`` maps a length to (t_err %, r_err deg/m, count).
    """

    t_err_pct: float
    r_err_deg_per_m: float
    segment_lengths_m: tuple[float, ...]
    requested_m: tuple[float, ...]
    per_segment: dict[float, tuple[float, float, int]]
    n_subsequences: int
    step_frames: int
    path_length_m: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "t_err_pct": self.t_err_pct,
            "r_err_deg_per_m": self.r_err_deg_per_m,
            "segment_lengths_m": list(self.segment_lengths_m),
            "requested_m": list(self.requested_m),
            "per_segment": {
                f"{k:g}": {"t_err_pct": v[0], "r_err_deg_per_m": v[1], "n": v[2]}
                for k, v in self.per_segment.items()
            },
            "n_subsequences": self.n_subsequences,
            "step_frames": self.step_frames,
            "path_length_m": self.path_length_m,
        }


@dataclass(frozen=True)
class EndPointResult:
    """Distance between the last estimated and reference positions when the estimate starts at
    the reference's first pose (origin alignment), in m and in % of the reference path."""

    error_m: float
    path_length_m: float
    error_pct: float

    def as_dict(self) -> dict[str, float]:
        return {
            "error_m": self.error_m,
            "path_length_m": self.path_length_m,
            "error_pct": self.error_pct,
        }


@dataclass(frozen=True)
class NeesResult:
    """Normalised estimation error squared per relative motion (chi-square with ``dof``
    degrees of freedom when the covariances are right; mean ~ dof)."""

    nees: np.ndarray = field(repr=False)
    mean: float = 0.0
    median: float = 0.0
    dof: int = 6
    fraction_in_95: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "mean": self.mean,
            "median": self.median,
            "dof": self.dof,
            "n": int(self.nees.size),
            "fraction_in_95": self.fraction_in_95,
        }


# ---------------------------------------------------------------------------------------
# association and alignment


def match_timestamps(
    t_a_ns: np.ndarray, t_b_ns: np.ndarray, max_diff_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) pairing each stamp of ``t_a_ns`` with the nearest of ``t_b_ns`` when
    they are at most ``max_diff_ns`` apart; one-to-one (a stamp of b claimed twice keeps the
    closer one); both index arrays increase. Stamps must be sorted increasing."""
    a = np.asarray(t_a_ns, dtype=np.int64)
    b = np.asarray(t_b_ns, dtype=np.int64)
    hi = np.clip(np.searchsorted(b, a, side="left"), 0, b.size - 1)
    lo = np.clip(hi - 1, 0, b.size - 1)
    d_hi = np.abs(b[hi] - a)
    d_lo = np.abs(b[lo] - a)
    ib = np.where(d_lo <= d_hi, lo, hi)
    d = np.minimum(d_lo, d_hi)
    ia = np.flatnonzero(d <= max_diff_ns)
    ib, d = ib[ia], d[ia]
    if ia.size:
        # one-to-one: for each claimed b index keep the a with the smallest |dt|
        order = np.lexsort((d, ib))
        first = np.ones(order.size, dtype=bool)
        first[1:] = ib[order][1:] != ib[order][:-1]
        keep = np.sort(order[first])
        ia, ib = ia[keep], ib[keep]
    return ia, ib


def associate(
    est: Trajectory, ref: Trajectory, max_diff_s: float = 0.01
) -> tuple[Trajectory, Trajectory]:
    """The poses of ``est`` and ``ref`` whose timestamps match within ``max_diff_s`` (nearest
    neighbour from the shorter trajectory into the longer, as evo does; one-to-one).

    Raises:
        DataError: when no timestamps match.
    """
    max_diff_ns = round(max_diff_s * _NS_PER_S)
    if len(est) <= len(ref):
        ie, ir = match_timestamps(est.t_ns, ref.t_ns, max_diff_ns)
    else:
        ir, ie = match_timestamps(ref.t_ns, est.t_ns, max_diff_ns)
    if ie.size == 0:
        raise DataError(
            f"no timestamps of the estimate ({len(est)} poses, "
            f"{est.t_s[0]:.3f}-{est.t_s[-1]:.3f} s) match the reference ({len(ref)} poses, "
            f"{ref.t_s[0]:.3f}-{ref.t_s[-1]:.3f} s) within {max_diff_s} s: check that both use "
            "the same clock, or raise max_diff"
        )
    if ie.size < min(len(est), len(ref)):
        log.info("associated %d of %d/%d poses", ie.size, len(est), len(ref))
    return est.select(ie), ref.select(ir)


def umeyama(
    src: np.ndarray, dst: np.ndarray, with_scale: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (R, t, s) minimising sum ||dst_i - (s R src_i + t)||^2
    (Umeyama 1991); s = 1 unless ``with_scale``. src, dst: (N, 3).

    Raises:
        DataError: with fewer than 2 points or when all source points coincide.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise DataError(f"umeyama: point sets have shapes {src.shape} and {dst.shape}")
    if len(src) < 2:
        raise DataError("umeyama alignment needs at least 2 associated poses")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = np.mean(np.sum(xs**2, axis=1))
    if var_s <= 0:
        raise DataError("umeyama alignment: all estimated positions coincide")
    C = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(C)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def align_trajectory(
    est: Trajectory, ref: Trajectory, method: AlignMethod = "se3"
) -> tuple[Trajectory, Alignment]:
    """``est`` aligned to the associated ``ref`` by ``method`` (se3, sim3, origin or none), and
    the alignment applied.

    Raises:
        DataError: for an unknown method, unequal lengths, or a degenerate fit.
    """
    _same_length(est, ref)
    if method in ("se3", "sim3"):
        R, t, s = umeyama(est.position_xyz_m, ref.position_xyz_m, with_scale=method == "sim3")
        al = Alignment(method, R, t, s)
    elif method == "origin":
        T = ref.T_world_body[0] @ _inv(est.T_world_body[0])
        al = Alignment(method, T[:3, :3], T[:3, 3], 1.0)
    elif method == "none":
        return est, Alignment(method, np.eye(3), np.zeros(3), 1.0)
    else:
        raise DataError(f"unknown alignment {method!r}; use one of {', '.join(ALIGNMENTS)}")
    return al.apply(est), al


def _same_length(est: Trajectory, ref: Trajectory) -> None:
    if len(est) != len(ref):
        raise DataError(
            f"estimate has {len(est)} poses and reference {len(ref)}: associate them first "
            "(furrow.metrics.trajectory.associate)"
        )


# ---------------------------------------------------------------------------------------
# metrics


def ape(
    est: Trajectory, ref: Trajectory, align: AlignMethod = "se3", rotation: bool = True
) -> ApeResult:
    """Absolute pose error of associated ``est`` against ``ref`` after ``align``: translation
    ||p_est - p_ref|| (m) and, when ``rotation``, angle(R_ref^T R_est) (deg)."""
    aligned, al = align_trajectory(est, ref, align)
    e = np.linalg.norm(aligned.position_xyz_m - ref.position_xyz_m, axis=1)
    rot = None
    if rotation:
        ang = (ref.rotation.inv() * aligned.rotation).magnitude()
        rot = ErrorStats.of(np.rad2deg(ang))
    return ApeResult(translation_m=ErrorStats.of(e), rotation_deg=rot, alignment=al, errors_m=e)


def _cumulative_distance(p: np.ndarray) -> np.ndarray:
    d = np.zeros(len(p))
    d[1:] = np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))
    return d


def _rpe_pairs(ref: Trajectory, delta: float, unit: str, all_pairs: bool) -> np.ndarray:
    n = len(ref)
    if unit == "frames":
        k = int(delta)
        if k != delta or k < 1:
            raise DataError(f"RPE delta in frames must be a positive integer, got {delta}")
        if all_pairs:
            i = np.arange(max(n - k, 0))
            return np.stack([i, i + k], axis=1)
        ids = np.arange(0, n, k)
        return np.stack([ids[:-1], ids[1:]], axis=1)
    if unit in ("m", "meters", "metres"):
        if not delta > 0:
            raise DataError(f"RPE delta in metres must be positive, got {delta}")
        dist = _cumulative_distance(ref.position_xyz_m)
        if all_pairs:
            # for every start i the first j whose path length from i reaches delta
            i = np.arange(n)
            j = np.searchsorted(dist, dist + delta - 1e-12, side="left")
            ok = j < n
            return np.stack([i[ok], j[ok]], axis=1)
        # consecutive pairs: the next pose once delta metres of path have been accumulated
        step = np.linalg.norm(np.diff(ref.position_xyz_m, axis=0), axis=1)
        ids = [0]
        acc = 0.0
        for idx, s in enumerate(step, start=1):
            acc += float(s)
            if acc >= delta:
                ids.append(idx)
                acc = 0.0
        ids_a = np.asarray(ids)
        return np.stack([ids_a[:-1], ids_a[1:]], axis=1)
    raise DataError(f"unknown RPE delta unit {unit!r}; use 'frames' or 'm'")


def rpe(
    est: Trajectory,
    ref: Trajectory,
    delta: float = 1,
    delta_unit: str = "frames",
    all_pairs: bool = False,
    align: AlignMethod = "none",
) -> RpeResult:
    """Relative pose error of associated ``est`` against ``ref``.

    Pairs (i, j) are ``delta`` frames apart, or ``delta`` metres of reference path apart
    (``delta_unit="m"``, measured along the reference path); consecutive, non-overlapping
    pairs unless ``all_pairs`` (every start i; in metres the first j at least ``delta`` along,
    where evo takes the j closest to ``delta`` within 10 %). Per pair
    E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j): translation ||t(E)|| (m), rotation angle(E) (deg).
    Only ``sim3`` alignment changes RPE (by the scale).

    Raises:
        DataError: when no pair fits the trajectory.
    """
    aligned, _ = align_trajectory(est, ref, align)
    pairs = _rpe_pairs(ref, delta, delta_unit, all_pairs)
    if len(pairs) == 0:
        raise DataError(
            f"RPE: no pose pair is {delta:g} {delta_unit} apart in a trajectory of {len(ref)} "
            f"poses and {ref.path_length_m():.1f} m; use a smaller delta"
        )
    P, Q = aligned.T_world_body, ref.T_world_body
    i, j = pairs[:, 0], pairs[:, 1]
    E = _inv(_inv(Q[i]) @ Q[j]) @ (_inv(P[i]) @ P[j])
    return RpeResult(
        delta=float(delta),
        delta_unit="m" if delta_unit in ("m", "meters", "metres") else "frames",
        all_pairs=all_pairs,
        translation_m=ErrorStats.of(np.linalg.norm(E[:, :3, 3], axis=1)),
        rotation_deg=ErrorStats.of(np.rad2deg(_angle_rad(E[:, :3, :3]))),
        pairs=pairs,
    )


def choose_segment_lengths(path_length_m: float, n_max: int = 8) -> tuple[float, ...]:
    """Segment lengths for KITTI drift on a path of ``path_length_m``.

    Paths longer than 800 m get the benchmark's 100, 200, ..., 800 m. Shorter paths get
    k * step (k = 1..n_max, each shorter than the path) with step the largest of 1, 2, 5 x 10^e
    for which five segments fit: a 60 m log gets 10, 20, 30, 40, 50 m.

    Raises:
        DataError: when the path is too short (under 5 mm) for any segment.
    """
    D = float(path_length_m)
    if D > KITTI_SEGMENT_LENGTHS_M[-1]:
        return KITTI_SEGMENT_LENGTHS_M
    if not D > 0.005:
        raise DataError(f"the reference path is {D:.3g} m long: too short for KITTI drift")
    e = math.floor(math.log10(D))
    for exp in range(e, e - 4, -1):
        for m in (5, 2, 1):
            step = m * 10.0**exp
            if 5 * step < D:
                lengths = [round(k * step, 9) for k in range(1, n_max + 1)]
                return tuple(float(x) for x in lengths if x < D)
    raise DataError(f"the reference path is {D:.3g} m long: too short for KITTI drift")


def kitti_drift(
    est: Trajectory,
    ref: Trajectory,
    segment_lengths_m: Sequence[float] | None = None,
    step_frames: int = 1,
) -> DriftResult:
    """KITTI odometry drift of associated ``est`` against ``ref`` (the devkit's
    ``calcSequenceErrors``).

    For every start frame s (every ``step_frames``; the devkit uses 10) and segment length L,
    the end frame e is the first with path(ref, 0..e) > path(ref, 0..s) + L; the error pose
    is (P_s^-1 P_e)^-1 (Q_s^-1 Q_e) and gives t_err = ||t|| / L and r_err = angle / L.
    Reported: mean t_err over all sub-sequences in % and mean r_err in deg/m. Lengths
    default to :func:`choose_segment_lengths` of the reference path; lengths with no
    sub-sequence are dropped (logged) and the used ones returned.

    Raises:
        DataError: when no segment length fits the reference path.
    """
    _same_length(est, ref)
    if step_frames < 1:
        raise DataError(f"step_frames must be >= 1, got {step_frames}")
    dist = _cumulative_distance(ref.position_xyz_m)
    D = float(dist[-1])
    requested = (
        choose_segment_lengths(D)
        if segment_lengths_m is None
        else tuple(float(x) for x in segment_lengths_m)
    )
    if any(not x > 0 for x in requested):
        raise DataError(f"segment lengths must be positive, got {list(requested)}")
    P, Q = est.T_world_body, ref.T_world_body
    starts = np.arange(0, len(ref), step_frames)
    t_all, r_all = [], []
    per: dict[float, tuple[float, float, int]] = {}
    for L in requested:
        last = np.searchsorted(dist, dist[starts] + L, side="right")
        ok = last < len(ref)
        if not ok.any():
            continue
        s, e = starts[ok], last[ok]
        err = _inv(_inv(P[s]) @ P[e]) @ (_inv(Q[s]) @ Q[e])
        t_err = np.linalg.norm(err[:, :3, 3], axis=1) / L
        r_err = _angle_rad(err[:, :3, :3]) / L
        t_all.append(t_err)
        r_all.append(r_err)
        per[L] = (_f(100 * t_err.mean()), _f(np.rad2deg(r_err.mean())), int(t_err.size))
    used = tuple(per)
    dropped = [L for L in requested if L not in per]
    if dropped:
        log.warning(
            "KITTI drift: segment lengths %s m do not fit the %.1f m reference path",
            ", ".join(f"{x:g}" for x in dropped),
            D,
        )
    if not used:
        raise DataError(
            f"KITTI drift: no segment length of {[f'{x:g}' for x in requested]} m fits the "
            f"{D:.1f} m reference path; give shorter segment lengths"
        )
    t_cat, r_cat = np.concatenate(t_all), np.concatenate(r_all)
    return DriftResult(
        t_err_pct=_f(100 * t_cat.mean()),
        r_err_deg_per_m=_f(np.rad2deg(r_cat.mean())),
        segment_lengths_m=used,
        requested_m=requested,
        per_segment=per,
        n_subsequences=int(t_cat.size),
        step_frames=int(step_frames),
        path_length_m=D,
    )


def end_point_error(est: Trajectory, ref: Trajectory) -> EndPointResult:
    """Final-position error of associated ``est`` started at ``ref``'s first pose (origin
    alignment), in m and in % of the reference path length."""
    aligned, _ = align_trajectory(est, ref, "origin")
    err = float(np.linalg.norm(aligned.position_xyz_m[-1] - ref.position_xyz_m[-1]))
    D = ref.path_length_m()
    return EndPointResult(error_m=err, path_length_m=D, error_pct=100 * err / D if D > 0 else 0.0)


def relative_pose_nees(
    T_est_rel: np.ndarray,  # noqa: N803
    cov_6x6: np.ndarray,
    T_true_rel: np.ndarray,  # noqa: N803
) -> NeesResult:
    """NEES of estimated relative motions against true ones.

    Per step k: xi_k = Log(T_est,k^-1 T_true,k) in GTSAM's Pose3 tangent convention
    [omega (rad), v (m)] (the true motion is T_est Exp(xi), xi ~ N(0, cov_6x6) when the
    covariance is right), NEES_k = xi_k^T cov_k^-1 xi_k. Arrays: (N, 4, 4), (N, 6, 6), (N, 4, 4).

    Raises:
        DataError: on shape mismatches or a covariance that is not positive definite.
    """
    Te = np.asarray(T_est_rel, dtype=np.float64)
    Tt = np.asarray(T_true_rel, dtype=np.float64)
    C = np.asarray(cov_6x6, dtype=np.float64)
    n = len(Te)
    if Te.shape != (n, 4, 4) or Tt.shape != (n, 4, 4) or C.shape != (n, 6, 6) or n == 0:
        raise DataError(
            f"NEES: shapes {Te.shape}, {C.shape}, {Tt.shape}; expected (N,4,4), (N,6,6), (N,4,4)"
        )
    xi = se3_log(_inv(Te) @ Tt)
    try:
        Lc = np.linalg.cholesky(0.5 * (C + np.swapaxes(C, 1, 2)))
    except np.linalg.LinAlgError:
        eig = np.linalg.eigvalsh(C).min(axis=1)
        k = int(np.argmin(eig))
        raise DataError(
            f"NEES: covariance {k} is not positive definite (smallest eigenvalue {eig[k]:.3g})"
        ) from None
    z = np.linalg.solve(Lc, xi[:, :, None])[:, :, 0]
    nees = np.sum(z**2, axis=1)
    from scipy.stats import chi2

    bound = chi2.ppf(0.95, 6)
    return NeesResult(
        nees=nees,
        mean=_f(nees.mean()),
        median=_f(np.median(nees)),
        dof=6,
        fraction_in_95=_f(np.mean(nees <= bound)),
    )


# ---------------------------------------------------------------------------------------
# one-call evaluation and comparison


@dataclass(frozen=True)
class TrajectoryEvaluation:
    """Everything :func:`evaluate_trajectory` computes. ``drift``/``rpe`` are None (with the
    reason in ``notes``) when the trajectory is too short for them."""

    n_est: int
    n_ref: int
    n_matched: int
    ape: ApeResult
    rpe: RpeResult | None
    drift: DriftResult | None
    end_point: EndPointResult
    notes: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "n_est": self.n_est,
            "n_ref": self.n_ref,
            "n_matched": self.n_matched,
            "ape": self.ape.as_dict(),
            "rpe": None if self.rpe is None else self.rpe.as_dict(),
            "kitti_drift": None if self.drift is None else self.drift.as_dict(),
            "end_point": self.end_point.as_dict(),
            "notes": list(self.notes),
        }

    def table_rows(self) -> list[tuple[str, str]]:
        """(metric, value) rows for display."""
        a = self.ape
        rows = [
            ("poses matched", f"{self.n_matched} (est {self.n_est}, ref {self.n_ref})"),
            (f"alignment ({a.alignment.method})", f"scale {a.alignment.scale:.6f}"),
        ]
        t = a.translation_m
        rows.append(
            ("APE trans RMSE / mean / max (m)", f"{t.rmse:.4f} / {t.mean:.4f} / {t.max:.4f}")
        )
        if a.rotation_deg is not None:
            r = a.rotation_deg
            rows.append(("APE rot RMSE / max (deg)", f"{r.rmse:.4f} / {r.max:.4f}"))
        if self.rpe is not None:
            p = self.rpe
            label = f"RPE per {p.delta:g} {p.delta_unit}"
            rows.append((f"{label} trans RMSE (m)", f"{p.translation_m.rmse:.4f}"))
            rows.append((f"{label} rot RMSE (deg)", f"{p.rotation_deg.rmse:.4f}"))
        if self.drift is not None:
            d = self.drift
            segs = ", ".join(f"{x:g}" for x in d.segment_lengths_m)
            rows.append(("KITTI drift t_err (%)", f"{d.t_err_pct:.3f}"))
            rows.append(("KITTI drift r_err (deg/m)", f"{d.r_err_deg_per_m:.5f}"))
            rows.append(("drift segments (m)", f"{segs} ({d.n_subsequences} sub-seq.)"))
        e = self.end_point
        rows.append(("end-point error (m, %)", f"{e.error_m:.4f} ({e.error_pct:.3f} %)"))
        rows.append(("reference path (m)", f"{e.path_length_m:.2f}"))
        rows.extend(("note", n) for n in self.notes)
        return rows


def evaluate_trajectory(
    est: Trajectory,
    ref: Trajectory,
    *,
    align: AlignMethod = "se3",
    max_diff_s: float = 0.01,
    segment_lengths_m: Sequence[float] | None = None,
    step_frames: int = 1,
    rpe_delta: float = 1,
    rpe_delta_unit: str = "frames",
) -> TrajectoryEvaluation:
    """Associate ``est`` with ``ref``, align (``align``), and compute APE, RPE, KITTI drift
    and end-point error. RPE and drift use the aligned estimate (so ``sim3`` removes a scale
    error from them); the end-point error always uses origin alignment."""
    if align not in ALIGNMENTS:
        raise DataError(f"unknown alignment {align!r}; use one of {', '.join(ALIGNMENTS)}")
    if rpe_delta_unit not in _RPE_UNITS:
        raise DataError(f"unknown RPE delta unit {rpe_delta_unit!r}; use 'frames' or 'm'")
    e, r = associate(est, ref, max_diff_s)
    aligned, al = align_trajectory(e, r, align)
    notes: list[str] = []
    ape_res = ape(aligned, r, align="none")
    ape_res = ApeResult(ape_res.translation_m, ape_res.rotation_deg, al, ape_res.errors_m)
    try:
        rpe_res: RpeResult | None = rpe(aligned, r, rpe_delta, rpe_delta_unit)
    except DataError as err:
        rpe_res = None
        notes.append(str(err))
    try:
        drift: DriftResult | None = kitti_drift(aligned, r, segment_lengths_m, step_frames)
    except DataError as err:
        drift = None
        notes.append(str(err))
    if drift is not None and len(drift.segment_lengths_m) < len(drift.requested_m):
        dropped = [f"{x:g}" for x in drift.requested_m if x not in drift.segment_lengths_m]
        notes.append(f"segment lengths {', '.join(dropped)} m do not fit the reference path")
    return TrajectoryEvaluation(
        n_est=len(est),
        n_ref=len(ref),
        n_matched=len(e),
        ape=ape_res,
        rpe=rpe_res,
        drift=drift,
        end_point=end_point_error(e, r),
        notes=tuple(notes),
    )


@dataclass(frozen=True)
class ComparisonResult:
    """One :class:`TrajectoryEvaluation` per named estimate against the same reference."""

    evaluations: dict[str, TrajectoryEvaluation]
    segment_lengths_m: tuple[float, ...]

    HEADERS = (
        "trajectory",
        "matched",
        "APE RMSE (m)",
        "APE rot (deg)",
        "RPE trans (m)",
        "RPE rot (deg)",
        "drift (%)",
        "drift (deg/m)",
        "end-point (m)",
    )

    def as_dict(self) -> dict[str, Any]:
        return {
            "segment_lengths_m": list(self.segment_lengths_m),
            "trajectories": {k: v.as_dict() for k, v in self.evaluations.items()},
        }

    def rows(self) -> list[list[str]]:
        """Table rows matching :attr:`HEADERS`."""
        out = []
        for name, ev in self.evaluations.items():
            rot = ev.ape.rotation_deg
            out.append(
                [
                    name,
                    str(ev.n_matched),
                    f"{ev.ape.translation_m.rmse:.4f}",
                    "-" if rot is None else f"{rot.rmse:.4f}",
                    "-" if ev.rpe is None else f"{ev.rpe.translation_m.rmse:.4f}",
                    "-" if ev.rpe is None else f"{ev.rpe.rotation_deg.rmse:.4f}",
                    "-" if ev.drift is None else f"{ev.drift.t_err_pct:.3f}",
                    "-" if ev.drift is None else f"{ev.drift.r_err_deg_per_m:.5f}",
                    f"{ev.end_point.error_m:.4f}",
                ]
            )
        return out

    def format(self) -> str:
        """Plain-text table."""
        segs = ", ".join(f"{x:g}" for x in self.segment_lengths_m)
        return format_table(self.HEADERS, self.rows()) + f"\ndrift segment lengths: {segs} m\n"


def compare_trajectories(
    named: Mapping[str, Trajectory], ref: Trajectory, **kwargs: Any
) -> ComparisonResult:
    """Evaluate each named estimate (e.g. ``{"vo": ..., "wheel": ..., "fused": ...}``) against
    ``ref`` with :func:`evaluate_trajectory` (``kwargs`` passed on). Unless given, the drift
    segment lengths are chosen once from the whole reference path so the rows compare."""
    if not named:
        raise DataError("compare_trajectories: no trajectories given")
    segs = kwargs.pop("segment_lengths_m", None)
    if segs is None:
        segs = choose_segment_lengths(ref.path_length_m())
    evals = {
        name: evaluate_trajectory(est, ref, segment_lengths_m=segs, **kwargs)
        for name, est in named.items()
    }
    return ComparisonResult(evaluations=evals, segment_lengths_m=tuple(float(x) for x in segs))


def format_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table with aligned columns (first column left, others right aligned)."""
    cells = [list(map(str, headers)), *[list(map(str, r)) for r in rows]]
    widths = [max(len(r[c]) for r in cells) for c in range(len(headers))]

    def line(r: list[str]) -> str:
        parts = [r[0].ljust(widths[0])] + [
            x.rjust(w) for x, w in zip(r[1:], widths[1:], strict=True)
        ]
        return "  ".join(parts).rstrip()

    sep = "  ".join("-" * w for w in widths)
    return "\n".join([line(cells[0]), sep, *(line(r) for r in cells[1:])])
