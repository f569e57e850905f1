"""Vendor messages: motor currents (and wheel rates) from message types that are in no
typestore, read through the config's field paths, their definitions taken from the bag itself
(ROS1 connection definitions, MCAP schemas).

A ROS1 bag carries husky_msgs/HuskyStatus (``left_driver_current``, ``right_driver_current``)
beside JointState rates without effort, as real Husky logs do; an MCAP carries
clearpath_platform_msgs/Power (``measured_currents[1]`` and ``[2]``) and the wheel rates in a
custom message with an array. Both are written with rosbags' own Writer into tmp_path.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import simruns
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from furrow.config import FurrowConfig, config_from_dict, dump_config
from furrow.errors import ReaderError
from furrow.estimation.load import motion_resistance
from furrow.io import read_run
from furrow.io.rosbag import typestore_for

T0 = 1_700_000_000_000_000_000
HUSKY_STATUS = "husky_msgs/msg/HuskyStatus"
HUSKY_STATUS_MSG = """std_msgs/Header header
uint32 uptime
float64 ros_control_loop_freq
float64 mcu_and_user_port_current
float64 left_driver_current
float64 right_driver_current
float64 battery_voltage
float64 left_driver_voltage
float64 right_driver_voltage
float64 left_driver_temp
float64 right_driver_temp
float64 left_motor_temp
float64 right_motor_temp
uint16 capacity_estimate
float64 charge_estimate
bool timeout
bool lockout
bool e_stop
bool ros_pause
bool no_battery
bool current_limit
"""
POWER = "clearpath_platform_msgs/msg/Power"
POWER_MSG = """std_msgs/Header header
int8 shore_power_connected
int8 battery_connected
float32[] measured_voltages
float32[] measured_currents
"""
SPEEDS = "vendor_msgs/msg/WheelSpeeds"
SPEEDS_MSG = """std_msgs/Header header
string[] names
float64[] rates
"""
JOINTS = ("front_left_wheel", "rear_left_wheel", "front_right_wheel", "rear_right_wheel")
SECONDS = 12.0
OMEGA = 0.5 / 0.165  # rad/s: 0.5 m/s on the Husky's 0.165 m wheels


def _current(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right side currents (A): a slow ramp, so interpolation shows."""
    return 4.0 + 0.1 * t_s, 5.0 + 0.05 * t_s


def _store(ros1: bool):
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)  # a private one
    for name, text in ((HUSKY_STATUS, HUSKY_STATUS_MSG), (POWER, POWER_MSG), (SPEEDS, SPEEDS_MSG)):
        ts.register(get_types_from_msg(text, name))
    return ts


def _header(ts, ros1: bool, t_ns: int, seq: int = 0):
    T = ts.types
    sec, ns = divmod(int(t_ns), 1_000_000_000)
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns)
    if ros1:
        return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="base_link")
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link")


def _imu(ts, ros1, t, i):
    T = ts.types
    v3 = T["geometry_msgs/msg/Vector3"]
    rng = np.random.default_rng(i)
    oc = np.zeros(9)
    oc[0] = -1.0
    return T["sensor_msgs/msg/Imu"](
        header=_header(ts, ros1, t, i),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=0.0),
        orientation_covariance=oc,
        angular_velocity=v3(x=0.0, y=0.0, z=0.0),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=v3(x=0.0, y=0.0, z=9.80665 + 0.05 * rng.standard_normal()),
        linear_acceleration_covariance=np.zeros(9),
    )


def _messages(ts, ros1: bool, vendor: str):
    """(topic, msgtype, t_ns, msg) in time order: IMU 100 Hz, wheel rates 20 Hz, status 5 Hz."""
    T = ts.types
    out = []
    for i in range(int(SECONDS * 100)):
        t = T0 + i * 10_000_000
        out.append(("/imu/data", "sensor_msgs/msg/Imu", t, _imu(ts, ros1, t, i)))
    for i in range(int(SECONDS * 20)):
        t = T0 + i * 50_000_000 + 1
        if vendor == "husky":
            msg = T["sensor_msgs/msg/JointState"](
                header=_header(ts, ros1, t, i), name=list(JOINTS), position=np.zeros(4),
                velocity=np.full(4, OMEGA), effort=np.zeros(0),
            )  # fmt: skip
            out.append(("/joint_states", "sensor_msgs/msg/JointState", t, msg))
        else:
            msg = T[SPEEDS](header=_header(ts, ros1, t), names=["l", "r"], rates=np.full(2, OMEGA))
            out.append(("/platform/wheel_speeds", SPEEDS, t, msg))
    for i in range(int(SECONDS * 5)):
        t = T0 + i * 200_000_000 + 2
        left, right = _current(np.array([(t - T0) * 1e-9]))
        if vendor == "husky":
            msg = T[HUSKY_STATUS](
                header=_header(ts, ros1, t, i), uptime=i, ros_control_loop_freq=10.0,
                mcu_and_user_port_current=1.0, left_driver_current=float(left[0]),
                right_driver_current=float(right[0]), battery_voltage=26.0,
                left_driver_voltage=26.0, right_driver_voltage=26.0, left_driver_temp=30.0,
                right_driver_temp=30.0, left_motor_temp=30.0, right_motor_temp=30.0,
                capacity_estimate=80, charge_estimate=0.8, timeout=False, lockout=False,
                e_stop=False, ros_pause=False, no_battery=False, current_limit=False,
            )  # fmt: skip
            out.append(("/status", HUSKY_STATUS, t, msg))
        else:
            cur = np.array([0.7, left[0], right[0], 0.2], np.float32)
            msg = T[POWER](
                header=_header(ts, ros1, t), shore_power_connected=0, battery_connected=1,
                measured_voltages=np.full(4, 26.0, np.float32), measured_currents=cur,
            )  # fmt: skip
            out.append(("/platform/mcu/status/power", POWER, t, msg))
    return sorted(out, key=lambda m: m[2])


