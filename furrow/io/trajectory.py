"""Trajectories: the :class:`Trajectory` model and TUM / KITTI trajectory files.

TUM rows are ``t x y z qx qy qz qw`` (t in seconds, position in metres, Hamilton quaternion
with w last in the file); KITTI rows are the 12 numbers of the row-major 3x4 pose matrix
``T_world_body[:3, :4]`` and carry no time. Inside furrow quaternions are ``quat_wxyz``
and time is int64 nanoseconds (``t_ns``).

Writers write to a temporary file beside the target and rename it into place, so a reader
never sees a half-written file.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from furrow.errors import DataError, ReaderError, WriterError

__all__ = [
    "QUAT_NORM_TOL",
    "Trajectory",
    "read_kitti_trajectory",
    "read_trajectory",
    "read_tum",
    "write_json",
    "write_kitti_trajectory",
    "write_tum",
]

log = logging.getLogger(__name__)

QUAT_NORM_TOL = 1e-3
"""Largest accepted | ||q|| - 1 |; quaternions within it are renormalised, others rejected."""

_NS_PER_S = 1_000_000_000
_SPLIT = re.compile(r"[\s,]+")


@dataclass(frozen=True)
class Trajectory:
    """A timed sequence of poses T_world_body.

    Attributes:
        t_ns: (N,) int64 timestamps in nanoseconds, strictly increasing.
        position_xyz_m: (N, 3) body origin in the world frame, metres.
        quat_wxyz: (N, 4) unit quaternions (w, x, y, z) of R_world_body; stored normalised.

    Raises:
        DataError: on an empty trajectory, wrong shapes, non-finite values, quaternions whose
            norm is not 1 (within :data:`QUAT_NORM_TOL`), or time that does not increase.
    """

    t_ns: np.ndarray
    position_xyz_m: np.ndarray
    quat_wxyz: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns)
        if t.ndim != 1 or t.size == 0:
            raise DataError(f"trajectory: t_ns must be a non-empty 1-D array, got shape {t.shape}")
        if not np.issubdtype(t.dtype, np.integer):
            raise DataError(f"trajectory: t_ns must be int64 nanoseconds, got {t.dtype}")
        t = t.astype(np.int64)
        n = t.size
        p = np.array(self.position_xyz_m, dtype=np.float64)
        q = np.array(self.quat_wxyz, dtype=np.float64)
        if p.shape != (n, 3):
            raise DataError(f"trajectory: position_xyz_m has shape {p.shape}, expected ({n}, 3)")
        if q.shape != (n, 4):
            raise DataError(f"trajectory: quat_wxyz has shape {q.shape}, expected ({n}, 4)")
        for name, a in (("position_xyz_m", p), ("quat_wxyz", q)):
            bad = ~np.isfinite(a).all(axis=1)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise DataError(
                    f"trajectory: {name} has a non-finite value at pose {i}; drop or repair it"
                )
        norm = np.linalg.norm(q, axis=1)
        bad = np.abs(norm - 1.0) > QUAT_NORM_TOL
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(
                f"trajectory: quaternion of pose {i} has norm {norm[i]:.6g}, not 1; "
                "check the column order (TUM is t x y z qx qy qz qw)"
            )
        back = np.flatnonzero(np.diff(t) <= 0)
        if back.size:
            i = int(back[0]) + 1
            raise DataError(
                f"trajectory: timestamps must increase; pose {i} (t_ns={t[i]}) is not after "
                f"pose {i - 1} (t_ns={t[i - 1]}): sort the poses or drop duplicates"
            )
        # renormalise, but leave quaternions that are unit to rounding alone (exact round trips)
        off = np.abs(norm - 1.0) > 4 * np.finfo(np.float64).eps
        q[off] /= norm[off, None]
        for arr in (t, p, q):
            arr.setflags(write=False)
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(self, "position_xyz_m", p)
        object.__setattr__(self, "quat_wxyz", q)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @property
    def t_s(self) -> np.ndarray:
        """(N,) timestamps in seconds (float64; loses sub-microsecond precision past ~10^8 s)."""
        return self.t_ns / _NS_PER_S

    @property
    def rotation(self) -> Rotation:
        """The N orientations R_world_body as one scipy Rotation."""
        return Rotation.from_quat(self.quat_wxyz, scalar_first=True)

    @property
    def T_world_body(self) -> np.ndarray:  # noqa: N802
        """(N, 4, 4) homogeneous poses T_world_body."""
        T = np.zeros((len(self), 4, 4))
        T[:, :3, :3] = self.rotation.as_matrix()
        T[:, :3, 3] = self.position_xyz_m
        T[:, 3, 3] = 1.0
        return T

    @classmethod
    def from_matrices(cls, t_ns: Any, T_world_body: Any) -> Trajectory:  # noqa: N803
        """Build from (N,) int64 ns timestamps and (N, 4, 4) or (N, 3, 4) poses T_world_body.

        Raises:
            DataError: when the matrices have the wrong shape, are not finite, or their
                rotation part is not a rotation (orthonormality error > 1e-3).
        """
        T = np.asarray(T_world_body, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
            raise DataError(f"trajectory: poses have shape {T.shape}, expected (N, 4, 4)")
        if not np.isfinite(T).all():
            i = int(np.flatnonzero(~np.isfinite(T).reshape(len(T), -1).all(axis=1))[0])
            raise DataError(f"trajectory: pose {i} has a non-finite value; drop or repair it")
        R = T[:, :3, :3]
        ortho = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
        bad = (ortho > QUAT_NORM_TOL) | (det <= 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(
                f"trajectory: pose {i} has a rotation block that is not a rotation "
                f"(|R^T R - I| = {ortho[i]:.3g}, det = {det[i]:.3g})"
            )
        q = Rotation.from_matrix(R).as_quat(scalar_first=True)
        return cls(t_ns=np.asarray(t_ns), position_xyz_m=T[:, :3, 3], quat_wxyz=q)

    @classmethod
    def from_ground_truth(cls, truth: Any) -> Trajectory:
        """The poses of a :class:`furrow.streams.GroundTruth` (which must have positions and
        orientations)."""
        if truth.position_xyz_m is None or truth.quat_wxyz is None:
            raise DataError("ground truth has no poses (position_xyz_m and quat_wxyz are needed)")
        return cls(truth.t_ns, truth.position_xyz_m, truth.quat_wxyz)

    def select(self, index: Any) -> Trajectory:
        """The sub-trajectory at ``index`` (integer indices in increasing order, a slice or a
        boolean mask)."""
        return Trajectory(self.t_ns[index], self.position_xyz_m[index], self.quat_wxyz[index])

    def path_length_m(self) -> float:
        """Length of the polyline through the positions, metres."""
        return float(np.linalg.norm(np.diff(self.position_xyz_m, axis=0), axis=1).sum())


# ---------------------------------------------------------------------------------------
# text helpers


def _rows(path: Path, kind: str) -> Iterator[tuple[int, list[str]]]:
    """(1-based line number, tokens) of every non-blank, non-comment line."""
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ReaderError(f"{path}: cannot read {kind} trajectory ({err.strerror})") from err
    except UnicodeDecodeError as err:
        raise ReaderError(f"{path}: not a text file; a {kind} trajectory is plain text") from err
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        yield number, [tok for tok in _SPLIT.split(line) if tok]


def _parse_float(path: Path, number: int, tok: str) -> float:
    try:
        return float(tok)
    except ValueError:
        raise ReaderError(f"{path}: line {number}: {tok!r} is not a number") from None


def _seconds_to_ns(path: Path, number: int, tok: str) -> int:
    """Exact decimal seconds -> integer nanoseconds (rounded to the nearest ns)."""
    try:
        value = Decimal(tok)
    except InvalidOperation:
        raise ReaderError(f"{path}: line {number}: timestamp {tok!r} is not a number") from None
    if not value.is_finite():
        raise ReaderError(f"{path}: line {number}: timestamp {tok!r} is not finite")
    return int((value * _NS_PER_S).to_integral_value())


def _ns_to_seconds_text(t_ns: int) -> str:
    """Seconds with exactly 9 decimals, exact for any int64 nanosecond stamp."""
    sign = "-" if t_ns < 0 else ""
    s, ns = divmod(abs(int(t_ns)), _NS_PER_S)
    return f"{sign}{s}.{ns:09d}"


def _write_atomically(path: Path, text: str, kind: str) -> None:
    from furrow.io.atomic import atomic_write_text

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise WriterError(f"{path}: cannot write {kind} file ({err.strerror})") from err
    atomic_write_text(path, text)


def _fmt(x: float) -> str:
    return repr(float(x))  # shortest text that round-trips the float64 exactly


# ---------------------------------------------------------------------------------------
# TUM


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file (``t x y z qx qy qz qw`` per row; ``#`` comments allowed;
    whitespace or commas separate entries). Times are parsed exactly to the nanosecond.

    Raises:
        ReaderError: when the file is missing, a row does not have 8 entries, or an entry is
            not a number; DataError (wrapped as ReaderError with the file name) when the poses
            are invalid (non-unit quaternion, time not increasing).
    """
    path = Path(path)
    t_ns: list[int] = []
    values: list[list[float]] = []
    for number, toks in _rows(path, "TUM"):
        if len(toks) != 8:
            raise ReaderError(
                f"{path}: TUM trajectory files must have 8 entries per row "
                f"(line {number} has {len(toks)})"
            )
        t_ns.append(_seconds_to_ns(path, number, toks[0]))
        values.append([_parse_float(path, number, tok) for tok in toks[1:]])
    if not t_ns:
        raise ReaderError(f"{path}: the TUM trajectory file holds no poses")
    v = np.asarray(values)
    try:
        return Trajectory(np.asarray(t_ns, dtype=np.int64), v[:, :3], v[:, [6, 3, 4, 5]])
    except DataError as err:
        raise ReaderError(f"{path}: {err}") from err


