"""The Run data model validates itself on construction."""

import numpy as np
import pytest

from furrow.errors import DataError
from furrow.streams import ImuData, Run, WheelData


def _imu(n=10, **kw):
    t = np.arange(n, dtype=np.int64) * 10_000_000
    args = dict(t_ns=t, gyro_rad_s=np.zeros((n, 3)), accel_m_s2=np.tile([0, 0, 9.8], (n, 1)))
    args.update(kw)
    return ImuData(**args)


def test_nan_imu_sample_names_stream_and_index():
    acc = np.tile([0.0, 0, 9.8], (10, 1))
    acc[4, 1] = np.nan
    with pytest.raises(DataError, match=r"imu: accel_m_s2 has a non-finite value .* at sample 4"):
        _imu(accel_m_s2=acc)


def test_time_backwards():
    t = np.array([0, 10, 20, 15, 30], dtype=np.int64)
    with pytest.raises(DataError, match=r"imu: timestamps must increase; sample 3"):
        _imu(n=5, t_ns=t)


def test_empty_stream_and_empty_run():
    with pytest.raises(DataError, match="wheels: the stream is empty"):
        WheelData(t_ns=np.zeros(0, np.int64), omega_rad_s=np.zeros((0, 4)))
    with pytest.raises(DataError, match="run 'x' is empty"):
        Run(name="x")


def test_shapes_checked():
    with pytest.raises(DataError, match=r"gyro_rad_s has shape \(10, 2\)"):
        _imu(gyro_rad_s=np.zeros((10, 2)))
    with pytest.raises(DataError, match="2 \\(per side\\) or 4 columns"):
        WheelData(t_ns=np.arange(3, dtype=np.int64), omega_rad_s=np.zeros((3, 3)))


def test_side_means():
    w = WheelData(
        t_ns=np.arange(2, dtype=np.int64), omega_rad_s=np.array([[1, 3, 5, 7], [2, 2, 4, 4.0]])
    )
    assert np.allclose(w.side_omega_rad_s(), [[2, 6], [2, 4]])
    assert np.allclose(w.mean_omega_rad_s(), [4, 3])