def _write(path, ros1: bool, vendor: str):
    ts = _store(ros1)
    msgs = _messages(ts, ros1, vendor)
    types = dict.fromkeys(m[0] for m in msgs)
    for topic, ty, _, _ in msgs:
        types[topic] = ty
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        with Writer(path) as w:
            conns = {t: w.add_connection(t, ty, typestore=ts) for t, ty in types.items()}
            for topic, ty, t, msg in msgs:
                w.write(conns[topic], t, ser(msg, ty))
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    folder = path.with_suffix(".d")
    with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, ty, typestore=ts) for t, ty in types.items()}
        for topic, ty, t, msg in msgs:
            w.write(conns[topic], t, ser(msg, ty))
    (folder / f"{folder.name}.mcap").replace(path)
    return path


HUSKY_CFG = {
    "sensors": {
        "fields": {
            "currents": {
                "topic": "/status",
                "fields": ["left_driver_current", "right_driver_current"],
            }
        }
    }
}
POWER_CFG = {
    "sensors": {
        "fields": {
            "wheel_rates": {"topic": "/platform/wheel_speeds", "fields": ["rates[0]", "rates[1]"]},
            "currents": {
                "topic": "/platform/mcu/status/power",
                "fields": ["measured_currents[1]", "measured_currents[2]"],
            },
        }
    }
}


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("vendor")
    return {
        "husky": _write(root / "husky.bag", True, "husky"),
        "power": _write(root / "power.mcap", False, "power"),
    }


def test_the_types_are_in_no_typestore():
    assert HUSKY_STATUS not in typestore_for(True).types
    assert POWER not in typestore_for(False).types and SPEEDS not in typestore_for(False).types


@pytest.mark.parametrize(("name", "cfg"), [("husky", HUSKY_CFG), ("power", POWER_CFG)])
def test_currents_through_field_paths(bags, name, cfg):
    run = read_run(bags[name], config_from_dict(cfg))
    w = run.wheels
    assert w.current_a is not None and w.current_a.shape == (len(w), 2)
    np.testing.assert_allclose(w.omega_rad_s, OMEGA)
    t_s = (w.t_ns - T0) * 1e-9
    inside = (t_s >= 0.2) & (t_s <= SECONDS - 0.4)  # between the first and last status
    left, right = _current(t_s[inside])
    tol = 1e-6 if name == "husky" else 1e-5  # Power carries float32
    np.testing.assert_allclose(w.current_a[inside, 0], left, rtol=tol)
    np.testing.assert_allclose(w.current_a[inside, 1], right, rtol=tol)


def test_without_the_fields_the_husky_bag_has_no_currents(bags):
    run = read_run(bags["husky"])
    assert run.wheels.current_a is None  # JointState without effort


def _currents(topic: str, fields: list[str]) -> dict:
    return {"sensors": {"fields": {"currents": {"topic": topic, "fields": fields}}}}


def test_a_wrong_field_path_names_the_field_and_the_type(bags):
    cfg = _currents("/status", ["left_current", "right_driver_current"])
    with pytest.raises(
        ReaderError,
        match=r"/status: field 'left_current' \(sensors\.fields\.currents\.fields\[0\]\): no such "
        r"field in husky_msgs/msg/HuskyStatus \(fields: header, uptime, .*left_driver_current",
    ):
        read_run(bags["husky"], config_from_dict(cfg))
    cfg = _currents("/platform/mcu/status/power", ["measured_currents[1]", "measured_currents[9]"])
    with pytest.raises(ReaderError, match=r"'measured_currents\[9\]'.*index out of range"):
        read_run(bags["power"], config_from_dict(cfg))


def test_bad_field_paths_are_config_errors():
    from furrow.errors import ConfigError

    with pytest.raises(ConfigError, match="field path"):
        config_from_dict(_currents("/s", ["a..b", "c"]))
    with pytest.raises(ConfigError, match="2 field paths"):
        config_from_dict(_currents("/s", ["a", "b", "c"]))


@pytest.mark.parametrize(("name", "cfg"), [("husky", HUSKY_CFG), ("power", POWER_CFG)])
def test_furrow_run_computes_fr_from_vendor_currents(bags, name, cfg, tmp_path):
    cfg_file = tmp_path / "furrow.yaml"
    cfg_file.write_text(dump_config(config_from_dict(cfg)))
    out = tmp_path / "out"
    proc = simruns.furrow_cli("run", str(bags[name]), "--out", str(out), "-c", str(cfg_file))
    assert proc.returncode == 0, proc.stderr[-2000:]
    patches = pd.read_csv(out / "patches.csv")
    assert len(patches) >= 5 and patches["fr_uncomp"].notna().all()
    # level, steady: f_r (W/4 per wheel) = tau k_t (I_left + I_right) / (r W), at each patch's
    # mean current
    veh = FurrowConfig().vehicle
    mid_s = ((patches["t_start_ns"] + patches["t_end_ns"]) / 2 - T0) * 1e-9
    left, right = _current(mid_s.to_numpy())
    expect = motion_resistance(left + right, veh.weight_n, veh)
    np.testing.assert_allclose(patches["fr_uncomp"], expect, rtol=0.02)
    assert patches["fr"].notna().all()
