"""Stereo ground points and patch footprints (paper Section 6.1)."""

import numpy as np
import pandas as pd

from furrow.config import FurrowConfig
from furrow.features.colour import COLOUR_FEATURES, c1c2c3, colour_moments
from furrow.features.geometry import GEOMETRIC_FEATURES, geometric_features
from furrow.features.patches import (
    GroundPointCloud,
    assign_points_to_patches,
    disparity_points,
    exteroceptive_features,
    patch_footprints,
    select_frames,
)
from furrow.streams import StereoCalibration

CFG = FurrowConfig()


def _straight_poses(n=200, yaw=0.3, speed=0.5, dt=0.1):
    t = (np.arange(n) * dt * 1e9).astype(np.int64)
    T = np.tile(np.eye(4), (n, 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    d = np.arange(n) * dt * speed
    T[:, 0, 3], T[:, 1, 3] = c * d, s * d
    return t, T


def test_footprints_follow_the_path_and_heading():
    t, T = _straight_poses()
    table = pd.DataFrame({"t_start_ns": [t[0], t[14]], "t_end_ns": [t[14], t[28]]})
    fp = patch_footprints(table, t, T, CFG)
    assert np.allclose(fp["yaw_rad"], 0.3)
    assert np.allclose(np.hypot(fp["centre_x_m"], fp["centre_y_m"]), [0.35, 1.05])
    assert (fp["length_m"] == 0.7).all() and (fp["width_m"] == 0.7).all()


def test_points_go_to_the_oriented_rectangle_seen_before_entry():
    t, T = _straight_poses()
    table = pd.DataFrame({"t_start_ns": [t[0], t[14], t[28]], "t_end_ns": [t[14], t[28], t[42]]})
    fp = patch_footprints(table, t, T, CFG)
    yaw = 0.3
    fwd, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    # along-track 1.05 m is the centre of patch 1; across 0.30 m inside, 0.40 m outside
    pts = np.array([fwd * 1.05 + left * 0.30, fwd * 1.05 + left * 0.40, fwd * 1.70, fwd * 1.70])
    xyz = np.column_stack([pts, np.zeros(4)])
    seen = np.array([t[0], t[0], t[0], t[35]])  # last one seen after the vehicle entered patch 2
    g = assign_points_to_patches(GroundPointCloud(xyz, np.zeros((4, 3), np.uint8), seen), fp)
    assert list(g) == [1, -1, 2, -1]


def test_disparity_points_recover_a_fronto_parallel_plane():
    rng = np.random.default_rng(0)
    h, w, d = 120, 200, 16
    tex = (rng.uniform(0, 255, (h, w + d))).astype(np.uint8)
    import cv2

    tex = cv2.GaussianBlur(tex, (3, 3), 0)
    left = np.ascontiguousarray(tex[:, :w])
    right = np.ascontiguousarray(tex[:, d:])  # tex[u] is at u in left, u - d in right
    calib = StereoCalibration(
        fx=200.0, fy=200.0, cx=100.0, cy=60.0, baseline_m=0.24, width=w, height=h
    )
    xyz, rgb = disparity_points(left, right, calib, max_range_m=10.0)
    z_true = 200.0 * 0.24 / d
    assert len(xyz) > 500
    assert np.median(np.abs(xyz[:, 2] - z_true)) < 0.01 * z_true
    assert rgb.shape == (len(xyz), 3) and rgb.dtype == np.uint8


def test_exteroceptive_features_equal_per_patch_computation():
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(300, 3)) * [0.3, 0.3, 0.01]
    rgb = rng.integers(0, 255, (300, 3)).astype(np.uint8)
    group = np.repeat([0, 1, -1], 100)
    group[:5] = 2  # patch 2 gets 5 points: below min_points
    df = exteroceptive_features(GroundPointCloud(xyz, rgb, np.zeros(300, np.int64)), group, 4, 50)
    m = group == 1
    assert np.allclose(df.loc[1, COLOUR_FEATURES].to_numpy(float), colour_moments(c1c2c3(rgb[m])))
    assert np.allclose(df.loc[1, GEOMETRIC_FEATURES].to_numpy(float), geometric_features(xyz[m]))
    assert list(df["valid_colour"]) == [True, True, False, False]
    assert list(df["n_points"]) == [95, 100, 5, 0]


def test_select_frames_every_spacing():
    t, T = _straight_poses(n=100, speed=0.5, dt=0.1)  # 5 cm per frame
    idx = select_frames(t, t, T, spacing_m=0.35)
    assert idx[0] == 0 and np.all(np.diff(idx) == 7)
