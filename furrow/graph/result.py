"""SmoothedRun: what the smoothers return, per keyframe, with interpolation and writers."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from furrow.errors import WriterError
from furrow.graph.lie import interpolate_poses, rpy_from_matrix
from furrow.io.trajectory import Trajectory, write_tum

__all__ = ["STATES_COLUMNS", "SmoothedRun", "forward_speed_m_s", "read_states_csv"]

STATES_COLUMNS = (
    "t_ns",
    "x_m",
    "y_m",
    "z_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "speed_m_s",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "slip",
    "slip_std",
    "travel_reduction",
    "travel_reduction_std",
    "travel_reduction_std_stat",
    "travel_reduction_std_sys",
    "slip_eq22",
    "pos_cov_xx_m2",
    "pos_cov_xy_m2",
    "pos_cov_xz_m2",
    "pos_cov_yy_m2",
    "pos_cov_yz_m2",
    "pos_cov_zz_m2",
)
"""Columns of ``states.csv`` (DESIGN.md: t, pose, speed, roll, pitch, travel reduction with its
total, statistical and systematic sigmas, the paper's Eq. 22 slip; ``slip`` / ``slip_std`` are
the travel reduction and its total sigma under their older names; ``pos_cov_*_m2`` the
position's marginal covariance in the world frame (NaN without pose covariances); the terrain
features f_r and a_z statistics are added per patch by furrow.features)."""


def forward_speed_m_s(t_ns: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N,) signed forward speed over ground: the body-x component of the central-difference
    velocity of the positions (one-sided at the ends), m/s."""
    n = t_ns.size
    if n < 2:
        return np.zeros(n)
    p = T[:, :3, 3]
    i0 = np.maximum(np.arange(n) - 1, 0)
    i1 = np.minimum(np.arange(n) + 1, n - 1)
    dt = (t_ns[i1] - t_ns[i0]) * 1e-9
    v_world = (p[i1] - p[i0]) / dt[:, None]
    return np.einsum("nj,nj->n", T[:, :3, 0], v_world)


NOTED_STATS = ("gnss_receiver", "attitude_sigma")
"""``SmoothedRun.stats`` entries that explain a choice the smoothing made from the log (the
GNSS receiver class and its bias model; the IMU orientation's sigma and where it came from),
each a dict with a one-line ``note``, in this order in metrics.json's notes."""


