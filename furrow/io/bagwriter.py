"""Write a Run as a ROS bag (ROS2 .mcap or ROS1 .bag) that :class:`RosbagReader` reads back.

Topics are ``config.sensors.topics`` where set, else :data:`furrow.io.rosbag.DEFAULT_TOPICS`:

=================  ==============================================  ============================
stream             topic (default)                                 message
=================  ==============================================  ============================
imu                /imu/data                                       sensor_msgs/Imu
wheels             /joint_states                                   sensor_msgs/JointState
wheel_odom         /odom                                           nav_msgs/Odometry
gnss               /fix                                            sensor_msgs/NavSatFix
stereo left        /stereo/left/image_rect_color/compressed        sensor_msgs/CompressedImage
stereo right       /stereo/right/image_rect/compressed             sensor_msgs/CompressedImage
calibration        /stereo/left/camera_info, /stereo/right/...     sensor_msgs/CameraInfo
=================  ==============================================  ============================

Every message's header stamp and bag time are the sample's ``t_ns``. Conventions the reader
undoes: an IMU without orientation has ``orientation_covariance[0] = -1`` and a zero
quaternion, one with an orientation carries its ``orientation_cov`` (all zeros, ROS's
"unknown", when the ImuData has none); odometry without a pose has a zero quaternion;
per-side wheel data (2 columns) goes on the joints
:data:`~furrow.io.rosbag.SIDE_JOINT_NAMES`; GNSS ENU positions become
latitude/longitude/altitude about ``gnss.origin_lla`` (in ENU as NavSatFix defines it) with
each fix's NavSatStatus status and service and its covariance type, where the GnssData has
them (else FIX, GPS and KNOWN), and the origin itself goes on ``<gnss topic>/enu_origin``
(one NavSatFix) so that the reader rebuilds the same local frame. Stereo pairs are encoded
and written one at a time, so memory does not grow with the run. A ground truth, if the Run
has one, goes to ``ground_truth.csv`` beside the bag (where the reader looks for it).
"""

from __future__ import annotations

import heapq
import logging
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np

from furrow.config import FurrowConfig
from furrow.errors import WriterError
from furrow.io.geodesy import enu_to_lla
from furrow.io.rosbag import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    DEFAULT_TOPICS,
    ENU_ORIGIN_SUFFIX,
    IMU,
    JOINT_STATE,
    NAV_SAT_FIX,
    ODOMETRY,
    SIDE_JOINT_NAMES,
    typestore_for,
)
from furrow.streams import Run, StereoCalibration

__all__ = ["FRAME_IDS", "write_run"]

log = logging.getLogger(__name__)

FRAME_IDS = {
    "imu": "imu_link",
    "wheels": "base_link",
    "odom": "odom",
    "base": "base_link",
    "gnss": "gps_link",
    "left": "stereo_left_optical_frame",
    "right": "stereo_right_optical_frame",
}
"""Header frame ids of the written messages."""

_COV_TYPE_KNOWN = 3
_STATUS_FIX = 0
_SERVICE_GPS = 1

# (t_ns, stream order, topic, message): streams interleaved by time, stable on ties
_Item = tuple[int, int, str, Any]


