import numpy as np
from scipy.spatial.transform import Rotation

from furrow.config import rpy_to_matrix
from furrow.estimation.attitude import rpy_from_quat_wxyz, tilt_from_accel
from furrow.io.ground_truth import read_ground_truth, write_ground_truth
from furrow.streams import GroundTruth


def test_rpy_from_quat_and_accel_agree_with_eq14():
    rng = np.random.default_rng(0)
    rpy = rng.uniform([-0.5, -0.5, -3], [0.5, 0.5, 3], (50, 3))
    R = np.stack([rpy_to_matrix(*a) for a in rpy])
    q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    assert np.allclose(rpy_from_quat_wxyz(q), rpy)
    f = np.einsum("nji,j->ni", R, [0, 0, 9.81])  # R^T g: what a still accelerometer reads
    assert np.allclose(tilt_from_accel(f), rpy[:, :2])


def test_ground_truth_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    n = 20
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    gt = GroundTruth(
        t_ns=np.arange(n, dtype=np.int64) * 117_647_059 + 1_700_000_000_000_000_000,
        position_xyz_m=rng.normal(size=(n, 3)),
        quat_wxyz=q,
        slip=rng.uniform(0, 0.1, n),
        labels=np.array(["gravel"] * 10 + ["dirt_road"] * 10, dtype=object),
        extra={"speed": rng.uniform(0, 1, n)},
    )
    back = read_ground_truth(write_ground_truth(gt, tmp_path / "ground_truth.csv"))
    assert np.array_equal(back.t_ns, gt.t_ns)
    for name in ("position_xyz_m", "quat_wxyz", "slip"):
        assert np.array_equal(getattr(back, name), getattr(gt, name))
    assert list(back.labels) == list(gt.labels)
    assert np.array_equal(back.extra["speed"], gt.extra["speed"])
