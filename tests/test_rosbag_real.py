"""The rosbag reader on the real bags in FURROW_DATA/rosbags."""

import numpy as np
import pytest

from furrow.errors import ReaderError
from furrow.io import read_run
from furrow.io.geodesy import lla_to_enu
from furrow.io.rosbag import locate_bag, open_bag
from furrow.jobs.inspect import inspect_input


@pytest.fixture(scope="module")
def husky(data_root):
    return read_run(data_root / "rosbags" / "husky_outdoor_ros1.bag")


def test_husky_counts_and_topics(husky):
    assert len(husky.imu) == 11865
    assert len(husky.wheel_odom) == 3952
    assert len(husky.gnss) == 989
    assert husky.wheels is None and husky.stereo is None
    assert husky.metadata["format"] == "ros1"
    assert husky.metadata["topics"] == {
        "imu": "/imu/data",
        "wheel_odom": "/husky_velocity_controller/odom",
        "gnss": "/fix",
    }
    assert husky.metadata["duplicates_dropped"] == {}  # the real bag has none


def test_husky_values(husky, data_root):
    imu = husky.imu
    assert imu.quat_wxyz is not None  # the Husky IMU publishes orientation
    assert np.linalg.norm(imu.accel_m_s2, axis=1).mean() == pytest.approx(9.8, abs=0.2)
    # header stamps (2015-05-21), inside the bag's span
    src = locate_bag(data_root / "rosbags" / "husky_outdoor_ros1.bag")
    reader = open_bag(src)
    start, end = reader.start_time, reader.end_time
    reader.close()
    for s in (imu, husky.wheel_odom, husky.gnss):
        assert s.t_ns.dtype == np.int64
        assert start - 10**9 < s.t_ns[0] and s.t_ns[-1] < end + 10**9
    # README: wheel odometry about 359 m, GNSS about 394 m
    odom = husky.wheel_odom.position_xyz_m
    assert np.linalg.norm(np.diff(odom[:, :2], axis=0), axis=1).sum() == pytest.approx(359, abs=2)
    enu = husky.gnss.position_enu_m
    assert np.linalg.norm(np.diff(enu[:, :2], axis=0), axis=1).sum() == pytest.approx(394, abs=3)
    np.testing.assert_allclose(enu[0], 0.0, atol=1e-9)  # ENU about the first fix
    assert husky.gnss.origin_lla[0] == pytest.approx(42.3758, abs=1e-3)
    assert husky.gnss.origin_lla[1] == pytest.approx(-71.1474, abs=1e-3)
    back = lla_to_enu(np.array(husky.gnss.origin_lla), husky.gnss.origin_lla)
    np.testing.assert_allclose(back, 0.0, atol=1e-9)
    assert husky.gnss.cov_3x3[0, 0, 0] > 0


def test_husky_inspect_rates(data_root):
    rep = inspect_input(data_root / "rosbags" / "husky_outdoor_ros1.bag")
    assert rep.error is None and rep.kind == "ros1"
    rates = {r.stream: r.rate_hz for r in rep.rows}
    assert rates["imu"] == pytest.approx(30.0, rel=0.02)
    assert rates["wheel_odom"] == pytest.approx(10.0, rel=0.02)
    assert rates["gnss"] == pytest.approx(2.5, rel=0.02)
    assert {r.topic: r.count for r in rep.rows} == {
        "/imu/data": 11865,
        "/husky_velocity_controller/odom": 3952,
        "/fix": 989,
    }
    assert all(r.duration_s == pytest.approx(395.3, abs=0.2) for r in rep.rows)


def test_husky_inspect_cli(data_root, capsys, monkeypatch):
    from test_cli_errors import run_cli

    monkeypatch.setenv("COLUMNS", "250")
    code, out, err = run_cli(
        ["inspect", str(data_root / "rosbags" / "husky_outdoor_ros1.bag")], capsys, monkeypatch
    )
    assert code == 0, err
    rows = {ln.split()[1]: ln.split() for ln in out.splitlines() if ln.startswith(" ") and
            len(ln.split()) > 7}  # fmt: skip
    # stream, topic, count, span s, rate Hz, gaps, max gap s, use...
    assert rows["/imu/data"][:6] == ["imu", "/imu/data", "11865", "395.3", "30.01", "0"]
    odom = rows["/husky_velocity_controller/odom"]
    assert odom[:6] == [
        "wheel_odom",
        "/husky_velocity_controller/odom",
        "3952",
        "395.3",
        "9.99",
        "0",
    ]
    assert rows["/fix"][:6] == ["gnss", "/fix", "989", "395.2", "2.50", "0"]
    assert "sensor_msgs/Imu" in out and "nav_msgs/Odometry" in out


def test_tf_sqlite_bag_by_inspect(data_root):
    path = data_root / "rosbags" / "tf_example_ros2"
    rep = inspect_input(path)
    assert rep.kind == "ros2-sqlite3"
    assert {r.topic: (r.msgtype, r.count) for r in rep.rows} == {
        "/tf": ("tf2_msgs/msg/TFMessage", 517),
        "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
    }
    assert all(r.use == "not used" for r in rep.rows)
    assert rep.row("/tf").rate_hz == pytest.approx(10.0, rel=0.01)
    assert isinstance(rep.error, ReaderError) and "no stream furrow can use" in str(rep.error)
    with pytest.raises(ReaderError, match="no stream furrow can use"):
        read_run(path)


def test_nav2_mcap_by_inspect(data_root):
    path = data_root / "rosbags" / "nav2_turtlebot_sim.mcap"
    rep = inspect_input(path)
    assert rep.kind == "ros2-mcap" and rep.error is None
    assert {r.topic: r.count for r in rep.rows} == {
        "/odom": 2639,
        "/tf": 5422,
        "/tf_static": 1,
        "/amcl_pose": 135,
    }
    assert rep.row("/odom").stream == "wheel_odom"
    run = read_run(path)
    assert len(run.wheel_odom) == 2639 and run.wheel_odom.quat_wxyz is not None