def write_tum(path: str | Path, trajectory: Trajectory) -> None:
    """Write ``trajectory`` as a TUM file: t (s, 9 decimals, exact ns) x y z qx qy qz qw.

    Raises:
        WriterError: when the file cannot be written.
    """
    q = trajectory.quat_wxyz
    lines = ["# t x y z qx qy qz qw"]
    for t, p, qq in zip(trajectory.t_ns, trajectory.position_xyz_m, q, strict=True):
        nums = (*p, qq[1], qq[2], qq[3], qq[0])
        lines.append(" ".join([_ns_to_seconds_text(int(t)), *(_fmt(x) for x in nums)]))
    _write_atomically(Path(path), "\n".join(lines) + "\n", "TUM")


# ---------------------------------------------------------------------------------------
# KITTI


def read_kitti_trajectory(
    path: str | Path,
    t_ns: Any | None = None,
    *,
    times_path: str | Path | None = None,
    rate_hz: float | None = None,
) -> Trajectory:
    """Read a KITTI pose file (12 numbers per row: row-major 3x4 T_world_body).

    KITTI rows carry no time: give ``t_ns`` ((N,) int64 ns), or ``times_path`` (a KITTI
    ``times.txt``, one time in seconds per row), or ``rate_hz`` (pose ``i`` at ``i / rate_hz``
    s), or none of them, in which case pose ``i`` gets ``t = i`` seconds (the frame index).

    Raises:
        ReaderError: when the file is missing, a row does not have 12 numbers, the number of
            times differs from the number of poses, or the poses are invalid.
    """
    path = Path(path)
    rows: list[list[float]] = []
    for number, toks in _rows(path, "KITTI"):
        if len(toks) != 12:
            raise ReaderError(
                f"{path}: KITTI trajectory files must have 12 entries per row "
                f"(line {number} has {len(toks)})"
            )
        rows.append([_parse_float(path, number, tok) for tok in toks])
    if not rows:
        raise ReaderError(f"{path}: the KITTI trajectory file holds no poses")
    if t_ns is not None and times_path is not None:
        raise ReaderError(f"{path}: give either t_ns or times_path, not both")
    if times_path is not None:
        times_path = Path(times_path)
        t_ns = [_seconds_to_ns(times_path, n, toks[0]) for n, toks in _rows(times_path, "time")]
    if t_ns is None:
        rate = 1.0 if rate_hz is None else float(rate_hz)
        if not rate > 0:
            raise ReaderError(f"{path}: rate_hz must be positive, got {rate_hz}")
        t = np.round(np.arange(len(rows)) * (_NS_PER_S / rate)).astype(np.int64)
    else:
        t = np.asarray(t_ns)
        if t.shape != (len(rows),):
            src = times_path if times_path is not None else "t_ns"
            raise ReaderError(f"{path}: {t.size} timestamps ({src}) for {len(rows)} poses")
    T = np.asarray(rows).reshape(-1, 3, 4)
    try:
        return Trajectory.from_matrices(t, T)
    except DataError as err:
        raise ReaderError(f"{path}: {err}") from err


