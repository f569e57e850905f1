"""ROS bags through rosbags' AnyReader: ROS1 .bag, ROS2 sqlite3 folders and .mcap.

No ROS installation is needed. ROS1 bags are read with the ROS1 Noetic typestore (their
``std_msgs/Header`` has ``seq``), ROS2 bags without embedded definitions with the ROS2 Humble
typestore. Streams and their message types:

==============  ==========================================  ==============================
stream          message type                                Run field
==============  ==========================================  ==============================
imu             sensor_msgs/Imu                             ``Run.imu`` (ImuData)
wheels          sensor_msgs/JointState (velocity, effort)   ``Run.wheels`` (WheelData)
wheel_odom      nav_msgs/Odometry                           ``Run.wheel_odom``
gnss            sensor_msgs/NavSatFix                       ``Run.gnss`` (local ENU)
left_image      sensor_msgs/Image or CompressedImage        ``Run.stereo`` (lazy pairs)
right_image     sensor_msgs/Image or CompressedImage
left_info       sensor_msgs/CameraInfo                      ``Run.stereo.calibration``
right_info      sensor_msgs/CameraInfo
==============  ==========================================  ==============================

Topics come from ``config.sensors.topics``; a stream left unset is found by message type
(cameras by "left"/"right" in the topic name; :data:`DEFAULT_TOPICS` breaks ties). Timestamps
are the header stamps in ns (the bag's receive time where a stamp is zero). Identical
duplicated messages (same stamp and payload) are dropped with a warning; a stamp that goes
backwards is a :class:`~furrow.errors.DataError` naming the topic and the sample.

GNSS fixes (status >= 0) become local ENU about, in order of precedence,
``config.map.geodetic_origin_lla``, the origin furrow's bag writer stores on
``<gnss topic>/enu_origin``, or the first valid fix. The JointState joints are matched by
``config.sensors.wheel_joint_names`` (order FL, RL, FR, RR), or per side by
:data:`SIDE_JOINT_NAMES`. Stereo pairs are matched by header stamp and decoded lazily
(:class:`BagImageLoader`); the calibration comes from the two CameraInfo topics, else from
``config.sensors.stereo``. A ``ground_truth.csv`` beside the bag becomes ``Run.ground_truth``.
"""

from __future__ import annotations

import functools
import logging
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from furrow.config import FurrowConfig, StereoCalibrationConfig, TopicConfig
from furrow.errors import DataError, ReaderError
from furrow.io.geodesy import lla_to_enu
from furrow.streams import (
    GnssData,
    ImuData,
    Run,
    StereoCalibration,
    StereoSequence,
    WheelData,
    WheelOdometry,
)

__all__ = [
    "DEFAULT_TOPICS",
    "ENU_ORIGIN_SUFFIX",
    "IMAGE_TYPES",
    "SIDE_JOINT_NAMES",
    "STREAM_MSGTYPES",
    "STREAM_USES",
    "BagImageLoader",
    "BagSource",
    "RosbagReader",
    "TopicResolution",
    "bag_topics",
    "calibration_from_infos",
    "corrupt_error",
    "decode_image",
    "deserialize",
    "guarded_messages",
    "locate_bag",
    "open_bag",
    "resolve_topics",
    "rosbags_errors",
    "typestore_for",
]

log = logging.getLogger(__name__)

IMU = "sensor_msgs/msg/Imu"
JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
NAV_SAT_FIX = "sensor_msgs/msg/NavSatFix"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)

DEFAULT_TOPICS: dict[str, str] = {
    "imu": "/imu/data",
    "wheels": "/joint_states",
    "wheel_odom": "/odom",
    "gnss": "/fix",
    "left_image": "/stereo/left/image_rect_color/compressed",
    "right_image": "/stereo/right/image_rect/compressed",
    "left_info": "/stereo/left/camera_info",
    "right_info": "/stereo/right/camera_info",
}
"""Topic per stream written by :mod:`furrow.io.bagwriter` and preferred by auto-detection
when a bag has several candidates of the right type."""

STREAM_MSGTYPES: dict[str, tuple[str, ...]] = {
    "imu": (IMU,),
    "wheels": (JOINT_STATE,),
    "wheel_odom": (ODOMETRY,),
    "gnss": (NAV_SAT_FIX,),
    "left_image": IMAGE_TYPES,
    "right_image": IMAGE_TYPES,
    "left_info": (CAMERA_INFO,),
    "right_info": (CAMERA_INFO,),
}
"""Accepted message types per stream (the keys are the fields of TopicConfig)."""

STREAM_USES: dict[str, str] = {
    "imu": "roll/pitch, yaw rate, vibration a_z",
    "wheels": "omega*r for slip, current for f_r",
    "wheel_odom": "speed, yaw rate (no encoders)",
    "gnss": "position factors (local ENU)",
    "left_image": "stereo VO, patch colour/geometry",
    "right_image": "stereo VO, patch geometry",
    "left_info": "calibration: intrinsics",
    "right_info": "calibration: baseline",
    "gnss_origin": "origin of the local ENU frame",
}
"""What furrow uses each stream for (shown by ``furrow inspect``)."""

ENU_ORIGIN_SUFFIX = "/enu_origin"
"""A NavSatFix topic ``<gnss topic>/enu_origin`` holds the geodetic origin of the run's local
ENU frame (one message; written by furrow's bag writer). Without it the origin is the first
valid fix; ``config.map.geodetic_origin_lla`` overrides both."""

SIDE_JOINT_NAMES = ("left_wheel", "right_wheel")
"""JointState names of per-side wheel data (2 columns), used when the four joints of
``config.sensors.wheel_joint_names`` are absent."""

_BAG_SUFFIXES = (".bag", ".mcap")
GROUND_TRUTH_FILE = "ground_truth.csv"
"""Same name as furrow.io.ground_truth.GROUND_TRUTH_FILE, which is imported only when the
file is there (it pulls in pandas, slow to import)."""


@functools.cache
def typestore_for(ros1: bool) -> Any:
    """The rosbags typestore for ROS1 (Noetic) or ROS2 (Humble) messages."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def rosbags_errors() -> tuple[type[BaseException], ...]:
    """Exceptions the rosbags layer raises on truncated or corrupt input."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        SerdeError,
        TypesysError,
        struct.error,
        EOFError,
        OSError,
        ValueError,
        KeyError,
        IndexError,
        RuntimeError,  # lz4 / zstd decompression of a cut chunk
    )


