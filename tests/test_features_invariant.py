"""Appearance that does not follow the light (issue 25): colour constancy, shading
flattening, the ``colour_inv`` features and their crops of the near-range patches."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from furrow.config import FurrowConfig
from furrow.errors import DataError
from furrow.features.colour import (
    c1c2c3,
    colour_constancy,
    colour_inv_features,
    colour_moments,
    flatten_shading,
    illuminant,
    lit_mask,
)
from furrow.features.patch_images import patch_image_features
from furrow.features.sets import COLOUR_INV_FEATURES, FEATURE_SETS, MODALITIES
from furrow.streams import StereoCalibration, StereoSequence


def _ground_patch(seed: int = 0, shape=(48, 64)) -> np.ndarray:
    """A textured soil-like patch: brown base, brighter grey-beige stones, noise (float RGB)."""
    rng = np.random.default_rng(seed)
    img = np.empty((*shape, 3))
    img[:] = [150.0, 120.0, 90.0]
    stones = rng.random(shape) < 0.25
    img[stones] = [190.0, 182.0, 170.0]
    return img + rng.normal(0, 3.0, img.shape)


def _under(img: np.ndarray, gain) -> np.ndarray:
    """The scene under another light / white balance: a diagonal gain, 8-bit camera."""
    return np.clip(np.round(img * np.asarray(gain)), 0, 255).astype(np.uint8)


WARM, COLD = (1.08, 1.0, 0.92), (0.92, 1.03, 1.08)


def test_illuminant_grey_world_and_max_rgb():
    px = np.array([[100.0, 50.0, 25.0], [50.0, 50.0, 75.0]])
    e1 = illuminant(px, p=1)
    assert np.allclose(e1, np.array([75.0, 50.0, 50.0]) / (175 / 3))
    assert np.isclose(illuminant(px, p=1).mean(), 1.0)
    einf = illuminant(px, p=np.inf)
    assert np.allclose(einf, np.array([100.0, 50.0, 75.0]) / 75.0)
    assert np.allclose(illuminant(np.zeros((0, 3))), 1.0)  # no pixel: neutral


def test_colour_constancy_under_two_white_balances():
    """The paper's c1c2c3 moments move with the white balance; after the correction by the
    frame's own ground they agree within a tolerance, for the patch and the invariant set."""
    frame = _ground_patch(1, (96, 128))
    patch = frame[40:88, 30:94]
    a, b = _under(frame, WARM), _under(frame, COLD)
    pa, pb = a[40:88, 30:94], b[40:88, 30:94]
    raw_a = colour_moments(c1c2c3(pa.reshape(-1, 3)))
    raw_b = colour_moments(c1c2c3(pb.reshape(-1, 3)))
    assert abs(raw_a[0] - raw_b[0]) > 0.05  # c1 mean differs by > 0.05 rad before
    cc_a = colour_moments(c1c2c3(colour_constancy(pa, reference=a).reshape(-1, 3)))
    cc_b = colour_moments(c1c2c3(colour_constancy(pb, reference=b).reshape(-1, 3)))
    assert np.allclose(cc_a[[0, 4, 8]], cc_b[[0, 4, 8]], atol=3e-3)  # means, rad
    assert np.allclose(cc_a[[1, 5, 9]], cc_b[[1, 5, 9]], rtol=0.1, atol=1e-5)  # variances
    fa = colour_inv_features(pa, reference=a)
    fb = colour_inv_features(pb, reference=b)
    assert fa.shape == (len(COLOUR_INV_FEATURES),) and np.isfinite(fa).all()
    n_lbp = sum(c.startswith("lbp") for c in COLOUR_INV_FEATURES)
    assert np.allclose(fa[:-n_lbp], fb[:-n_lbp], rtol=0.05, atol=0.01)
    assert np.allclose(fa[-n_lbp:] ** 2, fb[-n_lbp:] ** 2, atol=0.02)  # the LBP histograms
    # and the corrected patch is near the patch under a neutral light
    neutral = colour_moments(c1c2c3(colour_constancy(patch, reference=frame).reshape(-1, 3)))
    assert np.allclose(cc_a[[0, 4, 8]], neutral[[0, 4, 8]], atol=3e-3)


def test_colour_constancy_checks_shape():
    with pytest.raises(DataError, match="RGB"):
        colour_constancy(np.zeros((4, 4, 2)))


def test_shadow_aware_sampling_of_a_patch_half_in_a_cloud_shadow():
    """A patch half in a cloud shadow (its right 40 % at 40 % of the light, a soft edge):
    the shaded part is dropped, and the brightness spread is that of the evenly lit patch;
    sampled whole, the shadow's edge would dominate it."""
    lit = _ground_patch(2, (60, 80))
    ramp = np.clip((np.arange(80) - 44) / 8.0, 0, 1)
    shaded = _under(lit * (1.0 - 0.6 * ramp)[None, :, None], (1, 1, 1))
    keep = lit_mask(shaded)
    assert keep[:, :30].all() and not keep[:, 56:].any()
    i = COLOUR_INV_FEATURES.index("luma_log_std")
    f_lit = colour_inv_features(_under(lit, (1, 1, 1)))
    f_aware = colour_inv_features(shaded)
    f_whole = colour_inv_features(shaded, shadow_aware=False)
    assert abs(f_aware[i] - f_lit[i]) < 0.02
    assert abs(f_aware[i] - f_lit[i]) < 0.5 * abs(f_whole[i] - f_lit[i])
    # an evenly lit patch is sampled whole; flattening keeps every pixel's chromaticity
    assert lit_mask(_under(lit, (1, 1, 1))).all()
    assert np.allclose(c1c2c3(flatten_shading(shaded)), c1c2c3(shaded), atol=1e-9)


