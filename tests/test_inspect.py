"""furrow inspect (library and CLI)."""

import math

import numpy as np
import pytest
from test_rosbag_errors import IMU, T0_NS, Msgs, imu_series, write_bag
from test_rosbag_roundtrip import full_run

from furrow.errors import DataError
from furrow.io.bagwriter import write_run
from furrow.jobs.inspect import inspect_input, render_table, stream_stats


def test_stream_stats_counts_gaps():
    t = np.arange(100, dtype=np.int64) * 10_000_000  # 100 Hz
    t[60:] += 45_000_000  # one 55 ms gap (> 3 periods)
    s = stream_stats(t)
    assert s["count"] == 100 and s["gaps"] == 1
    assert s["period_s"] == pytest.approx(0.01)
    assert s["max_gap_s"] == pytest.approx(0.055)
    assert s["duration_s"] == pytest.approx(1.035)
    assert s["rate_hz"] == pytest.approx(99 / 1.035)
    one = stream_stats([5])
    assert one["count"] == 1 and math.isnan(one["rate_hz"]) and one["gaps"] == 0


def test_bag_lists_every_topic_and_gaps(tmp_path):
    m = Msgs()
    msgs = imu_series(m, 50, rate_hz=50.0)
    msgs = msgs[:20] + msgs[30:]  # a 0.22 s hole in a 50 Hz stream
    pose = "geometry_msgs/msg/PoseStamped"
    msgs += [
        ("/goal", pose, T0_NS + i * 250_000_000, m.pose(T0_NS + i * 250_000_000)) for i in range(4)
    ]
    bag = write_bag(tmp_path / "gaps.bag", sorted(msgs, key=lambda x: x[2]))
    rep = inspect_input(bag)
    assert rep.error is None
    imu, goal = rep.row("/imu/data"), rep.row("/goal")
    assert (imu.stream, imu.msgtype, imu.count, imu.gaps) == ("imu", IMU, 40, 1)
    assert imu.max_gap_s == pytest.approx(0.22)
    assert imu.rate_hz == pytest.approx(39 / 0.98)
    assert (goal.stream, goal.use, goal.count, goal.gaps) == ("", "not used", 4, 0)
    assert "roll/pitch" in imu.use
    table = render_table(rep)
    assert table.row_count == 2


def test_bag_with_bad_samples_keeps_rows_and_error(tmp_path):
    m = Msgs()
    msgs = imu_series(m, 10)
    t = msgs[5][2]
    msgs[5] = ("/imu/data", IMU, t, m.imu(t, accel=(0.0, float("inf"), 0.0), seq=5))
    rep = inspect_input(write_bag(tmp_path / "inf.bag", msgs))
    assert rep.row("/imu/data").count == 10
    assert isinstance(rep.error, DataError) and "accel_m_s2" in str(rep.error)


def test_written_run_inspects_every_stream(tmp_path):
    run = full_run(n_frames=4)
    bag = write_run(run, tmp_path / "full.mcap")
    rep = inspect_input(bag)
    assert rep.error is None
    streams = {r.stream: r for r in rep.rows}
    assert set(streams) == {
        "imu", "wheels", "wheel_odom", "gnss", "gnss_origin", "left_image", "right_image",
        "left_info", "right_info", "ground_truth",
    }  # fmt: skip
    assert streams["imu"].count == 120 and streams["left_image"].count == 4
    assert streams["gnss_origin"].topic == "/fix/enu_origin"
    assert streams["ground_truth"].count == 30
    assert "stereo: 4 pairs matched by header stamp" in rep.notes


def test_kitti_and_csv_inputs(data_root):
    kitti = inspect_input(data_root / "kitti_stereo_seq1")
    assert kitti.kind == "kitti"
    st = kitti.row("stereo")
    assert st.count == 51 and st.rate_hz == pytest.approx(10.0) and st.gaps == 0
    assert kitti.row("ground_truth").count == 51
    vulpi = inspect_input(data_root / "vulpi_husky")
    assert vulpi.kind == "proprio_csv" and vulpi.runs == 18 and len(vulpi.rows) == 36
    imu = vulpi.row("PLOUGHED/1: imu")
    assert imu.rate_hz == pytest.approx(50.0, rel=0.01) and imu.topic == "PLOUGHED"
    assert vulpi.row("PLOUGHED/1: wheels").rate_hz == pytest.approx(15.0, rel=0.01)
