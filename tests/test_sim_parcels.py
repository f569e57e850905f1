"""2-D terrain parcels (issue 16): label lookup, furrow direction, contact under the wheels,
the truth raster and the ``parcels`` preset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from furrow.config import VehicleConfig
from furrow.errors import ConfigError
from furrow.sim import build_run, default_catalogue, load_route
from furrow.sim.route import centreline
from furrow.sim.seeding import stream
from furrow.sim.terrain import PARCEL_WARP_STD_M, Terrain

FLAT = {"slope_deg": 0.0}


def _terrain(route: dict, seed: int = 2) -> Terrain:
    r = load_route(route)
    line = centreline(r, stream(seed, "route"))
    return Terrain(r, line, default_catalogue(), VehicleConfig(), seed)


@pytest.fixture(scope="module")
def yard():
    """A straight dirt road (20 m east from the origin) and a hand-drawn gravel quadrilateral
    beside it, and a ploughed field crossing it with furrows at 30 deg."""
    return _terrain(
        {
            "segments": [{"terrain": "dirt_road", "length_m": 20.0}],
            "undulation": FLAT,
            "wander_deg": 0.0,
            "parcels": [
                {"terrain": "gravel", "polygon_xy_m": [[4, 2], [11, 2.5], [10, 7], [5, 6]]},
                {
                    "terrain": "ploughed",
                    "furrow_heading_deg": 30.0,
                    "polygon_xy_m": [[13, -8], [18, -8], [18, 8], [13, 8]],
                },
            ],
        }
    )


def test_parcel_label_inside_and_outside_a_hand_drawn_polygon(yard):
    names = yard.class_names
    x = np.array([7.5, 7.5, 5.5, 2.0, 12.0, 15.5, 15.5, 15.5])
    y = np.array([4.5, -3.0, 5.4, 4.0, 4.5, 0.0, 6.0, -6.0])
    got = [names[c] for c in yard.label_at(x, y)]
    assert got == ["gravel", "dirt_road", "gravel", "dirt_road", "dirt_road"] + ["ploughed"] * 3
    # the boundary is warped by a few decimetres, not more
    edge_x = 13.0 + np.linspace(-1.0, 1.0, 201)
    for y0 in (-4.0, 0.0, 4.0):
        lab = yard.label_at(edge_x, np.full_like(edge_x, y0))
        first = edge_x[np.argmax(lab == names.index("ploughed"))]
        assert abs(first - 13.0) < 4 * PARCEL_WARP_STD_M


def test_furrows_run_along_the_parcel_heading(yard):
    h = math.radians(30.0)
    t = np.linspace(-1.0, 1.0, 81)
    cx, cy = 15.5, 0.0
    along = yard.geometry(cx + t * math.cos(h), cy + t * math.sin(h))[0]
    across = yard.geometry(cx - t * math.sin(h), cy + t * math.cos(h))[0]
    amp = default_catalogue().classes["ploughed"].profile.furrow_amplitude_m
    assert np.ptp(along) < 0.02 * amp
    assert np.ptp(across) > 1.8 * amp
    # the renderer's geometry is the same surface (0.1 mm)
    rz = yard.render_geometry(cx - t * math.sin(h), cy + t * math.cos(h))[0]
    np.testing.assert_allclose(rz, across, atol=2e-4)
    # and its slopes are the height's derivative
    z, zx, zy = yard.geometry(np.array([15.5, 15.501]), np.array([1.0, 1.0]))
    assert zx[0] == pytest.approx((z[1] - z[0]) / 0.001, abs=0.02)


def test_contact_weights_under_the_wheels_follow_the_parcel():
    route = {
        "segments": [{"terrain": "dirt_road", "length_m": 16.0}],
        "undulation": FLAT,
        "parcels": [{"terrain": "gravel", "polygon_xy_m": [[6, -5], [10, -5], [10, 5], [6, 5]]}],
    }
    sim = build_run(route, seed=3, images=False)
    m, ter = sim.motion, sim.terrain
    names = ter.class_names
    x = m.position_m[:, 0]
    w = ter.contact_weights(m.position_m[:, 0], m.position_m[:, 1])
    g = names.index("gravel")
    inside = (x > 6.8) & (x < 9.2)
    outside = (x < 5.2) | (x > 10.8)
    assert inside.sum() > 100 and outside.sum() > 100
    assert np.all(w[inside, g] == 1.0) and np.all(w[outside, g] == 0.0)
    np.testing.assert_allclose(w.sum(-1), 1.0)
    assert np.all(m.label[inside] == g) and np.all(m.label[outside] == names.index("dirt_road"))


def test_parcel_with_furrows_needs_a_heading():
    route = {
        "segments": [{"terrain": "dirt_road", "length_m": 5.0}],
        "parcels": [{"terrain": "ploughed", "polygon_xy_m": [[1, 1], [3, 1], [3, 3]]}],
    }
    with pytest.raises(ConfigError, match="furrow_heading_deg"):
        _terrain(route)


def test_label_map_height_is_the_geometry_at_cell_centres(yard):
    lm = yard.label_map(cell_m=0.5, margin_m=25.0)
    lab, hm = lm["labels"], lm["height_m"]
    assert hm.dtype == np.float32 and hm.shape == lab.shape
    ox, oy = lm["origin_xy_m"]
    assert ox <= -25.0 + 1e-9 and oy <= -25.0 + 1e-9  # the route's bounding box + 25 m
    rng = np.random.default_rng(0)
    ix = rng.integers(0, lab.shape[0], 500)
    iy = rng.integers(0, lab.shape[1], 500)
    x, y = ox + 0.5 * ix, oy + 0.5 * iy
    np.testing.assert_array_equal(hm[ix, iy], yard.geometry(x, y)[0])
    np.testing.assert_array_equal(lab[ix, iy], yard.label_at(x, y))
    assert np.ptp(hm[lab == yard.class_names.index("ploughed")]) > 0.07  # furrows in it


def test_parcels_preset_drives_along_and_between_parcels():
    route = load_route("parcels")
    assert route.gnss and 50.0 <= route.length_m <= 60.0
    ter = _terrain("parcels", seed=1)
    line = ter.line
    on = (line.s_m >= 0) & (line.s_m <= line.length_m)
    path = line.xy_m[on][::10]
    names = ter.class_names
    under = {names[c] for c in ter.label_at(path[:, 0], path[:, 1])}
    # the ground within 20 m of the path on a 0.25 m grid, and its distance from the path
    from scipy.spatial import cKDTree

    lo, hi = path.min(0) - 20, path.max(0) + 20
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], 0.25), np.arange(lo[1], hi[1], 0.25))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    dist, _ = cKDTree(path).query(pts)
    pts, dist = pts[dist <= 20.0], dist[dist <= 20.0]
    beside = pts[dist > 1.5]
    assert len(beside) / len(pts) > 0.9  # most of what the camera sees is never driven on
    aside = {names[c] for c in ter.label_at(beside[:, 0], beside[:, 1])}
    used = {"ploughed", "unploughed", "dirt_road", "gravel"}
    assert under == used and aside == used
