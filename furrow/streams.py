"""The Run data model: one logged field run as typed streams in SI units.

Timestamps are ``t_ns``: int64 nanoseconds since the epoch of the log. Each stream checks
itself on construction (finite values, consistent shapes, strictly increasing timestamps) and
raises :class:`~furrow.errors.DataError` naming the stream and the first bad sample.

Frames follow REP-103: world ENU z-up, body x forward / y left / z up, camera optical
x right / y down / z forward. Quaternions are ``quat_wxyz``. Wheel order: 1 front-left,
2 rear-left, 3 front-right, 4 rear-right.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from furrow.errors import DataError

__all__ = [
    "NAVSAT_STATUS",
    "GnssData",
    "GroundTruth",
    "ImuData",
    "Run",
    "StereoCalibration",
    "StereoSequence",
    "WheelData",
    "WheelOdometry",
]


def _times(name: str, t_ns: Any) -> np.ndarray:
    t = np.asarray(t_ns)
    if t.ndim != 1:
        raise DataError(f"{name}: t_ns must be 1-D, got shape {t.shape}")
    if t.size == 0:
        raise DataError(f"{name}: the stream is empty; check the topic or file holds samples")
    if not np.issubdtype(t.dtype, np.integer):
        raise DataError(f"{name}: t_ns must be int64 nanoseconds, got {t.dtype}")
    t = t.astype(np.int64, copy=False)
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise DataError(
            f"{name}: timestamps must increase; sample {i} (t_ns={t[i]}) is not after "
            f"sample {i - 1} (t_ns={t[i - 1]}): sort the log or drop duplicated samples"
        )
    jump = np.flatnonzero(dt > MAX_GAP_NS)
    if jump.size:
        i = int(jump[0]) + 1
        raise DataError(
            f"{name}: timestamps jump by {(t[i] - t[i - 1]) / 3.6e12:.2f} h between samples "
            f"{i - 1} and {i} (a clock jump?); fix the log's clock or split it there"
        )
    return t


MAX_GAP_NS = 3_600 * 10**9
"""A gap longer than an hour within one stream is a clock jump, not a pause."""


def _values(name: str, field_name: str, a: Any, n: int, shape: tuple[int, ...]) -> np.ndarray:
    """Check ``a`` has shape (n, *shape) (``-1`` in shape matches any) and is finite."""
    arr = np.asarray(a, dtype=np.float64)
    want = (n, *shape)
    if arr.ndim != len(want) or any(w not in (-1, s) for w, s in zip(want, arr.shape, strict=True)):
        raise DataError(f"{name}: {field_name} has shape {arr.shape}, expected {want}")
    finite = np.isfinite(arr.reshape(n, -1)).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise DataError(
            f"{name}: {field_name} has a non-finite value (NaN or inf) at sample {i}; "
            "drop or repair that sample"
        )
    return arr


def _ints(name: str, field_name: str, a: Any, n: int) -> np.ndarray:
    """Check ``a`` is (n,) whole numbers; as int64."""
    arr = np.asarray(a)
    if arr.shape != (n,):
        raise DataError(f"{name}: {field_name} has shape {arr.shape}, expected ({n},)")
    if arr.dtype.kind not in "iub":
        f = np.asarray(arr, np.float64)
        if not (np.isfinite(f) & (f == np.round(f))).all():
            raise DataError(f"{name}: {field_name} must hold whole numbers")
    return arr.astype(np.int64)


@dataclass(frozen=True)
class WheelData:
    """Wheel encoders and motor currents.

    ``omega_rad_s`` is (N, 4) in the wheel order FL, RL, FR, RR, or (N, 2) per side
    (left, right) for logs that only give side speeds. ``current_a`` is (N, 4) per wheel or
    (N, 2) per side, or None.
    """

    t_ns: np.ndarray
    omega_rad_s: np.ndarray
    current_a: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _times("wheels", self.t_ns)
        object.__setattr__(self, "t_ns", t)
        om = _values("wheels", "omega_rad_s", self.omega_rad_s, t.size, (-1,))
        if om.shape[1] not in (2, 4):
            raise DataError(
                f"wheels: omega_rad_s needs 2 (per side) or 4 columns, has {om.shape[1]}"
            )
        object.__setattr__(self, "omega_rad_s", om)
        if self.current_a is not None:
            cur = _values("wheels", "current_a", self.current_a, t.size, (-1,))
            if cur.shape[1] not in (2, 4):
                raise DataError(f"wheels: current_a needs 2 or 4 columns, has {cur.shape[1]}")
            object.__setattr__(self, "current_a", cur)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def side_omega_rad_s(self) -> np.ndarray:
        """(N, 2) mean wheel rate of the left and right sides in rad/s."""
        om = self.omega_rad_s
        return om if om.shape[1] == 2 else np.column_stack([om[:, :2].mean(1), om[:, 2:].mean(1)])

    def mean_omega_rad_s(self) -> np.ndarray:
        """(N,) mean rate over all wheels in rad/s (the paper's vehicle-level omega)."""
        return self.omega_rad_s.mean(axis=1)


@dataclass(frozen=True)
class ImuData:
    """IMU samples in the IMU frame: gyro rad/s, accelerometer m/s^2 (gravity included,
    +9.8 on z when level), optional orientation ``quat_wxyz`` (world from IMU) and its
    covariance ``orientation_cov`` (N, 3, 3) in rad^2 about the IMU's x, y, z axes, as the
    log reports it (sensor_msgs/Imu ``orientation_covariance``; None when the log gives no
    orientation or an unknown covariance, ROS's all-zero matrix)."""

    t_ns: np.ndarray
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray
    quat_wxyz: np.ndarray | None = None
    orientation_cov: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _times("imu", self.t_ns)
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(
            self, "gyro_rad_s", _values("imu", "gyro_rad_s", self.gyro_rad_s, t.size, (3,))
        )
        object.__setattr__(
            self, "accel_m_s2", _values("imu", "accel_m_s2", self.accel_m_s2, t.size, (3,))
        )
        if self.quat_wxyz is not None:
            q = _values("imu", "quat_wxyz", self.quat_wxyz, t.size, (4,))
            norm = np.linalg.norm(q, axis=1)
            if np.any(np.abs(norm - 1.0) > 1e-3):
                i = int(np.flatnonzero(np.abs(norm - 1.0) > 1e-3)[0])
                raise DataError(
                    f"imu: quat_wxyz at sample {i} is not a unit quaternion (norm {norm[i]:.4f})"
                )
            if np.any(np.abs(norm - 1.0) > 1e-12):  # leave unit quaternions bit-exact
                q = q / norm[:, None]
            object.__setattr__(self, "quat_wxyz", q)
        if self.orientation_cov is not None:
            if self.quat_wxyz is None:
                raise DataError("imu: orientation_cov is given without an orientation (quat_wxyz)")
            c = _values("imu", "orientation_cov", self.orientation_cov, t.size, (3, 3))
            d = np.diagonal(c, axis1=1, axis2=2)
            if np.any(d < 0):
                i = int(np.flatnonzero(np.any(d < 0, axis=1))[0])
                raise DataError(
                    f"imu: orientation_cov at sample {i} has a negative variance; give None "
                    "for an unknown covariance"
                )
            object.__setattr__(self, "orientation_cov", c)

    def __len__(self) -> int:
        return int(self.t_ns.size)


NAVSAT_STATUS: dict[str, int] = {"no_fix": -1, "fix": 0, "sbas_fix": 1, "gbas_fix": 2}
"""sensor_msgs/NavSatStatus.status by name (GnssData.status)."""


@dataclass(frozen=True)
class GnssData:
    """GNSS fixes as local ENU positions (m) about ``origin_lla`` (deg, deg, m).

    What the receiver said of each fix, where the source has it (None otherwise, e.g. a CSV):
    ``status`` (N,) int, sensor_msgs/NavSatStatus: -1 no fix, 0 FIX (unaugmented), 1 SBAS_FIX,
    2 GBAS_FIX (RTK and other ground-based augmentation); ``service`` (N,) int, its bit mask
    of constellations (1 GPS, 2 GLONASS, 4 COMPASS, 8 GALILEO); ``cov_type`` (N,) int,
    NavSatFix.position_covariance_type: 0 UNKNOWN, 1 APPROXIMATED, 2 DIAGONAL_KNOWN, 3 KNOWN.
    """

    t_ns: np.ndarray
    position_enu_m: np.ndarray
    cov_3x3: np.ndarray
    origin_lla: tuple[float, float, float]
    status: np.ndarray | None = None
    service: np.ndarray | None = None
    cov_type: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _times("gnss", self.t_ns)
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(
            self,
            "position_enu_m",
            _values("gnss", "position_enu_m", self.position_enu_m, t.size, (3,)),
        )
        object.__setattr__(
            self, "cov_3x3", _values("gnss", "cov_3x3", self.cov_3x3, t.size, (3, 3))
        )
        for name in ("status", "service", "cov_type"):
            a = getattr(self, name)
            if a is not None:
                object.__setattr__(self, name, _ints("gnss", name, a, t.size))

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def subset(self, keep: np.ndarray) -> GnssData:
        """The fixes selected by ``keep`` (a boolean mask or indices), every field kept."""
        per_fix = ("t_ns", "position_enu_m", "cov_3x3", "status", "service", "cov_type")
        cut = {k: None if getattr(self, k) is None else getattr(self, k)[keep] for k in per_fix}
        return GnssData(origin_lla=self.origin_lla, **cut)


@dataclass(frozen=True)
class WheelOdometry:
    """Odometry from the vehicle's own controller (nav_msgs/Odometry): body-frame forward
    speed (m/s) and yaw rate (rad/s), and the controller's integrated pose when it has one."""

    t_ns: np.ndarray
    v_forward_m_s: np.ndarray
    yaw_rate_rad_s: np.ndarray
    position_xyz_m: np.ndarray | None = None
    quat_wxyz: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _times("wheel_odom", self.t_ns)
        n = t.size
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(
            self, "v_forward_m_s", _values("wheel_odom", "v_forward_m_s", self.v_forward_m_s, n, ())
        )
        object.__setattr__(
            self,
            "yaw_rate_rad_s",
            _values("wheel_odom", "yaw_rate_rad_s", self.yaw_rate_rad_s, n, ()),
        )
        if self.position_xyz_m is not None:
            object.__setattr__(
                self,
                "position_xyz_m",
                _values("wheel_odom", "position_xyz_m", self.position_xyz_m, n, (3,)),
            )
        if self.quat_wxyz is not None:
            object.__setattr__(
                self, "quat_wxyz", _values("wheel_odom", "quat_wxyz", self.quat_wxyz, n, (4,))
            )

    def __len__(self) -> int:
        return int(self.t_ns.size)


@dataclass(frozen=True)
class StereoCalibration:
    """Rectified stereo pair: shared pinhole intrinsics (px) and baseline (m).

    ``rectified`` is False when the raw images still need rectification; then ``K_left``,
    ``D_left``, ``K_right``, ``D_right``, ``R`` and ``T`` (right from left) describe the rig.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    width: int
    height: int
    rectified: bool = True
    K_left: np.ndarray | None = None
    D_left: np.ndarray | None = None
    K_right: np.ndarray | None = None
    D_right: np.ndarray | None = None
    R: np.ndarray | None = None
    T: np.ndarray | None = None

    def __post_init__(self) -> None:
        vals = [self.fx, self.fy, self.cx, self.cy, self.baseline_m]
        if not all(np.isfinite(vals)) or self.fx <= 0 or self.fy <= 0 or self.baseline_m <= 0:
            raise DataError(
                f"stereo: calibration must have positive finite fx, fy and baseline, got "
                f"fx={self.fx}, fy={self.fy}, baseline={self.baseline_m}"
            )

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        """3x3 intrinsic matrix of the rectified left camera."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class StereoSequence:
    """Stereo pairs decoded lazily, one at a time.

    ``load(i)`` returns ``(left, right)`` uint8 arrays: (H, W) grey or (H, W, 3) RGB.
    Iterating yields ``(t_ns, left, right)``; memory does not grow with the run's length.
    """

    t_ns: np.ndarray
    calibration: StereoCalibration
    load: Callable[[int], tuple[np.ndarray, np.ndarray]] = field(repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_ns", _times("stereo", self.t_ns))

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def pair(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Decode stereo pair ``i``: (left, right) uint8 images.

        Raises:
            DataError: an image's size is not the calibration's (``width`` x ``height``).
        """
        if not 0 <= i < len(self):
            raise IndexError(f"stereo pair {i} out of range 0..{len(self) - 1}")
        return self._checked(i, *self.load(i))

    def _checked(
        self, i: int, left: np.ndarray, right: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        c = self.calibration
        for side, img in (("left", left), ("right", right)):
            if img.shape[:2] != (c.height, c.width):
                raise DataError(
                    f"stereo: {side} image {i} is {img.shape[1]}x{img.shape[0]}, the calibration "
                    f"(and the stream) {c.width}x{c.height}; every image must have one size"
                )
        return left, right

    def __iter__(self) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        for i in range(len(self)):
            left, right = self._checked(i, *self.load(i))
            yield int(self.t_ns[i]), left, right


@dataclass(frozen=True)
class GroundTruth:
    """Optional truth: poses T_world_body as position + quat_wxyz, and per-sample columns
    (``slip``, ``label``, ...) on the pose timestamps. ``slip`` is the travel reduction
    (ASABE S296, against the zero-condition rolling radius r0: what the graph's latent slip
    estimates); a simulated run also has ``extra["travel_reduction"]`` (the same) and
    ``extra["slip_eq22"]`` (the paper's Eq. 22, against the undeformed radius)."""

    t_ns: np.ndarray
    position_xyz_m: np.ndarray | None = None
    quat_wxyz: np.ndarray | None = None
    slip: np.ndarray | None = None
    labels: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = _times("ground_truth", self.t_ns)
        object.__setattr__(self, "t_ns", t)
        if self.position_xyz_m is not None:
            object.__setattr__(
                self,
                "position_xyz_m",
                _values("ground_truth", "position_xyz_m", self.position_xyz_m, t.size, (3,)),
            )
        if self.quat_wxyz is not None:
            object.__setattr__(
                self,
                "quat_wxyz",
                _values("ground_truth", "quat_wxyz", self.quat_wxyz, t.size, (4,)),
            )
        if self.slip is not None:
            object.__setattr__(self, "slip", _values("ground_truth", "slip", self.slip, t.size, ()))
        if self.labels is not None:
            lab = np.asarray(self.labels)
            if lab.shape != (t.size,):
                raise DataError(f"ground_truth: labels has shape {lab.shape}, expected ({t.size},)")
            object.__setattr__(self, "labels", lab)


STREAMS = ("wheels", "imu", "stereo", "gnss", "wheel_odom", "ground_truth")


@dataclass(frozen=True)
class Run:
    """One field run: whichever streams the log has, and where it came from.

    ``label`` is a run-level terrain label for single-terrain logs (e.g. the Vulpi CSVs).
    """

    name: str
    source: Path | None = None
    wheels: WheelData | None = None
    imu: ImuData | None = None
    stereo: StereoSequence | None = None
    gnss: GnssData | None = None
    wheel_odom: WheelOdometry | None = None
    ground_truth: GroundTruth | None = None
    label: str | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if all(getattr(self, s) is None for s in STREAMS):
            where = f" ({self.source})" if self.source else ""
            raise DataError(
                f"run {self.name!r}{where} is empty: it has none of {', '.join(STREAMS)}"
            )

    def streams(self) -> dict[str, Any]:
        """The streams the run has, by name."""
        return {s: getattr(self, s) for s in STREAMS if getattr(self, s) is not None}

    def time_span_ns(self) -> tuple[int, int]:
        """(first, last) timestamp over all streams, in ns."""
        ts = [s.t_ns for s in self.streams().values()]
        return int(min(t[0] for t in ts)), int(max(t[-1] for t in ts))