@dataclass
class SmoothedRun:
    """A smoothed run: per keyframe k (N of them), all in SI units.

    ``T_world_body`` (N, 4, 4); ``speed_m_s`` forward speed over ground; ``rpy_rad`` (N, 3)
    roll, pitch, yaw (R = Rz Ry Rx, Eq. 14); ``slip`` the travel reduction S = 1 - V/(omega r)
    (Eq. 22) over [t_k, t_k+1] and ``slip_std`` its marginal standard deviation;
    ``gyro_bias_rad_s`` (N, 3) the estimated gyro bias (body frame);
    ``pose_cov_6x6`` (N, 6, 6) marginal pose covariance in GTSAM's body tangent [rot, trans]
    or None. ``travel_reduction`` is the run's overall S (wheel-travel-weighted mean slip)
    with ``travel_reduction_std``. ``wheel_only`` and ``vo_only`` are (N, 4, 4)
    dead-reckoned comparison trajectories on the same timestamps (None when absent), in the
    fused trajectory's world frame: each starts at the fused first pose.
    ``slip_posterior`` (batch smoother, in memory only) answers joint slip questions
    (:meth:`slip_weighted_sum_std`); ``latent_z`` (N, 6), in memory only, is the optimiser's
    Z_k (:mod:`furrow.graph.keys`), to warm-start another pass.
    """

    t_ns: np.ndarray
    T_world_body: np.ndarray
    speed_m_s: np.ndarray
    slip: np.ndarray
    slip_std: np.ndarray
    gyro_bias_rad_s: np.ndarray
    pose_cov_6x6: np.ndarray | None
    wheel_travel_m: np.ndarray
    travel_reduction: float
    travel_reduction_std: float | None
    wheel_only: np.ndarray | None = None
    vo_only: np.ndarray | None = None
    smoother: str = "batch"
    stats: dict[str, Any] = field(default_factory=dict)
    slip_posterior: Any = field(default=None, repr=False, compare=False)
    latent_z: np.ndarray | None = field(default=None, repr=False, compare=False)
    slip_std_stat: np.ndarray | None = None
    slip_std_sys: np.ndarray | None = None
    slip_eq22: np.ndarray | None = None
    travel_reduction_std_stat: float | None = None
    travel_reduction_std_sys: float | None = None
    calibrated: bool = False

    def noted_stats(self) -> dict[str, dict[str, Any]]:
        """The :data:`NOTED_STATS` entries of ``stats`` the smoothing made (copies), each a
        dict with a one-line ``note``: what metrics.json keeps and its notes list."""
        return {k: dict(self.stats[k]) for k in NOTED_STATS if self.stats.get(k) is not None}

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def slip_weighted_sum_sys_std(
        self, combos: list[tuple[np.ndarray, np.ndarray]]
    ) -> np.ndarray | None:
        """Systematic part (the latent constants': rolling radii, VO scale) of the standard
        deviation of sum_k w_k slip_k for each ``(keyframe indices, weights)``; None without
        a joint posterior."""
        if self.slip_posterior is None:
            return None
        return self.slip_posterior.weighted_sum_sys_std(combos)

    def slip_weighted_sum_std(
        self, combos: list[tuple[np.ndarray, np.ndarray]]
    ) -> np.ndarray | None:
        """Standard deviation of sum_k w_k slip_k for each ``(keyframe indices, weights)``
        (e.g. a patch's mean slip), from the joint posterior; None when the smoother kept
        none (fixed-lag, ``graph.covariances = "none"``, or a run read back from disk)."""
        if self.slip_posterior is None:
            return None
        return self.slip_posterior.weighted_sum_std(combos)

    def position_cov_world(self) -> np.ndarray | None:
        """(N, 3, 3) world-frame covariance of the keyframe positions (m^2): GTSAM's
        body-tangent translation block rotated into the world (the perturbation is R dt);
        None without pose covariances."""
        if self.pose_cov_6x6 is None:
            return None
        R = self.T_world_body[:, :3, :3]
        return R @ self.pose_cov_6x6[:, 3:, 3:] @ np.swapaxes(R, 1, 2)

    @property
    def rpy_rad(self) -> np.ndarray:
        """(N, 3) roll, pitch, yaw in rad (Eq. 14 order)."""
        return rpy_from_matrix(self.T_world_body[:, :3, :3])

    @property
    def roll_rad(self) -> np.ndarray:
        return self.rpy_rad[:, 0]

    @property
    def pitch_rad(self) -> np.ndarray:
        return self.rpy_rad[:, 1]

    @property
    def yaw_rad(self) -> np.ndarray:
        return self.rpy_rad[:, 2]

    @property
    def position_xyz_m(self) -> np.ndarray:
        return self.T_world_body[:, :3, 3]

    def trajectory(self, which: str = "fused") -> Trajectory:
        """The ``"fused"``, ``"wheel"`` or ``"vo"`` trajectory as a furrow Trajectory.

        Raises:
            KeyError: the run has no such trajectory (no VO in the graph).
        """
        T = {"fused": self.T_world_body, "wheel": self.wheel_only, "vo": self.vo_only}[which]
        if T is None:
            raise KeyError(f"this smoothed run has no {which!r} trajectory")
        return Trajectory.from_matrices(self.t_ns, T)

    def interpolate(self, t_ns: np.ndarray) -> dict[str, np.ndarray]:
        """States at arbitrary times (clamped to the keyframe span): ``T_world_body``
        (M, 4, 4) (geodesic rotation, linear translation), and linearly interpolated
        ``speed_m_s``, ``slip``, ``slip_std``; ``rpy_rad`` from the interpolated poses."""
        q = np.asarray(t_ns, np.int64).reshape(-1)
        T = interpolate_poses(self.t_ns, self.T_world_body, q)
        tf = self.t_ns.astype(np.float64)
        qf = q.astype(np.float64)
        return {
            "t_ns": q,
            "T_world_body": T,
            "rpy_rad": rpy_from_matrix(T[:, :3, :3]),
            "speed_m_s": np.interp(qf, tf, self.speed_m_s),
            "slip": np.interp(qf, tf, self.slip),
            "slip_std": np.interp(qf, tf, self.slip_std),
        }

    def states_table(self) -> dict[str, np.ndarray]:
        """The ``states.csv`` columns as arrays."""
        traj = self.trajectory("fused")
        rpy = self.rpy_rad
        p = traj.position_xyz_m
        q = traj.quat_wxyz
        return {
            "t_ns": self.t_ns,
            "x_m": p[:, 0],
            "y_m": p[:, 1],
            "z_m": p[:, 2],
            "qw": q[:, 0],
            "qx": q[:, 1],
            "qy": q[:, 2],
            "qz": q[:, 3],
            "speed_m_s": self.speed_m_s,
            "roll_rad": rpy[:, 0],
            "pitch_rad": rpy[:, 1],
            "yaw_rad": rpy[:, 2],
            "slip": self.slip,
            "slip_std": self.slip_std,
            "travel_reduction": self.slip,
            "travel_reduction_std": self.slip_std,
            "travel_reduction_std_stat": _or_nan(self.slip_std_stat, len(self)),
            "travel_reduction_std_sys": _or_nan(self.slip_std_sys, len(self)),
            "slip_eq22": _or_nan(self.slip_eq22, len(self)),
            **self._position_cov_columns(),
        }

    def _position_cov_columns(self) -> dict[str, np.ndarray]:
        S = self.position_cov_world()
        if S is None:
            S = np.full((len(self), 3, 3), np.nan)
        axes = "xyz"
        return {f"pos_cov_{axes[i]}{axes[j]}_m2": S[:, i, j] for i in range(3) for j in range(i, 3)}

    def write_states_csv(self, path: str | Path) -> Path:
        """Write ``states.csv`` (:data:`STATES_COLUMNS`, one row per keyframe).

        Raises:
            WriterError: the folder is missing or not writable.
        """
        p = Path(path)
        tab = self.states_table()
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(STATES_COLUMNS)
        cols = [tab[c] for c in STATES_COLUMNS]
        for i in range(len(self)):
            w.writerow([int(cols[0][i]), *(repr(float(c[i])) for c in cols[1:])])
        _write_text(p, buf.getvalue())
        return p

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``trajectory_tum.txt``, ``states.csv`` and, when present, ``wheel_tum.txt``
        and ``vo_tum.txt`` into ``out_dir`` (created). Returns the paths by name.

        Raises:
            WriterError: the folder cannot be created or written.
        """
        d = Path(out_dir)
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise WriterError(f"{d}: cannot create the output folder ({err.strerror})") from None
        out = {"trajectory": d / "trajectory_tum.txt", "states": d / "states.csv"}
        write_tum(out["trajectory"], self.trajectory("fused"))
        self.write_states_csv(out["states"])
        for name, T in (("wheel", self.wheel_only), ("vo", self.vo_only)):
            if T is not None:
                out[name] = d / f"{name}_tum.txt"
                write_tum(out[name], self.trajectory(name))
        return out


def read_states_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``states.csv`` back as arrays by column (t_ns int64, the rest float64)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(head):
        col = [r[j] for r in body]
        out[name] = np.array(col, np.int64) if name == "t_ns" else np.array(col, np.float64)
    return out


def _or_nan(a: np.ndarray | None, n: int) -> np.ndarray:
    return np.full(n, np.nan) if a is None else np.asarray(a, np.float64)


def _write_text(path: Path, text: str) -> None:
    from furrow.io.atomic import atomic_write_text

    try:
        atomic_write_text(path, text)
    except OSError as err:
        raise WriterError(f"{path}: cannot write ({err.strerror}); check the folder") from None