def corrupt_error(path: Path, err: BaseException) -> ReaderError:
    """The one-line ReaderError for a bag that rosbags cannot read."""
    detail = (str(err).strip().splitlines() or [type(err).__name__])[0]
    return ReaderError(f"{path}: cannot read the bag ({detail}); it may be truncated or corrupt")


def guarded_messages(messages: Iterator[Any], path: Path) -> Iterator[Any]:
    """Pass rosbags' message tuples through, turning its errors into a ReaderError (errors
    raised by the consumer's own code are not touched)."""
    it = iter(messages)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except rosbags_errors() as err:
            raise corrupt_error(path, err) from None
        yield item


def deserialize(reader: Any, raw: bytes | memoryview, msgtype: str, path: Path) -> Any:
    """``reader.deserialize`` with rosbags' errors as a ReaderError."""
    try:
        return reader.deserialize(raw, msgtype)
    except rosbags_errors() as err:
        raise corrupt_error(path, err) from None


# --------------------------------------------------------------------------- locating bags


@dataclass(frozen=True)
class BagSource:
    """Where a bag is: ``bag`` is what AnyReader opens (a .bag or .mcap file, or a ROS2 folder
    with metadata.yaml); ``ground_truth`` is a ``ground_truth.csv`` beside it, if any."""

    bag: Path
    ros1: bool
    name: str
    ground_truth: Path | None = None

    @property
    def kind(self) -> str:
        """ "ros1", "ros2-mcap" or "ros2-sqlite3"."""
        if self.ros1:
            return "ros1"
        if self.bag.suffix == ".mcap" or any(self.bag.glob("*.mcap")):
            return "ros2-mcap"
        return "ros2-sqlite3"


def _bags_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in _BAG_SUFFIXES)


def locate_bag(path: str | Path) -> BagSource:
    """Find the bag at ``path``: a .bag/.mcap file, a ROS2 bag folder (metadata.yaml), a
    .db3 file inside one, or a folder holding exactly one .bag/.mcap (``furrow simulate``
    output: ``DIR/run.mcap`` beside ``DIR/ground_truth.csv``).

    Raises:
        ReaderError: the path is missing or holds no bag, or several.
    """
    p = Path(path)
    if not p.exists():
        raise ReaderError(f"{p}: no such file or folder; check the path")
    if p.is_file() and p.suffix == ".db3":
        if not (p.parent / "metadata.yaml").is_file():
            raise ReaderError(f"{p}: a ROS2 .db3 needs metadata.yaml beside it; give the folder")
        p = p.parent
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            bag, folder = p, p
        else:
            bags = _bags_in(p)
            db3 = sorted(p.glob("*.db3"))
            if db3 and not bags:
                raise ReaderError(
                    f"{p}: a ROS2 bag folder needs its metadata.yaml (it holds {db3[0].name}); "
                    "restore it, or rebuild it with `ros2 bag reindex`"
                )
            if len(bags) != 1:
                found = ", ".join(b.name for b in bags) or "none"
                raise ReaderError(
                    f"{p}: a bag folder needs metadata.yaml or exactly one .bag/.mcap file "
                    f"(found: {found}); give the bag's path"
                )
            bag, folder = bags[0], p
    elif p.suffix in _BAG_SUFFIXES:
        bag, folder = p, p.parent
    else:
        raise ReaderError(f"{p}: not a ROS bag (.bag, .mcap, or a ROS2 folder with metadata.yaml)")
    truth = folder / GROUND_TRUTH_FILE
    name = p.stem if p.is_file() else p.name
    return BagSource(
        bag=bag,
        ros1=bag.suffix == ".bag",
        name=name,
        ground_truth=truth if truth.is_file() else None,
    )


def open_bag(src: BagSource) -> Any:
    """An opened rosbags ``AnyReader`` on ``src`` (use as a context manager or close it).

    Raises:
        ReaderError: the bag is truncated, corrupt or not a bag.
    """
    from rosbags.highlevel import AnyReader

    reader = AnyReader([src.bag], default_typestore=typestore_for(src.ros1))
    try:
        reader.open()
    except rosbags_errors() as err:
        raise corrupt_error(src.bag, err) from None
    return reader


def bag_topics(reader: Any) -> dict[str, str | None]:
    """Topic -> message type of an opened AnyReader (None for a topic with mixed types)."""
    return {name: info.msgtype for name, info in reader.topics.items()}


def _topic_list(topics: dict[str, str | None]) -> str:
    return ", ".join(f"{t} [{ty}]" for t, ty in sorted(topics.items())) or "none"


# --------------------------------------------------------------------------- topic resolution


@dataclass(frozen=True)
class TopicResolution:
    """The topic chosen per stream, and the problems that stop a read (one line each)."""

    topics: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def stream_of(self, topic: str) -> list[str]:
        """The streams read from ``topic``."""
        return [s for s, t in self.topics.items() if t == topic]


def _side(topic: str) -> str | None:
    low = topic.lower()
    left, right = "left" in low, "right" in low
    return "left" if left and not right else "right" if right and not left else None


def _pick_info(cands: list[str], image_topic: str | None) -> list[str]:
    """Camera-info candidates narrowed to those in the image topic's namespace."""
    if image_topic is None or len(cands) < 2:
        return cands
    near = [c for c in cands if image_topic.startswith(c.rsplit("/", 1)[0] + "/")]
    return near or cands