def test_colour_inv_features_brightness_free_and_masked():
    img = _under(_ground_patch(3), (1, 1, 1))
    dim = _under(_ground_patch(3) * 0.6, (1, 1, 1))
    f, g = colour_inv_features(img), colour_inv_features(dim)
    assert np.allclose(f, g, rtol=0.1, atol=0.03)
    mask = np.zeros(img.shape[:2], bool)
    mask[8:40, 8:56] = True
    other = img.copy()
    other[~mask] = 0  # what lies outside the mask does not count
    assert np.allclose(colour_inv_features(img, mask), colour_inv_features(other, mask))


def test_colour_inv_is_a_colour_set():
    assert FEATURE_SETS["colour_inv"] == COLOUR_INV_FEATURES
    assert len(COLOUR_INV_FEATURES) == len(set(COLOUR_INV_FEATURES)) == 44
    assert MODALITIES["colour_inv"] == "colour"


def _flat_ground_stereo(cfg: FurrowConfig, colour_at) -> StereoSequence:
    """One frame of a camera over the flat ground z = 0 (body at the origin, facing +x)
    whose colour at world (x, y) is ``colour_at(x, y)``."""
    cal = StereoCalibration(
        fx=160.0, fy=160.0, cx=160.0, cy=120.0, baseline_m=0.1, width=320, height=240
    )
    T = cfg.sensors.T_body_cam()
    v, u = np.mgrid[0:240, 0:320].astype(float)
    d_cam = np.stack([(u - cal.cx) / cal.fx, (v - cal.cy) / cal.fy, np.ones_like(u)], axis=-1)
    d = d_cam @ T[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -T[2, 3] / d[..., 2]
    x, y = T[0, 3] + s * d[..., 0], T[1, 3] + s * d[..., 1]
    img = np.where((s > 0)[..., None], colour_at(x, y), 200).clip(0, 255).astype(np.uint8)
    return StereoSequence(np.array([0]), cal, lambda i: (img, img[..., 1]))


def test_patch_image_features_cut_the_footprint():
    cfg = FurrowConfig()

    def colour_at(x, y):
        red = (x > 1.3) & (x < 2.0) & (np.abs(y) < 0.35)
        return np.where(red[..., None], [200.0, 80.0, 60.0], [120.0, 120.0, 120.0])

    stereo = _flat_ground_stereo(cfg, colour_at)
    fp = pd.DataFrame(
        {
            "centre_x_m": [1.65, 2.4, 40.0],
            "centre_y_m": [0.0, 0.0, 0.0],
            "centre_z_m": [0.0, 0.0, 0.0],
            "yaw_rad": [0.0, 0.0, 0.0],
            "length_m": [0.6, 0.6, 0.6],
            "width_m": [0.6, 0.6, 0.6],
            "t_start_ns": [10, 10, 10],
        }
    )
    T_at = lambda t: np.repeat(np.eye(4)[None], len(np.atleast_1d(t)), axis=0)  # noqa: E731
    got = patch_image_features(stereo, [0], T_at, cfg.sensors.T_body_cam(), fp)
    c1 = COLOUR_INV_FEATURES.index("c1_mean_cc")
    assert np.isfinite(got[:2]).all()
    assert got[0, c1] > got[1, c1] + 0.2  # the red footprint is redder than the grey one
    assert np.isnan(got[2]).all()  # 40 m ahead: not seen whole at this resolution


def test_far_range_tiles_share_the_colour_constancy():
    """The far-range tiles' c1c2c3 statistics under two white balances: apart as they are,
    equal within a tolerance through the same colour_constancy (``constancy=True``)."""
    from furrow.farrange.tiles import TILE_FEATURES, tile_features

    frame = _ground_patch(4, (40, 64))
    ids = np.full(frame.shape[:2], -1)
    ids[8:24, :32], ids[8:24, 32:], ids[24:, :] = 0, 1, 2
    a, b = _under(frame, WARM), _under(frame, COLD)
    c1 = TILE_FEATURES.index(next(c for c in TILE_FEATURES if c.startswith("c1")))
    raw_a, _ = tile_features(a, ids, 3, constancy=False)
    raw_b, _ = tile_features(b, ids, 3, constancy=False)
    assert np.all(np.abs(raw_a[:, c1] - raw_b[:, c1]) > 0.05)
    fa, _ = tile_features(a, ids, 3, constancy=True)
    fb, _ = tile_features(b, ids, 3, constancy=True)
    assert np.allclose(fa[:, c1], fb[:, c1], atol=3e-3)
    assert np.allclose(fa[:, c1 + 6 :], fb[:, c1 + 6 :], atol=0.05)  # texture: as it was


def test_run_features_give_the_near_range_patches_colour_inv():
    """On a short simulated run, the pipeline's patches get the colour_inv set from their
    keyframe crops (all but those no keyframe saw whole before they were entered)."""
    import simruns

    from furrow.features.extract import run_features
    from furrow.graph import smooth_run
    from furrow.sim import build_run

    sim = build_run(
        simruns.appearance_off("train-ploughed"), seed=2, duration_s=16.0, resolution=(320, 240)
    )
    feats = run_features(sim.run, smooth_run(sim.run, sim.config), sim.config)
    t = feats.table
    ok = np.isfinite(t[COLOUR_INV_FEATURES].to_numpy(float)).all(axis=1)
    assert ok.sum() >= 0.75 * t["valid_colour"].sum() >= 6
    # after the per-frame colour constancy the means moved, and by one shift for all
    d = (t.loc[ok, "c1_mean"] - t.loc[ok, "c1_mean_cc"]).to_numpy()
    assert np.all(np.abs(d) > 0.01) and d.std() < 0.02