class _Messages:
    """Builds rosbags message objects for one typestore (ROS1 headers carry ``seq``)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = typestore_for(ros1)
        self.types = self.ts.types
        self._seq: dict[str, int] = {}

    def header(self, t_ns: int, frame_id: str) -> Any:
        sec, nanosec = divmod(int(t_ns), 1_000_000_000)
        stamp = self.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        H = self.types["std_msgs/msg/Header"]
        if self.ros1:
            seq = self._seq.get(frame_id, 0)
            self._seq[frame_id] = seq + 1
            return H(seq=seq, stamp=stamp, frame_id=frame_id)
        return H(stamp=stamp, frame_id=frame_id)

    def vec3(self, v: np.ndarray) -> Any:
        return self.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(self, q_wxyz: np.ndarray) -> Any:
        return self.types["geometry_msgs/msg/Quaternion"](
            x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])
        )

    def serialize(self, msg: Any, msgtype: str) -> bytes | memoryview:
        if self.ros1:
            return self.ts.serialize_ros1(msg, msgtype)
        return self.ts.serialize_cdr(msg, msgtype)

    def camera_info(self, t_ns: int, frame: str, calib: StereoCalibration, right: bool) -> Any:
        ros1 = self.ros1
        K = calib.K
        P = np.zeros((3, 4))
        P[:, :3] = K
        if right:
            P[0, 3] = -calib.fx * calib.baseline_m
        D = np.zeros(5)
        Kd = calib.K_right if right else calib.K_left
        Dd = calib.D_right if right else calib.D_left
        if not calib.rectified and Kd is not None and Dd is not None:
            K, D = np.asarray(Kd, dtype=np.float64), np.asarray(Dd, dtype=np.float64).ravel()
        fields = {
            ("D" if ros1 else "d"): D,
            ("K" if ros1 else "k"): np.asarray(K, dtype=np.float64).ravel(),
            ("R" if ros1 else "r"): np.eye(3).ravel(),
            ("P" if ros1 else "p"): P.ravel(),
        }
        roi = self.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return self.types[CAMERA_INFO](
            header=self.header(t_ns, frame),
            height=int(calib.height),
            width=int(calib.width),
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **fields,
        )


def _topics(config: FurrowConfig) -> dict[str, str]:
    wanted = config.sensors.topics
    return {s: getattr(wanted, s) or default for s, default in DEFAULT_TOPICS.items()}


def _imu(run: Run, m: _Messages, topic: str, order: int) -> Iterator[_Item]:
    imu = run.imu
    assert imu is not None
    T = m.types
    zeros9 = np.zeros(9)
    no_orient = np.zeros(9)
    no_orient[0] = -1.0
    q, q_cov = imu.quat_wxyz, imu.orientation_cov
    for i, t in enumerate(imu.t_ns.tolist()):
        if q is None:
            oc = no_orient
        else:
            oc = q_cov[i].reshape(9) if q_cov is not None else zeros9
        msg = T[IMU](
            header=m.header(t, FRAME_IDS["imu"]),
            orientation=m.quat(q[i] if q is not None else np.zeros(4)),
            orientation_covariance=oc,
            angular_velocity=m.vec3(imu.gyro_rad_s[i]),
            angular_velocity_covariance=zeros9,
            linear_acceleration=m.vec3(imu.accel_m_s2[i]),
            linear_acceleration_covariance=zeros9,
        )
        yield t, order, topic, msg


def _wheels(
    run: Run, m: _Messages, topic: str, order: int, joints: tuple[str, ...]
) -> Iterator[_Item]:
    w = run.wheels
    assert w is not None
    ncol = w.omega_rad_s.shape[1]
    names = list(joints) if ncol == 4 else list(SIDE_JOINT_NAMES)
    if w.current_a is not None and w.current_a.shape[1] != ncol:
        raise WriterError(
            f"wheels: omega_rad_s has {ncol} columns but current_a {w.current_a.shape[1]}; "
            "a JointState needs one velocity and one effort per joint"
        )
    empty = np.zeros(0)
    for i, t in enumerate(w.t_ns.tolist()):
        msg = m.types[JOINT_STATE](
            header=m.header(t, FRAME_IDS["wheels"]),
            name=names,
            position=empty,
            velocity=w.omega_rad_s[i].copy(),
            effort=w.current_a[i].copy() if w.current_a is not None else empty,
        )
        yield t, order, topic, msg


def _odom(run: Run, m: _Messages, topic: str, order: int) -> Iterator[_Item]:
    o = run.wheel_odom
    assert o is not None
    T = m.types
    zeros36 = np.zeros(36)
    pos = o.position_xyz_m
    quat = o.quat_wxyz
    has_pose = pos is not None and quat is not None
    for i, t in enumerate(o.t_ns.tolist()):
        p = pos[i] if has_pose else np.zeros(3)  # type: ignore[index]
        q = quat[i] if has_pose else np.zeros(4)  # type: ignore[index]
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=m.quat(q),
        )
        twist = T["geometry_msgs/msg/Twist"](
            linear=m.vec3(np.array([o.v_forward_m_s[i], 0.0, 0.0])),
            angular=m.vec3(np.array([0.0, 0.0, o.yaw_rate_rad_s[i]])),
        )
        msg = T[ODOMETRY](
            header=m.header(t, FRAME_IDS["odom"]),
            child_frame_id=FRAME_IDS["base"],
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=zeros36),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zeros36),
        )
        yield t, order, topic, msg


def _gnss(run: Run, m: _Messages, topic: str, order: int) -> Iterator[_Item]:
    g = run.gnss
    assert g is not None
    T = m.types
    lla = enu_to_lla(g.position_enu_m, g.origin_lla)
    cov = g.cov_3x3.reshape(-1, 9)
    n = len(g)
    status = np.full(n, _STATUS_FIX) if g.status is None else g.status
    service = np.full(n, _SERVICE_GPS) if g.service is None else g.service
    cov_type = np.full(n, _COV_TYPE_KNOWN) if g.cov_type is None else g.cov_type
    lat0, lon0, alt0 = (float(x) for x in g.origin_lla)
    origin = T[NAV_SAT_FIX](
        header=m.header(int(g.t_ns[0]), "enu"),
        status=T["sensor_msgs/msg/NavSatStatus"](status=_STATUS_FIX, service=_SERVICE_GPS),
        latitude=lat0,
        longitude=lon0,
        altitude=alt0,
        position_covariance=np.zeros(9),
        position_covariance_type=0,
    )
    yield int(g.t_ns[0]), order, topic + ENU_ORIGIN_SUFFIX, origin
    for i, t in enumerate(g.t_ns.tolist()):
        msg = T[NAV_SAT_FIX](
            header=m.header(t, FRAME_IDS["gnss"]),
            status=T["sensor_msgs/msg/NavSatStatus"](
                status=int(status[i]), service=int(service[i])
            ),
            latitude=float(lla[i, 0]),
            longitude=float(lla[i, 1]),
            altitude=float(lla[i, 2]),
            position_covariance=cov[i].copy(),
            position_covariance_type=int(cov_type[i]),
        )
        yield t, order, topic, msg


def _encode(img: np.ndarray, image_format: str, where: str) -> tuple[str, np.ndarray]:
    import cv2

    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise WriterError(f"{where}: images must be uint8 (H, W) grey or (H, W, 3) RGB")
    colour = a.ndim == 3
    if colour:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    ext, params = (".png", [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if image_format == "jpeg":
        ext, params = (".jpg", [cv2.IMWRITE_JPEG_QUALITY, 95])
    ok, buf = cv2.imencode(ext, a, params)
    if not ok:
        raise WriterError(f"{where}: OpenCV could not encode the image as {image_format}")
    enc = "bgr8" if colour else "mono8"
    src = "rgb8" if colour else "mono8"
    return f"{src}; {image_format} compressed {enc}", buf.reshape(-1)


def _stereo(
    run: Run, m: _Messages, topics: dict[str, str], order: int, image_format: str
) -> Iterator[_Item]:
    st = run.stereo
    assert st is not None
    T = m.types
    calib = st.calibration
    for t, left, right in st:  # one decoded pair at a time
        for side, img in (("left", left), ("right", right)):
            fmt, data = _encode(img, image_format, f"stereo {side} image at t_ns={t}")
            msg = T[COMPRESSED_IMAGE](header=m.header(t, FRAME_IDS[side]), format=fmt, data=data)
            yield t, order, topics[f"{side}_image"], msg
            info = m.camera_info(t, FRAME_IDS[side], calib, right=side == "right")
            yield t, order, topics[f"{side}_info"], info


def _items(
    run: Run, m: _Messages, topics: dict[str, str], config: FurrowConfig, image_format: str
) -> tuple[dict[str, str], list[Iterator[_Item]]]:
    """Topic -> message type, and one time-ordered message generator per stream."""
    types: dict[str, str] = {}
    gens: list[Iterator[_Item]] = []
    if run.imu is not None:
        types[topics["imu"]] = IMU
        gens.append(_imu(run, m, topics["imu"], 0))
    if run.wheels is not None:
        types[topics["wheels"]] = JOINT_STATE
        gens.append(_wheels(run, m, topics["wheels"], 1, config.sensors.wheel_joint_names))
    if run.wheel_odom is not None:
        types[topics["wheel_odom"]] = ODOMETRY
        gens.append(_odom(run, m, topics["wheel_odom"], 2))
    if run.gnss is not None:
        types[topics["gnss"]] = NAV_SAT_FIX
        types[topics["gnss"] + ENU_ORIGIN_SUFFIX] = NAV_SAT_FIX
        gens.append(_gnss(run, m, topics["gnss"], 3))
    if run.stereo is not None:
        for side in ("left", "right"):
            types[topics[f"{side}_image"]] = COMPRESSED_IMAGE
            types[topics[f"{side}_info"]] = CAMERA_INFO
        gens.append(_stereo(run, m, topics, 4, image_format))
    return types, gens


def write_run(
    run: Run,
    path: str | Path,
    fmt: Literal["mcap", "ros1"] = "mcap",
    config: FurrowConfig | None = None,
    image_format: Literal["png", "jpeg"] = "png",
) -> Path:
    """Write every stream of ``run`` to a bag at ``path`` and return the path.

    ``fmt="mcap"`` writes one self-contained ROS2 .mcap file (rosbag2 version 9, message
    definitions embedded); ``fmt="ros1"`` a ROS1 .bag (Noetic message definitions). The bag
    is written under a temporary name beside ``path`` and renamed when complete, so a
    failure never leaves a partial bag; an existing file at ``path`` is replaced.

    Raises:
        WriterError: unknown format, a topic used by two streams, images that are not uint8
            grey/RGB, negative timestamps, or a file system error.
    """
    from furrow.io.ground_truth import GROUND_TRUTH_FILE, write_ground_truth

    if fmt not in ("mcap", "ros1"):
        raise WriterError(f"{path}: unknown bag format {fmt!r}; use 'mcap' or 'ros1'")
    if image_format not in ("png", "jpeg"):
        raise WriterError(f"{path}: unknown image format {image_format!r}; use 'png' or 'jpeg'")
    cfg = config or FurrowConfig()
    p = Path(path)
    if (p.suffix == ".bag") != (fmt == "ros1") and p.suffix in (".bag", ".mcap"):
        want = "fmt='ros1'" if p.suffix == ".bag" else "fmt='mcap'"
        kind = "a ROS1 .bag" if p.suffix == ".bag" else "an .mcap"
        raise WriterError(f"{p}: {kind} needs {want}; change the suffix or the format")
    if not p.parent.is_dir():
        raise WriterError(f"{p}: the folder {p.parent} does not exist; create it first")
    start, _ = run.time_span_ns()
    if start < 0:
        raise WriterError(f"{p}: run {run.name!r} has negative timestamps; bags need t_ns >= 0")
    topics = _topics(cfg)
    used = [topics[s] for s in DEFAULT_TOPICS]
    dup = sorted({t for t in used if used.count(t) > 1})
    if dup:
        raise WriterError(f"{p}: topic {dup[0]} is set for two streams in sensors.topics")

    ros1 = fmt == "ros1"
    m = _Messages(ros1)
    types, gens = _items(run, m, topics, cfg, image_format)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    _remove(tmp)
    try:
        if ros1:
            _write_ros1(tmp, m, types, gens)
            os.replace(tmp, p)
        else:
            _write_mcap(tmp, m, types, gens)
            os.replace(tmp / f"{tmp.name}.mcap", p)
    except _writer_errors() as err:
        raise WriterError(f"{p}: cannot write the bag ({err})") from err
    finally:
        _remove(tmp)
    if run.ground_truth is not None:
        write_ground_truth(run.ground_truth, p.parent / GROUND_TRUTH_FILE)
    log.info("wrote %s (%s, %d topics)", p, fmt, len(types))
    return p


def _writer_errors() -> tuple[type[BaseException], ...]:
    from rosbags.rosbag1 import WriterError as Writer1Error
    from rosbags.rosbag2 import WriterError as Writer2Error
    from rosbags.serde import SerdeError

    return (Writer1Error, Writer2Error, SerdeError, OSError)


def _remove(p: Path) -> None:
    if p.is_dir():
        shutil.rmtree(p, ignore_errors=True)
    elif p.exists():
        p.unlink()


def _write_ros1(
    tmp: Path, m: _Messages, types: dict[str, str], gens: list[Iterator[_Item]]
) -> None:
    from rosbags.rosbag1 import Writer

    with Writer(tmp) as writer:
        conns = {t: writer.add_connection(t, ty, typestore=m.ts) for t, ty in types.items()}
        for t_ns, _, topic, msg in heapq.merge(*gens, key=lambda x: (x[0], x[1])):
            writer.write(conns[topic], t_ns, m.serialize(msg, types[topic]))


def _write_mcap(
    tmp: Path, m: _Messages, types: dict[str, str], gens: list[Iterator[_Item]]
) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {t: writer.add_connection(t, ty, typestore=m.ts) for t, ty in types.items()}
        for t_ns, _, topic, msg in heapq.merge(*gens, key=lambda x: (x[0], x[1])):
            writer.write(conns[topic], t_ns, m.serialize(msg, types[topic]))