def resolve_topics(
    bag: Path, topics: dict[str, str | None], wanted: TopicConfig
) -> TopicResolution:
    """Choose the topic of each stream in a bag holding ``topics`` (topic -> message type).

    A configured topic must exist and carry an accepted type; an unset one is found by type
    (cameras by "left"/"right" in the name; the default topic wins a tie). Problems are
    collected, not raised, so that ``furrow inspect`` can show them.
    """
    res = TopicResolution()
    for stream, types in STREAM_MSGTYPES.items():
        configured = getattr(wanted, stream)
        key = f"sensors.topics.{stream}"
        if configured is not None:
            if configured not in topics:
                res.problems.append(
                    f"{bag}: topic {configured} ({key}) is not in the bag; "
                    f"its topics: {_topic_list(topics)}"
                )
            elif topics[configured] not in types:
                res.problems.append(
                    f"{bag}: topic {configured} ({key}) carries {topics[configured]}, "
                    f"but {stream} needs {' or '.join(types)}; set {key} to a topic of that type"
                )
            else:
                res.topics[stream] = configured
            continue
        cands = sorted(
            t for t, ty in topics.items() if ty in types and not t.endswith(ENU_ORIGIN_SUFFIX)
        )
        if stream.endswith(("_image", "_info")):
            side = stream.split("_")[0]
            cands = [t for t in cands if _side(t) == side]
            if stream.endswith("_info"):
                cands = _pick_info(cands, res.topics.get(f"{side}_image"))
        if not cands:
            continue
        if len(cands) == 1:
            res.topics[stream] = cands[0]
        elif DEFAULT_TOPICS[stream] in cands:
            res.topics[stream] = DEFAULT_TOPICS[stream]
        else:
            res.problems.append(
                f"{bag}: several {' / '.join(types)} topics could be the {stream} stream: "
                f"{', '.join(cands)}; set {key} in the config to one of them"
            )
    if "gnss" in res.topics:
        origin = res.topics["gnss"] + ENU_ORIGIN_SUFFIX
        if topics.get(origin) == NAV_SAT_FIX:
            res.topics["gnss_origin"] = origin
    images = [s for s in ("left_image", "right_image") if s in res.topics]
    if len(images) == 1:
        missing = "right_image" if images[0] == "left_image" else "left_image"
        res.notes.append(
            f"only {images[0]} found ({res.topics[images[0]]}); set sensors.topics.{missing} "
            "for stereo; no stereo stream is read"
        )
        for s in (images[0], images[0].replace("_image", "_info")):
            res.topics.pop(s, None)
    elif not images:
        for s in ("left_info", "right_info"):
            res.topics.pop(s, None)
    return res


# --------------------------------------------------------------------------- message helpers


def _stamp_ns(msg: Any, bag_t_ns: int) -> int:
    header = getattr(msg, "header", None)
    if header is None:  # a vendor message without a header: the bag time
        return int(bag_t_ns)
    st = header.stamp
    t = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    return t if t != 0 else int(bag_t_ns)


def _raw_stamp_ns(raw: bytes | memoryview, ros1: bool, bag_t_ns: int) -> int:
    """Header stamp straight from the serialized bytes of a message that starts with a
    std_msgs/Header (ROS1: seq, sec, nsec; CDR: 4-byte encapsulation, sec, nanosec)."""
    if ros1:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    else:
        endian = "<" if raw[1] & 1 else ">"
        sec, nsec = struct.unpack_from(endian + "iI", raw, 4)
    t = int(sec) * 1_000_000_000 + int(nsec)
    return t if t != 0 else int(bag_t_ns)


def _payload(raw: bytes | memoryview, ros1: bool) -> bytes:
    """Message bytes without the ROS1 header ``seq`` (which differs between duplicates)."""
    return bytes(raw[4:]) if ros1 else bytes(raw)


