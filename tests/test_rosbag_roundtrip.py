"""Bag writer -> bag reader round trips (ROS1 and ROS2 mcap), stereo pairs read lazily."""

from __future__ import annotations

import pickle
import tracemalloc

import numpy as np
import pytest
from test_rosbag_errors import T0_NS, Msgs, write_bag

from furrow.config import config_from_dict
from furrow.errors import ReaderError, WriterError
from furrow.io import read_run
from furrow.io.bagwriter import write_run
from furrow.io.ground_truth import GROUND_TRUTH_FILE
from furrow.streams import (
    GnssData,
    GroundTruth,
    ImuData,
    Run,
    StereoCalibration,
    StereoSequence,
    WheelData,
    WheelOdometry,
)

CALIB = StereoCalibration(
    fx=420.5, fy=421.25, cx=160.0, cy=120.5, baseline_m=0.12, width=64, height=48
)
FMTS = {"ros1": "run.bag", "mcap": "run.mcap"}


def _times(rng, n: int, rate_hz: float) -> np.ndarray:
    return T0_NS + np.arange(n, dtype=np.int64) * int(1e9 / rate_hz) + rng.integers(0, 999, n)


def _unit_quats(rng, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


class Images:
    """Deterministic random stereo images made on demand (nothing is held in memory)."""

    def __init__(self, h: int, w: int, colour_right: bool = False) -> None:
        self.h, self.w, self.colour_right = h, w, colour_right

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(1000 + i)
        left = rng.integers(0, 256, (self.h, self.w, 3), dtype=np.uint8)
        shape = (self.h, self.w, 3) if self.colour_right else (self.h, self.w)
        return left, rng.integers(0, 256, shape, dtype=np.uint8)


def full_run(n_frames: int = 6, h: int = 48, w: int = 64) -> Run:
    rng = np.random.default_rng(7)
    calib = StereoCalibration(
        fx=CALIB.fx, fy=CALIB.fy, cx=CALIB.cx, cy=CALIB.cy, baseline_m=0.12, width=w, height=h
    )
    t_gt = _times(rng, 30, 10)
    return Run(
        name="full",
        imu=ImuData(
            _times(rng, 120, 100),
            rng.normal(size=(120, 3)),
            rng.normal(size=(120, 3)) + [0, 0, 9.8],
            _unit_quats(rng, 120),
        ),
        wheels=WheelData(_times(rng, 60, 50), rng.normal(3, 1, (60, 4)), rng.normal(2, 1, (60, 4))),
        wheel_odom=WheelOdometry(
            _times(rng, 25, 20),
            rng.normal(size=25),
            rng.normal(size=25),
            rng.normal(size=(25, 3)),
            _unit_quats(rng, 25),
        ),
        gnss=GnssData(
            _times(rng, 8, 5),
            rng.normal(size=(8, 3)) * 50,
            np.tile(np.array([[1.0, 0.1, 0.0], [0.1, 2.0, 0.0], [0.0, 0.0, 4.0]]), (8, 1, 1)),
            (42.375812, -71.147394666, 7.3),
        ),
        stereo=StereoSequence(_times(rng, n_frames, 10), calib, Images(h, w)),
        ground_truth=GroundTruth(
            t_gt, rng.normal(size=(30, 3)), _unit_quats(rng, 30), rng.uniform(0, 0.3, 30)
        ),
    )


def assert_runs_equal(a: Run, b: Run) -> None:
    """Equal to the ns and exactly, except where float maths in between cannot be exact."""
    for name in ("imu", "wheels", "wheel_odom", "gnss", "ground_truth"):
        sa, sb = getattr(a, name), getattr(b, name)
        assert (sa is None) == (sb is None), name
        if sa is None:
            continue
        np.testing.assert_array_equal(sa.t_ns, sb.t_ns)
        assert sb.t_ns.dtype == np.int64
        for f in sa.__dataclass_fields__:
            va, vb = getattr(sa, f), getattr(sb, f)
            if not isinstance(va, np.ndarray) or f == "t_ns":
                continue
            if name == "gnss" and f == "position_enu_m":
                # ENU -> lat/lon/alt (float64 degrees) -> ENU: exact to float precision only
                np.testing.assert_allclose(vb, va, rtol=0, atol=1e-8, err_msg=f"{name}.{f}")
            elif name == "imu" and f == "quat_wxyz":
                # ImuData renormalises on construction, which moves a unit quaternion by <= 1 ulp
                np.testing.assert_allclose(vb, va, rtol=0, atol=4e-16, err_msg=f"{name}.{f}")
            else:
                np.testing.assert_array_equal(vb, va, err_msg=f"{name}.{f}")
    if a.gnss is not None:
        assert b.gnss.origin_lla == a.gnss.origin_lla
    assert (a.stereo is None) == (b.stereo is None)
    if a.stereo is not None:
        np.testing.assert_array_equal(a.stereo.t_ns, b.stereo.t_ns)
        assert b.stereo.calibration == a.stereo.calibration


@pytest.mark.parametrize("fmt", sorted(FMTS))
def test_round_trip_every_stream(fmt, tmp_path):
    run = full_run()
    bag = write_run(run, tmp_path / FMTS[fmt], fmt=fmt)
    assert bag == tmp_path / FMTS[fmt] and bag.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([bag.name, GROUND_TRUTH_FILE])
    back = read_run(bag)
    assert back.metadata["format"] == ("ros1" if fmt == "ros1" else "ros2-mcap")
    assert_runs_equal(run, back)
    for (t0, l0, r0), (t1, l1, r1) in zip(run.stereo, back.stereo, strict=True):
        assert t0 == t1
        assert l1.shape == (48, 64, 3) and r1.shape == (48, 64) and l1.dtype == np.uint8
        np.testing.assert_array_equal(l1, l0)  # PNG: byte-identical pixels
        np.testing.assert_array_equal(r1, r0)


def test_jpeg_images_are_close(tmp_path):
    run = full_run(n_frames=3, h=96, w=128)
    smooth = Run(
        name="smooth",
        stereo=StereoSequence(
            run.stereo.t_ns,
            run.stereo.calibration,
            lambda i: (
                np.dstack([np.tile(np.arange(128, dtype=np.uint8), (96, 1))] * 3),
                np.tile(np.arange(96, dtype=np.uint8)[:, None], (1, 128)),
            ),
        ),
    )
    back = read_run(write_run(smooth, tmp_path / "j.mcap", image_format="jpeg"))
    for (_, l0, r0), (_, l1, r1) in zip(smooth.stereo, back.stereo, strict=True):
        assert l1.shape == l0.shape and r1.shape == r0.shape
        assert np.abs(l1.astype(int) - l0).mean() < 2.0
        assert np.abs(r1.astype(int) - r0).mean() < 2.0


def test_simulator_folder_layout(tmp_path):
    """``furrow simulate`` output: DIR/run.mcap beside DIR/ground_truth.csv; read DIR."""
    run = full_run(n_frames=2)
    out = tmp_path / "sim_run"
    out.mkdir()
    write_run(run, out / "run.mcap", fmt="mcap", config=None, image_format="png")
    back = read_run(out)
    assert back.name == "sim_run"
    np.testing.assert_array_equal(back.ground_truth.slip, run.ground_truth.slip)
    np.testing.assert_array_equal(back.ground_truth.position_xyz_m, run.ground_truth.position_xyz_m)


def test_round_trip_side_wheels_no_orientation_no_pose(tmp_path):
    rng = np.random.default_rng(2)
    run = Run(
        name="sides",
        imu=ImuData(_times(rng, 20, 50), rng.normal(size=(20, 3)), rng.normal(size=(20, 3))),
        wheels=WheelData(_times(rng, 10, 15), rng.normal(size=(10, 2)), None),
        wheel_odom=WheelOdometry(_times(rng, 5, 10), rng.normal(size=5), rng.normal(size=5)),
    )
    for fmt in FMTS:
        back = read_run(write_run(run, tmp_path / FMTS[fmt], fmt=fmt))
        assert back.imu.quat_wxyz is None
        assert back.wheels.omega_rad_s.shape == (10, 2) and back.wheels.current_a is None
        assert back.wheel_odom.position_xyz_m is None and back.wheel_odom.quat_wxyz is None
        assert_runs_equal(run, back)


def test_configured_topics(tmp_path):
    cfg = config_from_dict(
        {
            "sensors": {
                "topics": {"imu": "/vn100/imu", "wheels": "/husky/joints", "gnss": "/gps/fix"}
            }
        }
    )
    run = full_run(n_frames=1)
    bag = write_run(run, tmp_path / "c.bag", fmt="ros1", config=cfg)
    back = read_run(bag, cfg)
    assert back.metadata["topics"]["imu"] == "/vn100/imu"
    assert back.metadata["topics"]["gnss"] == "/gps/fix"
    assert_runs_equal(run, back)
    # one topic per type: auto-detection finds the same topics without the config
    assert read_run(bag).metadata["topics"] == back.metadata["topics"]


def test_writer_errors(tmp_path):
    run = full_run(n_frames=1)
    with pytest.raises(WriterError, match="unknown bag format 'zip'"):
        write_run(run, tmp_path / "x.zip", fmt="zip")
    with pytest.raises(WriterError, match=r"x\.bag: a ROS1 \.bag needs fmt='ros1'"):
        write_run(run, tmp_path / "x.bag", fmt="mcap")
    with pytest.raises(WriterError, match="does not exist"):
        write_run(run, tmp_path / "nowhere" / "x.mcap")
    hw = (run.stereo.calibration.height, run.stereo.calibration.width)  # float, not uint8
    bad = Run(
        name="bad",
        stereo=StereoSequence(
            run.stereo.t_ns, run.stereo.calibration, lambda i: (np.zeros(hw), np.zeros(hw))
        ),
    )
    with pytest.raises(WriterError, match="images must be uint8"):
        write_run(bad, tmp_path / "bad.mcap")
    assert list(tmp_path.iterdir()) == []  # no partial bag, no temp file left behind
    cfg = config_from_dict({"sensors": {"topics": {"imu": "/x", "gnss": "/x"}}})
    with pytest.raises(WriterError, match="topic /x is set for two streams"):
        write_run(run, tmp_path / "dup.mcap", config=cfg)


@pytest.mark.parametrize("fmt", sorted(FMTS))
def test_stereo_is_lazy_and_streams(fmt, tmp_path):
    """Writing, reading and iterating a stereo bag: memory stays flat as the run goes on."""
    n, h, w = 40, 240, 320
    run = Run(
        name="big",
        stereo=StereoSequence(
            T0_NS + np.arange(n, dtype=np.int64) * 100_000_000,
            StereoCalibration(fx=300, fy=300, cx=160, cy=120, baseline_m=0.2, width=w, height=h),
            Images(h, w, colour_right=True),
        ),
    )
    pair_bytes = 2 * h * w * 3
    total = n * pair_bytes  # 18.4 MB of pixels; the bag is as large (noise does not compress)
    warm = read_run(write_run(full_run(n_frames=2), tmp_path / ("warm" + FMTS[fmt]), fmt=fmt))
    list(warm.stereo)  # imports and typestores outside the measurement
    tracemalloc.start()
    try:
        bag = write_run(run, tmp_path / FMTS[fmt], fmt=fmt)
        peak_write = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        back = read_run(bag)
        peak_read = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        pairs = iter(back.stereo)
        for _ in range(10):
            next(pairs)
        peak_first = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        last = None
        for pair in pairs:
            last = pair
        peak_rest = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert bag.stat().st_size > 0.9 * total
    np.testing.assert_array_equal(last[1], run.stereo.pair(n - 1)[0])
    np.testing.assert_array_equal(last[2], run.stereo.pair(n - 1)[1])
    assert peak_write < 0.4 * total, peak_write
    assert peak_read < 0.4 * total, peak_read
    assert peak_first < 0.5 * total, peak_first
    # 30 more pairs need no more memory than the first 10 (within one pair)
    assert peak_rest < peak_first + pair_bytes, (peak_first, peak_rest)


def test_random_access_and_pickle(tmp_path):
    run = full_run(n_frames=25)
    back = read_run(write_run(run, tmp_path / "r.mcap"))
    for i in (7, 2, 24, 3, 4, 5, 0, 24):
        np.testing.assert_array_equal(back.stereo.pair(i)[0], run.stereo.pair(i)[0])
        np.testing.assert_array_equal(back.stereo.pair(i)[1], run.stereo.pair(i)[1])
    clone = pickle.loads(pickle.dumps(back.stereo))  # e.g. sent to a dask worker
    np.testing.assert_array_equal(clone.pair(11)[0], run.stereo.pair(11)[0])
    with pytest.raises(IndexError):
        back.stereo.pair(25)


# --------------------------------------------------------------------------- raw Image bags


def _image_msg(m: Msgs, t_ns: int, img: np.ndarray, encoding: str, pad: int = 0):
    h, w = img.shape[:2]
    row = img.reshape(h, -1)
    step = row.shape[1] + pad
    data = np.zeros((h, step), dtype=np.uint8)
    data[:, : row.shape[1]] = row
    return m.T["sensor_msgs/msg/Image"](
        header=m.header(t_ns, "cam"),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=data.ravel(),
    )


def _info_msg(m: Msgs, t_ns: int, fx: float, tx: float, ros1: bool):
    T = m.T
    P = np.array([fx, 0, 32, tx, 0, fx, 24, 0, 0, 0, 1, 0], dtype=np.float64)
    K = np.array([fx, 0, 32, 0, fx, 24, 0, 0, 1], dtype=np.float64)
    names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    roi = T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return T["sensor_msgs/msg/CameraInfo"](
        header=m.header(t_ns, "cam"),
        height=48,
        width=64,
        distortion_model="plumb_bob",
        binning_x=0,
        binning_y=0,
        roi=roi,
        **dict(zip(names, (np.zeros(5), K, np.eye(3).ravel(), P), strict=True)),
    )


@pytest.mark.parametrize("ros1", [True, False])
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_raw_images_and_camera_info(encoding, ros1, tmp_path):
    m = Msgs(ros1)
    rng = np.random.default_rng(0)
    shape = (48, 64) if encoding == "mono8" else (48, 64, 3)
    imgs = [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(4)]
    image = "sensor_msgs/msg/Image"
    info = "sensor_msgs/msg/CameraInfo"
    msgs = []
    for i, img in enumerate(imgs):
        t = T0_NS + i * 100_000_000
        msgs += [
            ("/cam/left/image_rect", image, t, _image_msg(m, t, img, encoding, pad=3)),
            ("/cam/right/image_rect", image, t + 5, _image_msg(m, t, img[::-1].copy(), encoding)),
            ("/cam/left/camera_info", info, t, _info_msg(m, t, 400.0, 0.0, ros1)),
            ("/cam/right/camera_info", info, t, _info_msg(m, t, 400.0, -400.0 * 0.25, ros1)),
        ]
    bag = write_bag(tmp_path / ("raw.bag" if ros1 else "raw.mcap"), msgs, ros1=ros1)
    run = read_run(bag)
    st = run.stereo
    assert len(st) == 4 and st.calibration.baseline_m == pytest.approx(0.25)
    assert (st.calibration.fx, st.calibration.width, st.calibration.height) == (400.0, 64, 48)
    assert st.calibration.rectified
    left, right = st.pair(2)
    want = imgs[2][..., ::-1] if encoding == "bgr8" else imgs[2]  # furrow returns RGB
    np.testing.assert_array_equal(left, want)
    np.testing.assert_array_equal(right, want[::-1])


def test_stereo_pairs_by_header_stamp(tmp_path):
    """Right frames 3 ms late, one left frame without a partner: 4 pairs, on left stamps."""
    m = Msgs()
    img = np.zeros((48, 64), dtype=np.uint8)
    image = "sensor_msgs/msg/Image"
    msgs = []
    for i in range(5):
        t = T0_NS + i * 100_000_000
        lm = _image_msg(m, t, img + i, "mono8")
        msgs.append(("/left/image", image, t, lm))
        if i != 2:
            rm = _image_msg(m, t + 3_000_000, img + 10 * i, "mono8")
            msgs.append(("/right/image", image, t + 3_000_000, rm))
    cfg = config_from_dict(
        {
            "sensors": {
                "stereo": {"fx": 300, "fy": 300, "cx": 32, "cy": 24, "baseline_m": 0.1}
                | {"width": 64, "height": 48}
            }
        }
    )
    bag = write_bag(tmp_path / "pairs.bag", msgs)
    run = read_run(bag, cfg)
    np.testing.assert_array_equal(run.stereo.t_ns, T0_NS + np.array([0, 1, 3, 4]) * 100_000_000)
    left, right = run.stereo.pair(2)
    assert left[0, 0] == 3 and right[0, 0] == 30
    assert run.stereo.calibration.baseline_m == 0.1  # from sensors.stereo: no CameraInfo
    with pytest.raises(ReaderError, match=r"no sensor_msgs/CameraInfo .* give sensors\.stereo"):
        read_run(bag)


@pytest.mark.parametrize("ros1", [True, False])
def test_lazy_access_reads_on_and_seeks(ros1, tmp_path, monkeypatch):
    """Right images received 1.5 frames late: sequential reading never seeks back (the early
    left frames are kept on the way); random access seeks and still finds every pair."""
    from furrow.io.rosbag import BagImageLoader

    m = Msgs(ros1)
    n, period = 30, 100_000_000
    image = "sensor_msgs/msg/Image"
    msgs = []
    for i in range(n):
        t = T0_NS + i * period
        img = np.full((48, 64), i, dtype=np.uint8)
        msgs.append(("/left/image_rect", image, t, _image_msg(m, t, img, "mono8")))
        late = t + 3 * period // 2
        msgs.append(("/right/image_rect", image, late, _image_msg(m, t, img + 100, "mono8")))
        msgs.append(
            (
                "/left/camera_info",
                "sensor_msgs/msg/CameraInfo",
                t,
                _info_msg(m, t, 300.0, 0.0, ros1),
            )
        )
        msgs.append(
            (
                "/right/camera_info",
                "sensor_msgs/msg/CameraInfo",
                t,
                _info_msg(m, t, 300.0, -30.0, ros1),
            )
        )
    msgs.sort(key=lambda x: x[2])
    bag = write_bag(tmp_path / ("late.bag" if ros1 else "late.mcap"), msgs, ros1=ros1)
    run = read_run(bag)
    assert len(run.stereo) == n and run.stereo.calibration.baseline_m == pytest.approx(0.1)
    seeks = []
    restart = BagImageLoader._restart
    monkeypatch.setattr(
        BagImageLoader, "_restart", lambda self, t: (seeks.append(t), restart(self, t))
    )
    for i, (_, left, right) in enumerate(run.stereo):
        assert left[0, 0] == i and right[0, 0] == i + 100
    assert len(seeks) == 1  # one seek to the start, then read on
    order = [17, 3, 3, 29, 0, 28, 29, 12]
    for i in order:
        left, right = run.stereo.pair(i)
        assert left[0, 0] == i and right[0, 0] == i + 100
    assert 1 < len(seeks) <= 1 + len(order)


@pytest.mark.parametrize("fmt", sorted(FMTS))
@pytest.mark.parametrize(("status", "cov_type"), [(0, 1), (1, 2), (2, 3)])
def test_gnss_status_round_trips(fmt, status, cov_type, tmp_path):
    """Each fix's NavSatStatus status and service and its covariance type come back as
    written; fixes with status -1 (no fix) are dropped by the reader."""
    rng = np.random.default_rng(status)
    n = 8
    s = np.full(n, status)
    s[3] = -1
    run = Run(
        name="fixes",
        imu=ImuData(_times(rng, 20, 50), rng.normal(size=(20, 3)), rng.normal(size=(20, 3))),
        gnss=GnssData(
            _times(rng, n, 5),
            rng.normal(size=(n, 3)) * 50,
            np.tile(np.diag([0.25, 0.25, 1.0]), (n, 1, 1)),
            (42.375812, -71.147394666, 7.3),
            status=s,
            service=np.full(n, 1 | 8),  # GPS + Galileo
            cov_type=np.full(n, cov_type),
        ),
    )
    back = read_run(write_run(run, tmp_path / FMTS[fmt], fmt=fmt)).gnss
    keep = s >= 0
    assert len(back) == n - 1
    np.testing.assert_array_equal(back.t_ns, run.gnss.t_ns[keep])
    np.testing.assert_array_equal(back.status, np.full(n - 1, status))
    np.testing.assert_array_equal(back.service, np.full(n - 1, 9))
    np.testing.assert_array_equal(back.cov_type, np.full(n - 1, cov_type))


def test_gnss_without_status_is_written_as_fix(tmp_path):
    """A GnssData without status (e.g. from a CSV) goes out as FIX, GPS, covariance KNOWN."""
    back = read_run(write_run(full_run(n_frames=1), tmp_path / "r.mcap")).gnss
    assert (back.status == 0).all() and (back.service == 1).all() and (back.cov_type == 3).all()
