"""Issue 16's appearance effects: on by default, each switch does what it says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from furrow.config import FurrowConfig, VehicleConfig
from furrow.features.colour import c1c2c3
from furrow.sim import SimSettings, default_catalogue, load_route
from furrow.sim.render import Lighting, StereoRenderer
from furrow.sim.route import centreline
from furrow.sim.seeding import stream
from furrow.sim.sensors import stereo_calibration
from furrow.sim.terrain import Terrain
from furrow.sim.texture import LUMA

EFFECTS = (
    "sun_spread",
    "cloud_cover",
    "white_balance",
    "cloud_shadows",
    "soil_patches",
    "element_patches",
    "colour_drift",
)
SUN = np.array([math.cos(math.radians(40)), 0.0, math.sin(math.radians(40))])


def only(*effects: str) -> SimSettings:
    return SimSettings(**{e: e in effects for e in EFFECTS})


@pytest.fixture(scope="module")
def ground():
    r = load_route("train-unploughed")
    return Terrain(r, centreline(r, stream(5, "route")), default_catalogue(), VehicleConfig(), 5)


def _renderer(ground, settings, lighting=None):
    cal = stereo_calibration(64, 48)
    light = lighting or Lighting(SUN, 1.0)
    T_bc = FurrowConfig().sensors.T_body_cam()
    return StereoRenderer(ground, cal, T_bc, light, 5, settings=settings, frame_period_s=0.1)


def _grid(step=0.05, size=12.0):
    g = np.arange(0.0, size, step, dtype=np.float32)
    x, y = np.meshgrid(g, g - size / 2)
    return x.ravel(), y.ravel()


def test_appearance_effects_are_on_by_default():
    s = SimSettings()
    assert all(s.appearance_on(e) for e in EFFECTS)
    assert not any(SimSettings(realism=False).appearance_on(e) for e in EFFECTS)
    assert not any(SimSettings(appearance=False).appearance_on(e) for e in EFFECTS)
    rng = np.random.default_rng(0)
    lights = [Lighting.random(rng, s) for _ in range(300)]
    el = np.degrees([math.asin(li.sun_dir[2]) for li in lights])
    assert el.min() < 20.0 and el.max() > 66.0  # wider than the 35-65 deg of before
    assert max(li.ambient for li in lights) > 0.8 and len({li.rgb_gain for li in lights}) > 1
    # off: the draws of before, the same light
    old = Lighting.random(np.random.default_rng(1))
    off = Lighting.random(np.random.default_rng(1), SimSettings(appearance=False))
    assert np.array_equal(old.sun_dir, off.sun_dir) and old.exposure == off.exposure
    assert off.ambient == old.ambient and off.rgb_gain == (1.0, 1.0, 1.0)


def test_moisture_darkens_and_straw_lightens(ground):
    x, y = _grid()
    plain = _renderer(ground, only()).ground_albedo(x, y) @ LUMA
    r = _renderer(ground, only("soil_patches"))
    got = r.ground_albedo(x, y) @ LUMA
    f = r._fields(x, y)
    no_straw = f[:, 4] < r._patch_thr[0, 1] - 1.0
    wet = (f[:, 3] > r._patch_thr[0, 0] + 1.0) & no_straw
    dry = (f[:, 3] < r._patch_thr[0, 0] - 1.0) & no_straw
    straw = (f[:, 4] > r._patch_thr[0, 1] + 1.0) & ~wet
    assert wet.sum() > 100 and straw.sum() > 100
    np.testing.assert_allclose(got[dry], plain[dry], rtol=1e-5)
    ratio = np.median(got[wet] / plain[wet])
    assert ratio == pytest.approx(1.0 - SimSettings().moisture_darkening, abs=0.02)
    assert np.median(got[straw] / plain[straw]) > 1.05
    # wet soil is more saturated, straw yellower (less blue against red)
    rgb_p, rgb_g = _renderer(ground, only()).ground_albedo(x, y), r.ground_albedo(x, y)
    sat = lambda c: (c.max(1) - c.min(1)) / c.max(1)  # noqa: E731
    assert np.median(sat(rgb_g[wet])) > np.median(sat(rgb_p[wet])) + 0.02
    assert np.median(rgb_g[straw, 2] / rgb_g[straw, 0]) < np.median(
        rgb_p[straw, 2] / rgb_p[straw, 0]
    )


def test_cloud_cover_lowers_contrast():
    # overcast (diffuse share 0.95): the stones' and clods' relief shading flattens
    from furrow.sim.texture import make_texture

    for name in ("gravel", "ploughed"):
        app = default_catalogue().classes[name].appearance
        contrast = []
        for amb in (0.45, 0.95):
            tile = make_texture(app, np.random.default_rng(0), 0.01, 256, SUN, amb)
            g = tile.grey[:256, :256]  # level 0
            contrast.append(float(g.std() / g.mean()))
        assert contrast[1] < 0.85 * contrast[0], name
    # and the slopes' sun shading (furrows, undulation) weakens with it
    rng = np.random.default_rng(3)
    light = [Lighting.random(rng, only("cloud_cover")) for _ in range(50)]
    cover = np.array([li.cloud for li in light])
    assert np.allclose([li.ambient for li in light], 0.45 + 0.55 * cover)


def test_cloud_shadows_darken_a_share_of_the_ground_and_move(ground):
    r = _renderer(ground, only("cloud_shadows"), Lighting(SUN, 1.0, 0.6, 0.5))
    x, y = _grid(step=1.0, size=120.0)
    sh = r.cloud_shadow(x, y, 0)
    assert 0.2 < np.mean(sh > 0.5 * SimSettings().cloud_shadow_depth) < 0.8
    assert sh.max() <= SimSettings().cloud_shadow_depth + 1e-6
    later = r.cloud_shadow(x, y, 50)  # 5 s later at 3 m/s
    assert np.mean(np.abs(later - sh)) > 0.02
    assert not np.any(_renderer(ground, only()).cloud_shadow(x, y, 0))


def test_colour_drift_spreads_the_colour_over_the_ground(ground):
    x, y = _grid(step=2.0, size=200.0)

    def spread(r):
        return c1c2c3(r.ground_albedo(x, y, 6.0)).std(axis=0)

    assert np.all(
        spread(_renderer(ground, only("colour_drift"))) > 2 * spread(_renderer(ground, only()))
    )


def test_element_patches_thin_the_leaves_out(ground):
    x, y = _grid(step=0.01, size=6.0)
    bright = [
        np.mean(_renderer(ground, s).ground_albedo(x, y) @ LUMA > 200)
        for s in (only(), only("element_patches"))
    ]
    cover = default_catalogue().classes["unploughed"].appearance.element_cover
    assert bright[1] < (cover + 0.25) * bright[0]


def test_albedo_where_no_element_thins_out(ground):
    # points where the elements all stay (a renderer call with nothing to mix in) keep the
    # texture of before; an empty call works too
    from furrow.sim.texture import sample_periodic

    r = _renderer(ground, only("element_patches"))
    x, y = _grid(step=0.5, size=40.0)
    kept = sample_periodic(r._elements, 0.25, x, y) > r._element_thr[0] + 1.0
    assert kept.sum() > 10
    got = r.ground_albedo(x[kept], y[kept])
    np.testing.assert_array_equal(got, _renderer(ground, only()).ground_albedo(x[kept], y[kept]))
    assert r.ground_albedo(x[:0], y[:0]).shape == (0, 3)