def decode_image(msg: Any, msgtype: str, topic: str) -> np.ndarray:
    """A sensor_msgs/Image or CompressedImage as uint8: (H, W, 3) RGB or (H, W) grey.

    Raises:
        ReaderError: an encoding furrow does not handle (only 8-bit mono, RGB, BGR, RGBA,
            BGRA), or data that does not decode.
    """
    import cv2

    if msgtype == COMPRESSED_IMAGE:
        buf = np.frombuffer(msg.data, dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if img is None:
            raise ReaderError(f"{topic}: a CompressedImage ({msg.format!r}) does not decode")
        if img.dtype != np.uint8:
            raise ReaderError(f"{topic}: compressed images must be 8-bit, got {img.dtype}")
        if img.ndim == 3:
            code = cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB
            img = cv2.cvtColor(img, code)
        return img
    enc = msg.encoding.lower()
    channels = {"mono8": 1, "8uc1": 1, "rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4}
    if enc not in channels:
        raise ReaderError(
            f"{topic}: image encoding {msg.encoding!r} is not supported; "
            "furrow reads mono8, rgb8, bgr8, rgba8 and bgra8"
        )
    h, w, c = int(msg.height), int(msg.width), channels[enc]
    step = int(msg.step) or w * c
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < h * step:
        raise ReaderError(f"{topic}: image data has {data.size} bytes, expected {h * step}")
    rows = data[: h * step].reshape(h, step)[:, : w * c]
    if c == 1:
        return rows.reshape(h, w).copy()
    img = rows.reshape(h, w, c)
    if enc in ("bgr8", "8uc3", "bgra8"):
        img = img[..., 2::-1]
    return np.ascontiguousarray(img[..., :3])


def _camera_field(msg: Any, name: str) -> np.ndarray:
    """CameraInfo K/D/R/P: ROS1 spells them upper case, ROS2 lower case."""
    val = getattr(msg, name, None)
    if val is None:
        val = getattr(msg, name.lower())
    return np.asarray(val, dtype=np.float64)


def calibration_from_infos(
    left: Any, right: Any, image_topic: str, left_topic: str, right_topic: str
) -> StereoCalibration:
    """StereoCalibration from the left and right CameraInfo (rectified P matrices).

    fx, fy, cx, cy come from the left P; the baseline from the right P: P[0,3] = -fx * B.

    Raises:
        ReaderError: the right P carries no baseline.
    """
    P_l = _camera_field(left, "P").reshape(3, 4)
    P_r = _camera_field(right, "P").reshape(3, 4)
    if P_l[0, 0] <= 0:  # unrectified driver: only K is filled in
        P_l = np.column_stack([_camera_field(left, "K").reshape(3, 3), np.zeros(3)])
    fx, fy, cx, cy = P_l[0, 0], P_l[1, 1], P_l[0, 2], P_l[1, 2]
    if not (np.isfinite(fx) and fx > 0 and np.isfinite(fy) and fy > 0):
        raise ReaderError(
            f"{left_topic}: CameraInfo has fx = {fx:g}, fy = {fy:g} (K and P); the camera is "
            "not calibrated: give a calibrated CameraInfo or sensors.stereo"
        )
    if P_r[0, 0] <= 0 or P_r[0, 3] >= 0:
        raise ReaderError(
            f"{right_topic}: CameraInfo P[0,3] must be -fx*baseline (< 0), got P = "
            f"{P_r.ravel().tolist()}; give a stereo-calibrated CameraInfo or sensors.stereo"
        )
    baseline = -P_r[0, 3] / P_r[0, 0]
    D_l, D_r = _camera_field(left, "D"), _camera_field(right, "D")
    rectified = "rect" in image_topic.lower() or not (np.any(D_l) or np.any(D_r))
    kwargs: dict[str, Any] = {}
    if not rectified:
        R_l = _camera_field(left, "R").reshape(3, 3)
        R_r = _camera_field(right, "R").reshape(3, 3)
        # rectified right = rectified left shifted by B along x: x_r = R_r^T (R_l x_l - B e_x)
        kwargs = {
            "K_left": _camera_field(left, "K").reshape(3, 3),
            "D_left": D_l,
            "K_right": _camera_field(right, "K").reshape(3, 3),
            "D_right": D_r,
            "R": R_r.T @ R_l,
            "T": -R_r.T @ np.array([baseline, 0.0, 0.0]),
        }
    try:
        return StereoCalibration(
            fx=float(fx),
            fy=float(fy),
            cx=float(cx),
            cy=float(cy),
            baseline_m=float(baseline),
            width=int(left.width),
            height=int(left.height),
            rectified=rectified,
            **kwargs,
        )
    except DataError as err:
        raise ReaderError(f"{left_topic}, {right_topic}: {err}") from None


def _calibration_from_config(cfg: StereoCalibrationConfig) -> StereoCalibration:
    return StereoCalibration(
        fx=cfg.fx,
        fy=cfg.fy,
        cx=cfg.cx,
        cy=cfg.cy,
        baseline_m=cfg.baseline_m,
        width=cfg.width,
        height=cfg.height,
    )


# --------------------------------------------------------------------------- collectors


class _Collector:
    """Gathers one topic's messages in bag order, dropping identical duplicates."""

    needs_message = True

    def __init__(self, topic: str, ros1: bool) -> None:
        self.topic = topic
        self.ros1 = ros1
        self.duplicates = 0
        self.count = 0  # messages seen, duplicates included
        self._last_t: int | None = None
        self._last_raw: bytes | memoryview = b""

    def is_duplicate(self, t_ns: int, raw: bytes | memoryview) -> bool:
        """True for a message with the stamp and payload of the one before it (counted)."""
        if t_ns == self._last_t and _payload(raw, self.ros1) == _payload(self._last_raw, self.ros1):
            self.duplicates += 1
            return True
        self._last_t, self._last_raw = t_ns, raw
        return False


class _ImuCollector(_Collector):
    def __init__(self, topic: str, ros1: bool) -> None:
        super().__init__(topic, ros1)
        self.t: list[int] = []
        self.rows: list[tuple[float, ...]] = []

    def add(self, msg: Any, t_ns: int) -> None:
        g, a, q = msg.angular_velocity, msg.linear_acceleration, msg.orientation
        self.t.append(t_ns)
        self.rows.append(
            (g.x, g.y, g.z, a.x, a.y, a.z, q.w, q.x, q.y, q.z, *msg.orientation_covariance)
        )

    def build(self) -> ImuData:
        arr = np.array(self.rows, dtype=np.float64).reshape(-1, 19)
        quat = arr[:, 6:10]
        cov = arr[:, 10:19].reshape(-1, 3, 3)
        has_q = (arr[:, 10] != -1.0) & np.any(quat != 0.0, axis=1)
        q_cov = None
        if has_q.all():
            q = quat
            q_cov = _orientation_covariance(cov, self.topic)
        else:
            q = None
            if has_q.any():
                log.warning(
                    "%s: orientation in only %d of %d samples; ignoring the orientation",
                    self.topic,
                    int(has_q.sum()),
                    len(has_q),
                )
        return ImuData(
            t_ns=np.array(self.t, dtype=np.int64),
            gyro_rad_s=arr[:, 0:3],
            accel_m_s2=arr[:, 3:6],
            quat_wxyz=q,
            orientation_cov=q_cov,
        )


def _orientation_covariance(cov: np.ndarray, topic: str) -> np.ndarray | None:
    """The Imu messages' orientation covariances (N, 3, 3), or None unless every one is a
    covariance: finite with a positive diagonal. ROS gives an all-zero matrix for an unknown
    covariance (and -1 in element 0 for no orientation, handled before); a log where only
    some samples carry one is treated as giving none, with a warning."""
    d = np.diagonal(cov, axis1=1, axis2=2)
    valid = np.isfinite(cov).all(axis=(1, 2)) & (d > 0).all(axis=1)
    if valid.all():
        return cov
    if valid.any():
        log.warning(
            "%s: orientation covariance in only %d of %d samples; ignoring it (the graph "
            "uses graph.attitude_sigma_default_deg)",
            topic,
            int(valid.sum()),
            len(valid),
        )
    return None


class _WheelCollector(_Collector):
    def __init__(self, topic: str, ros1: bool, joints: tuple[str, ...]) -> None:
        super().__init__(topic, ros1)
        self.joints = tuple(joints)
        self.t: list[int] = []
        self.omega: list[list[float]] = []
        self.current: list[list[float]] = []
        self.skipped = 0
        self.without_effort = 0
        self.names_seen: set[str] = set()
        self._index: dict[tuple[str, ...], list[int] | None] = {}
        self.width: int | None = None

    def _columns(self, names: tuple[str, ...]) -> list[int] | None:
        if names not in self._index:
            pos = {n: i for i, n in enumerate(names)}
            cols = None
            for want in (self.joints, SIDE_JOINT_NAMES):
                if all(n in pos for n in want):
                    cols = [pos[n] for n in want]
                    break
            self._index[names] = cols
            self.names_seen.update(names)
        return self._index[names]

    def add(self, msg: Any, t_ns: int) -> None:
        names = tuple(msg.name)
        cols = self._columns(names)
        vel = np.asarray(msg.velocity, dtype=np.float64)
        if cols is None or vel.size != len(names) or (self.width not in (None, len(cols))):
            self.skipped += 1
            return
        self.width = len(cols)
        self.t.append(t_ns)
        self.omega.append(vel[cols].tolist())
        eff = np.asarray(msg.effort, dtype=np.float64)
        if eff.size == len(names):
            self.current.append(eff[cols].tolist())
        else:
            self.without_effort += 1
            self.current.append([np.nan] * len(cols))

    def build(self) -> WheelData:
        if not self.t:
            raise ReaderError(
                f"{self.topic}: no JointState message names the wheel joints "
                f"{', '.join(self.joints)} (joints seen: {', '.join(sorted(self.names_seen))}); "
                "set sensors.wheel_joint_names in the config (order FL, RL, FR, RR)"
            )
        if self.skipped:
            log.warning(
                "%s: skipped %d JointState messages without all wheel joints and velocities",
                self.topic,
                self.skipped,
            )
        current = None
        if self.without_effort == 0:
            current = np.array(self.current, dtype=np.float64)
        elif self.without_effort < len(self.t):
            log.warning(
                "%s: %d of %d messages carry no effort; motor currents are not read",
                self.topic,
                self.without_effort,
                len(self.t),
            )
        return WheelData(
            t_ns=np.array(self.t, dtype=np.int64),
            omega_rad_s=np.array(self.omega, dtype=np.float64),
            current_a=current,
        )


def _field_getter(path: str) -> Callable[[Any], float]:
    """``msg -> float(msg.a.b[2].c)`` for the path ``a.b[2].c``."""
    steps: list[tuple[str, int | None]] = []
    for part in path.split("."):
        name, _, idx = part.partition("[")
        steps.append((name, int(idx.rstrip("]")) if idx else None))

    def get(msg: Any) -> float:
        v = msg
        for name, idx in steps:
            v = getattr(v, name)
            if idx is not None:
                v = v[idx]
        return float(v)

    return get


def _fields_of(msg: Any) -> str:
    names = getattr(type(msg), "__dataclass_fields__", {})
    return ", ".join(n for n in names if not n.startswith("_")) or "none"


class _FieldCollector(_Collector):
    """Columns read through field paths (FieldSource) from any message type."""

    def __init__(self, topic: str, ros1: bool, key: str, source: Any) -> None:
        super().__init__(topic, ros1)
        self.key, self.paths, self.scale = key, list(source.fields), float(source.scale)
        self.getters = [_field_getter(f) for f in self.paths]
        self.t: list[int] = []
        self.rows: list[list[float]] = []

    def add(self, msg: Any, t_ns: int) -> None:
        row = []
        for k, (path, get) in enumerate(zip(self.paths, self.getters, strict=True)):
            try:
                row.append(get(msg))
            except (AttributeError, IndexError, TypeError, ValueError) as err:
                what = "index out of range" if isinstance(err, IndexError) else "no such field"
                raise ReaderError(
                    f"{self.topic}: field {path!r} (sensors.fields.{self.key}.fields[{k}]): "
                    f"{what} in {getattr(msg, '__msgtype__', type(msg).__name__)} (fields: "
                    f"{_fields_of(msg)}); fix the path"
                ) from None
        self.t.append(t_ns)
        self.rows.append(row)

    def values(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns (N,), values (N, k)) scaled."""
        return np.array(self.t, np.int64), self.scale * np.array(self.rows, np.float64)


class _OdomCollector(_Collector):
    def __init__(self, topic: str, ros1: bool) -> None:
        super().__init__(topic, ros1)
        self.t: list[int] = []
        self.rows: list[tuple[float, ...]] = []

    def add(self, msg: Any, t_ns: int) -> None:
        tw, p = msg.twist.twist, msg.pose.pose
        pos, q = p.position, p.orientation
        self.t.append(t_ns)
        self.rows.append((tw.linear.x, tw.angular.z, pos.x, pos.y, pos.z, q.w, q.x, q.y, q.z))

    def build(self) -> WheelOdometry:
        arr = np.array(self.rows, dtype=np.float64).reshape(-1, 9)
        has_pose = bool(np.any(arr[:, 5:9] != 0.0))  # an all-zero quaternion: no pose
        return WheelOdometry(
            t_ns=np.array(self.t, dtype=np.int64),
            v_forward_m_s=arr[:, 0],
            yaw_rate_rad_s=arr[:, 1],
            position_xyz_m=arr[:, 2:5] if has_pose else None,
            quat_wxyz=arr[:, 5:9] if has_pose else None,
        )


class _FixCollector(_Collector):
    def __init__(self, topic: str, ros1: bool) -> None:
        super().__init__(topic, ros1)
        self.t: list[int] = []
        self.rows: list[tuple[float, ...]] = []
        self.cov: list[Any] = []
        self.status: list[tuple[int, int, int]] = []  # status, service, covariance type
        self.invalid = 0

    def add(self, msg: Any, t_ns: int) -> None:
        if msg.status.status < 0 or not (np.isfinite(msg.latitude) and np.isfinite(msg.longitude)):
            self.invalid += 1
            return
        self.t.append(t_ns)
        self.rows.append((msg.latitude, msg.longitude, msg.altitude))
        self.cov.append(msg.position_covariance)
        self.status.append(
            (int(msg.status.status), int(msg.status.service), int(msg.position_covariance_type))
        )

    def build(self, origin_lla: tuple[float, float, float] | None = None) -> GnssData | None:
        if self.invalid:
            log.warning("%s: dropped %d fixes without a fix (status < 0)", self.topic, self.invalid)
        if not self.t:
            log.warning("%s: no valid GNSS fix; the run has no GNSS stream", self.topic)
            return None
        lla = np.array(self.rows, dtype=np.float64)
        if not np.isfinite(lla[0, 2]):
            lla[0, 2] = 0.0
        lla[~np.isfinite(lla[:, 2]), 2] = lla[0, 2]  # NaN altitude: no altitude from the receiver
        if origin_lla is None:
            origin = (float(lla[0, 0]), float(lla[0, 1]), float(lla[0, 2]))
        else:
            origin = tuple(float(x) for x in origin_lla)  # type: ignore[assignment]
        status = np.array(self.status, dtype=np.int64).reshape(-1, 3)
        return GnssData(
            t_ns=np.array(self.t, dtype=np.int64),
            position_enu_m=lla_to_enu(lla, origin),
            cov_3x3=np.array(self.cov, dtype=np.float64).reshape(-1, 3, 3),
            origin_lla=origin,
            status=status[:, 0],
            service=status[:, 1],
            cov_type=status[:, 2],
        )


class _ImageCollector(_Collector):
    """Header stamps and bag times of one camera's messages; no pixels are kept."""

    needs_message = False

    def __init__(self, topic: str, ros1: bool) -> None:
        super().__init__(topic, ros1)
        self.bag_t: list[int] = []  # every message, in bag order
        self.kept: list[int] = []  # ordinals of the messages kept
        self.stamps: list[int] = []

    def add_raw(self, raw: bytes | memoryview, bag_t_ns: int) -> None:
        self.bag_t.append(bag_t_ns)
        try:
            t = _raw_stamp_ns(raw, self.ros1, bag_t_ns)
        except (struct.error, IndexError):
            raise ReaderError(
                f"{self.topic}: message {len(self.bag_t) - 1} is too short to hold a header; "
                "the bag may be corrupt"
            ) from None
        if not self.is_duplicate(t, raw):
            self.kept.append(len(self.bag_t) - 1)
            self.stamps.append(t)


class _FirstCollector(_Collector):
    """Keeps the first message only (CameraInfo, the ENU origin)."""

    def __init__(self, topic: str, ros1: bool) -> None:
        super().__init__(topic, ros1)
        self.first: Any = None

    @property
    def needs_message(self) -> bool:  # type: ignore[override]
        return self.first is None

    def add(self, msg: Any, t_ns: int) -> None:
        self.first = msg


def _pair_stamps(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_left, i_right) of stereo pairs: equal stamps, or the nearest right stamp
    within a quarter of the median left frame period, each right frame used once."""
    if left.size == 0 or right.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    period = float(np.median(np.diff(left))) if left.size > 1 else 0.0
    tol = 0.25 * period
    j = np.clip(np.searchsorted(right, left), 1, max(right.size - 1, 1))
    j0 = np.clip(j - 1, 0, right.size - 1)
    j1 = np.clip(j, 0, right.size - 1)
    pick = np.where(np.abs(right[j0] - left) <= np.abs(right[j1] - left), j0, j1)
    ok = np.abs(right[pick] - left) <= tol
    il, ir = np.flatnonzero(ok), pick[ok]
    if ir.size > 1:  # one right frame for two left frames: keep the first
        first = np.concatenate([[True], np.diff(ir) > 0])
        il, ir = il[first], ir[first]
    return il.astype(np.int64), ir.astype(np.int64)


# --------------------------------------------------------------------------- lazy images


class BagImageLoader:
    """``StereoSequence.load`` for a bag: pair ``i`` is decoded on demand.

    Only per-message bag times (int64) are kept in memory. One message generator over both
    camera topics is read on while access is sequential (each bag chunk is read once for
    both cameras); a jump back, or far ahead, restarts it at the pair's bag time. Messages
    are named by (camera, bag time, occurrence at that bag time), which survives a restart.
    The open bag handle is dropped when pickled (e.g. for a worker) and reopened on use.
    """

    _MAX_AHEAD = 64  # camera messages to read through before seeking instead
    _LOOKAHEAD = 8  # messages of the next pairs met on the way are kept, up to this many
    _MAX_PENDING = 16

    def __init__(
        self,
        bag: Path,
        ros1: bool,
        topics: tuple[str, str],
        bag_t: tuple[np.ndarray, np.ndarray],
        frames: tuple[np.ndarray, np.ndarray],
    ) -> None:
        """``bag_t``: bag times of every message per camera (non-decreasing);
        ``frames``: per pair, the index into ``bag_t`` of its left and right message."""
        self.bag, self.ros1, self.topics = bag, ros1, topics
        self.bag_t = bag_t
        self.keys = []
        for bt, idx in zip(bag_t, frames, strict=True):
            t = bt[idx]
            occ = idx - np.searchsorted(bt, t, side="left")
            self.keys.append((t, occ))
        self._reader: Any = None
        self._reset()

    def _reset(self) -> None:
        self._gen: Iterator[tuple[Any, int, bytes]] | None = None
        self._last_t = -1
        self._occ_t = [-1, -1]
        self._occ_n = [0, 0]
        self._pending: dict[tuple[int, int, int], tuple[Any, bytes]] = {}

    def _key(self, side: int, i: int) -> tuple[int, int, int]:
        t, occ = self.keys[side]
        return side, int(t[i]), int(occ[i])

    def _restart(self, start: int) -> None:
        if self._reader is None:
            self._reader = open_bag(BagSource(bag=self.bag, ros1=self.ros1, name=self.bag.stem))
        if self._gen is not None:
            self._gen.close()
        self._reset()
        conns = [c for c in self._reader.connections if c.topic in self.topics]
        self._gen = guarded_messages(
            self._reader.messages(connections=conns, start=start), self.bag
        )

    def _ahead(self, t: int) -> int:
        return sum(
            int(np.searchsorted(bt, t, side="left") - np.searchsorted(bt, self._last_t, "right"))
            for bt in self.bag_t
        )

    def _read(self, need: set[tuple[int, int, int]], i: int, found: dict) -> None:
        """Read on until every key of ``need`` is in ``found``; StopIteration when the bag
        time has gone past them (they were passed before) or the bag ends."""
        assert self._gen is not None
        upcoming = {
            self._key(side, j)
            for j in range(i + 1, min(i + 1 + self._LOOKAHEAD, len(self.keys[0][0])))
            for side in (0, 1)
        }
        t_last_needed = max(k[1] for k in need)
        for conn, t, raw in self._gen:
            side = 0 if conn.topic == self.topics[0] else 1
            if t != self._occ_t[side]:
                self._occ_t[side], self._occ_n[side] = t, 0
            else:
                self._occ_n[side] += 1
            self._last_t = t
            key = (side, t, self._occ_n[side])
            if key in need:
                found[key] = (conn, raw)
                if all(k in found for k in need):
                    return
                continue
            if key in upcoming:
                self._pending[key] = (conn, raw)
                if len(self._pending) > self._MAX_PENDING:
                    self._pending.pop(min(self._pending, key=lambda k: k[1]))
            if t > t_last_needed:
                break
        raise StopIteration

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        need = {self._key(0, i), self._key(1, i)}
        found = {k: self._pending.pop(k) for k in need if k in self._pending}
        missing = need - set(found)
        if missing:
            start = min(k[1] for k in missing)
            if self._gen is None or start < self._last_t or self._ahead(start) > self._MAX_AHEAD:
                self._restart(start)
            try:
                self._read(missing, i, found)
            except StopIteration:  # passed it already: read again from its bag time
                self._restart(start)
                try:
                    self._read(missing, i, found)
                except StopIteration:
                    raise ReaderError(
                        f"{self.bag}: stereo pair {i} is no longer in the bag; was it rewritten?"
                    ) from None
        out = []
        for key in sorted(need):
            conn, raw = found[key]
            msg = deserialize(self._reader, raw, conn.msgtype, self.bag)
            out.append(decode_image(msg, conn.msgtype, conn.topic))
        return out[0], out[1]

    def close(self) -> None:
        """Close the bag handle (reopened on the next access)."""
        if self._gen is not None:
            self._gen.close()
        self._reset()
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.update(_reader=None, _gen=None, _pending={})
        return state


# --------------------------------------------------------------------------- the reader


def _field_collectors(
    bag: Path, topics: dict[str, str | None], sensors: Any, ros1: bool
) -> dict[str, _Collector]:
    """Collectors of ``sensors.fields`` (wheel rates, currents from any message type).

    Raises:
        ReaderError: a configured topic is not in the bag.
    """
    out: dict[str, _Collector] = {}
    for key in ("wheel_rates", "currents"):
        source = getattr(sensors.fields, key)
        if source is None:
            continue
        if source.topic not in topics:
            raise ReaderError(
                f"{bag}: topic {source.topic} (sensors.fields.{key}.topic) is not in the bag; "
                f"its topics: {_topic_list(topics)}"
            )
        out[key] = _FieldCollector(source.topic, ros1, key, source)
    return out


def _field_wheels(bag: Path, cols: dict[str, _Collector], wheels: WheelData | None) -> WheelData:
    """The wheel stream with ``sensors.fields``: rates from their fields (else the JointState
    stream's), and currents from theirs, linearly interpolated onto the rate stamps (held at
    the ends).

    Raises:
        ReaderError: no message on a field topic, or currents without any wheel rates.
    """
    for key in ("wheel_rates", "currents"):
        col = cols.get(key)
        if col is not None and not col.t:  # type: ignore[attr-defined]
            raise ReaderError(
                f"{bag}: topic {col.topic} (sensors.fields.{key}) holds no messages; record it "
                "or unset the key"
            )
    if "wheel_rates" in cols:
        t, omega = cols["wheel_rates"].values()  # type: ignore[attr-defined]
        current = None
    elif wheels is not None:
        t, omega, current = wheels.t_ns, wheels.omega_rad_s, wheels.current_a
    else:
        raise ReaderError(
            f"{bag}: sensors.fields.currents needs wheel rates (a JointState topic or "
            "sensors.fields.wheel_rates)"
        )
    if "currents" in cols:
        tc, cur = cols["currents"].values()  # type: ignore[attr-defined]
        order = np.argsort(tc, kind="stable")
        tc, cur = tc[order], cur[order]
        x, xc = (t - t[0]).astype(np.float64), (tc - t[0]).astype(np.float64)
        current = np.column_stack([np.interp(x, xc, cur[:, k]) for k in range(cur.shape[1])])
    return WheelData(t_ns=t, omega_rad_s=omega, current_a=current)


def _with_topic(bag: Path, topic: str, build: Callable[[], Any]) -> Any:
    try:
        return build()
    except DataError as err:
        raise DataError(f"{bag}: topic {topic}: {err}") from None


class RosbagReader:
    """Reads a ROS1 .bag, a ROS2 bag folder or an .mcap into one Run."""

    name = "rosbag"

    def can_read(self, path: Path) -> bool:
        if path.is_file():
            return path.suffix in (".bag", ".mcap", ".db3")
        if not path.is_dir():
            return False
        return (
            (path / "metadata.yaml").is_file()
            or len(_bags_in(path)) == 1
            or any(path.glob("*.db3"))  # a ROS2 folder that lost its metadata.yaml: say so
        )

    def read(self, path: Path, config: FurrowConfig) -> list[Run]:
        """Read the bag at ``path`` into a Run (see the module docstring for the streams).

        Raises:
            ReaderError: missing, truncated or corrupt bag; a configured topic that is absent
                or of the wrong type; ambiguous topics; no stream furrow can use.
            DataError: a stream with NaN samples or timestamps going backwards.
        """
        src = locate_bag(path)
        sensors = config.sensors
        reader = open_bag(src)
        try:
            topics = bag_topics(reader)
            res = resolve_topics(src.bag, topics, sensors.topics)
            if res.problems:
                raise ReaderError(res.problems[0])
            for note in res.notes:
                log.warning("%s: %s", src.bag, note)
            collectors = self._collectors(res, src.ros1, sensors.wheel_joint_names)
            collectors.update(_field_collectors(src.bag, topics, sensors, src.ros1))
            if "wheel_rates" in collectors:
                collectors.pop("wheels", None)
            by_topic: dict[str, list[_Collector]] = {}
            for c in collectors.values():
                by_topic.setdefault(c.topic, []).append(c)
            conns = [c for c in reader.connections if c.topic in by_topic]
            if conns:
                self._scan(reader, src, conns, by_topic)
        finally:
            reader.close()
        return [self._build(src, topics, res, collectors, config)]

    @staticmethod
    def _collectors(
        res: TopicResolution, ros1: bool, joints: tuple[str, ...]
    ) -> dict[str, _Collector]:
        make: dict[str, Callable[[str], _Collector]] = {
            "imu": lambda t: _ImuCollector(t, ros1),
            "wheels": lambda t: _WheelCollector(t, ros1, joints),
            "wheel_odom": lambda t: _OdomCollector(t, ros1),
            "gnss": lambda t: _FixCollector(t, ros1),
            "left_image": lambda t: _ImageCollector(t, ros1),
            "right_image": lambda t: _ImageCollector(t, ros1),
            "left_info": lambda t: _FirstCollector(t, ros1),
            "right_info": lambda t: _FirstCollector(t, ros1),
            "gnss_origin": lambda t: _FirstCollector(t, ros1),
        }
        return {s: make[s](t) for s, t in res.topics.items()}

    @staticmethod
    def _scan(
        reader: Any, src: BagSource, conns: list[Any], by_topic: dict[str, list[_Collector]]
    ) -> None:
        for conn, bag_t, raw in guarded_messages(reader.messages(connections=conns), src.bag):
            for col in by_topic[conn.topic]:
                col.count += 1
                if isinstance(col, _ImageCollector):
                    col.add_raw(raw, bag_t)
                    continue
                if not col.needs_message:
                    continue
                msg = deserialize(reader, raw, conn.msgtype, src.bag)
                t = _stamp_ns(msg, bag_t)
                if not col.is_duplicate(t, raw):
                    col.add(msg, t)  # type: ignore[attr-defined]

    def _build(
        self,
        src: BagSource,
        topics: dict[str, str | None],
        res: TopicResolution,
        cols: dict[str, _Collector],
        config: FurrowConfig,
    ) -> Run:
        bag = src.bag
        for c in cols.values():
            if c.duplicates:
                log.warning(
                    "%s: %s: dropped %d duplicated messages (same stamp and payload)",
                    bag,
                    c.topic,
                    c.duplicates,
                )
        streams: dict[str, Any] = {}
        for stream in ("imu", "wheels", "wheel_odom", "gnss"):
            if stream in cols:
                col = cols[stream]
                if col.count == 0:
                    if getattr(config.sensors.topics, stream) is not None:
                        raise DataError(
                            f"{bag}: topic {col.topic} (sensors.topics.{stream}) holds no "
                            "messages; record the topic or unset the key"
                        )
                    log.warning("%s: topic %s holds no messages; skipped", bag, col.topic)
                    continue
                if stream == "gnss" and not col.t and config.sensors.topics.gnss is not None:  # type: ignore[attr-defined]
                    raise DataError(
                        f"{bag}: topic {col.topic} (sensors.topics.gnss): no fix in its "
                        f"{col.count} messages (status < 0 throughout); check the receiver, or "
                        "unset sensors.topics.gnss to run without GNSS"
                    )
                build = col.build  # type: ignore[attr-defined]
                if stream == "gnss":
                    origin = self._enu_origin(cols, config)
                    build = functools.partial(col.build, origin)  # type: ignore[attr-defined]
                streams[stream] = _with_topic(bag, col.topic, build)
        if "wheel_rates" in cols or "currents" in cols:
            streams["wheels"] = _with_topic(
                bag, "sensors.fields", lambda: _field_wheels(bag, cols, streams.get("wheels"))
            )
        if "left_image" in cols:
            streams["stereo"] = self._stereo(src, res, cols, config)
        streams = {k: v for k, v in streams.items() if v is not None}
        truth = None
        if src.ground_truth is not None:
            from furrow.io.ground_truth import read_ground_truth

            truth = read_ground_truth(src.ground_truth)
        if not streams:
            raise ReaderError(
                f"{bag}: no stream furrow can use (topics: {_topic_list(topics)}); "
                "furrow reads sensor_msgs/Imu, JointState, NavSatFix, Image/CompressedImage "
                "and nav_msgs/Odometry: record one of them or set sensors.topics"
            )
        metadata = {
            "format": src.kind,
            "bag": str(bag),
            "topics": dict(res.topics),
            "duplicates_dropped": {c.topic: c.duplicates for c in cols.values() if c.duplicates},
        }
        if "gnss" in cols:
            metadata["gnss_covariance_types"] = sorted({c for *_, c in cols["gnss"].status})  # type: ignore[attr-defined]
        return Run(
            name=src.name,
            source=Path(src.bag),
            ground_truth=truth,
            metadata=metadata,
            **streams,
        )

    @staticmethod
    def _enu_origin(
        cols: dict[str, _Collector], config: FurrowConfig
    ) -> tuple[float, float, float] | None:
        if config.map.geodetic_origin_lla is not None:
            return config.map.geodetic_origin_lla
        col = cols.get("gnss_origin")
        msg = getattr(col, "first", None)
        if msg is None:
            return None
        return (float(msg.latitude), float(msg.longitude), float(msg.altitude))

    def _stereo(
        self,
        src: BagSource,
        res: TopicResolution,
        cols: dict[str, _Collector],
        config: FurrowConfig,
    ) -> StereoSequence | None:
        left, right = cols["left_image"], cols["right_image"]
        assert isinstance(left, _ImageCollector) and isinstance(right, _ImageCollector)
        ls, rs = np.array(left.stamps, dtype=np.int64), np.array(right.stamps, dtype=np.int64)
        if ls.size == 0 or rs.size == 0:
            raise DataError(
                f"{src.bag}: stereo topics {left.topic} ({ls.size} images) and {right.topic} "
                f"({rs.size} images) need images on both"
            )
        _check_increasing(src.bag, left.topic, ls)
        _check_increasing(src.bag, right.topic, rs)
        il, ir = _pair_stamps(ls, rs)
        if il.size == 0:
            raise ReaderError(
                f"{src.bag}: no left image on {left.topic} has a right image on {right.topic} "
                "with a matching header stamp; check the stereo topics"
            )
        if il.size < max(ls.size, rs.size):
            log.warning(
                "%s: %d stereo pairs from %d left and %d right images (unpaired frames dropped)",
                src.bag,
                il.size,
                ls.size,
                rs.size,
            )
        infos = [cols.get("left_info"), cols.get("right_info")]
        if all(i is not None and i.first is not None for i in infos):  # type: ignore[union-attr]
            calib = calibration_from_infos(
                infos[0].first,  # type: ignore[union-attr]
                infos[1].first,  # type: ignore[union-attr]
                left.topic,
                infos[0].topic,  # type: ignore[union-attr]
                infos[1].topic,  # type: ignore[union-attr]
            )
        elif config.sensors.stereo is not None:
            calib = _calibration_from_config(config.sensors.stereo)
        else:
            raise ReaderError(
                f"{src.bag}: stereo images on {left.topic} and {right.topic} but no "
                "sensor_msgs/CameraInfo for both cameras; set sensors.topics.left_info and "
                "right_info, or give sensors.stereo (fx, fy, cx, cy, baseline_m, width, "
                "height) in the config"
            )
        loader = BagImageLoader(
            bag=src.bag,
            ros1=src.ros1,
            topics=(left.topic, right.topic),
            bag_t=(np.array(left.bag_t, dtype=np.int64), np.array(right.bag_t, dtype=np.int64)),
            frames=(
                np.array(left.kept, dtype=np.int64)[il],
                np.array(right.kept, dtype=np.int64)[ir],
            ),
        )
        return StereoSequence(t_ns=ls[il], calibration=calib, load=loader)


def _check_increasing(bag: Path, topic: str, t_ns: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(t_ns) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise DataError(
            f"{bag}: topic {topic}: timestamps must increase; image {i} (t_ns={t_ns[i]}) is not "
            f"after image {i - 1} (t_ns={t_ns[i - 1]}): fix the header stamps of the log"
        )