def write_kitti_trajectory(path: str | Path, trajectory: Trajectory) -> None:
    """Write the poses of ``trajectory`` as a KITTI pose file (12 numbers per row, no time;
    write ``trajectory.t_ns`` yourself if it is needed, e.g. as ``times.txt``).

    Raises:
        WriterError: when the file cannot be written.
    """
    T = trajectory.T_world_body[:, :3, :].reshape(-1, 12)
    text = "".join(" ".join(_fmt(x) for x in row) + "\n" for row in T)
    _write_atomically(Path(path), text, "KITTI")


def read_trajectory(
    path: str | Path,
    *,
    times_path: str | Path | None = None,
    kitti_rate_hz: float | None = None,
) -> Trajectory:
    """Read a TUM or KITTI trajectory file, told apart by the entries per row (8 or 12).

    ``times_path`` and ``kitti_rate_hz`` give the times of a KITTI file (see
    :func:`read_kitti_trajectory`); they are ignored for TUM files, which carry their own.

    Raises:
        ReaderError: when the file is neither, or cannot be read.
    """
    path = Path(path)
    first = next(_rows(path, "TUM or KITTI"), None)
    if first is None:
        raise ReaderError(f"{path}: the trajectory file holds no poses")
    number, toks = first
    if len(toks) == 8:
        return read_tum(path)
    if len(toks) == 12:
        return read_kitti_trajectory(path, times_path=times_path, rate_hz=kitti_rate_hz)
    raise ReaderError(
        f"{path}: line {number} has {len(toks)} entries; a trajectory file is TUM "
        "(8 per row: t x y z qx qy qz qw) or KITTI (12 per row: a 3x4 pose matrix)"
    )


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented JSON (atomically), e.g. the ``as_dict()`` of a metrics result.

    Raises:
        WriterError: when the file cannot be written or ``data`` is not JSON-serialisable.
    """
    try:
        text = json.dumps(data, indent=2, allow_nan=True) + "\n"
    except (TypeError, ValueError) as err:
        raise WriterError(f"{path}: cannot encode the metrics as JSON ({err})") from err
    _write_atomically(Path(path), text, "JSON")
