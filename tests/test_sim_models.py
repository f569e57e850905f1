"""Simulator models: loads, quarter vehicle, torques, catalogue, routes (no images, fast)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from furrow.config import VehicleConfig
from furrow.errors import ConfigError
from furrow.estimation.load import motion_resistance, wheel_loads
from furrow.estimation.quarter_vehicle import simulate_body_acceleration
from furrow.sim import ROUTE_PRESETS, build_run, default_catalogue, load_catalogue, load_route
from furrow.sim.route import centreline, speed_profile
from furrow.sim.vehicle import (
    GRAVITY_M_S2,
    drive_torques,
    quarter_vehicle_response,
    rotation_rpy,
    wheel_loads_apparent,
)

VEH = VehicleConfig()
WX = np.array([1, -1, 1, -1]) * VEH.wheelbase_m / 2  # FL, RL, FR, RR
WY = np.array([1, 1, -1, -1]) * VEH.track_m / 2


def test_wheel_loads_balance_force_and_moments_on_random_tilts():
    rng = np.random.default_rng(0)
    n = 500
    rpy = np.column_stack(
        [rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-np.pi, np.pi, n)]
    )
    acc = rng.uniform(-2.0, 2.0, (n, 3))  # body-frame acceleration, m/s^2
    R = rotation_rpy(rpy)
    g_body = np.einsum("nji,j->ni", R, [0.0, 0.0, -GRAVITY_M_S2])
    m, h = VEH.mass_kg, VEH.cog_height_m
    F = m * (g_body - acc)  # apparent weight in the body frame
    N = wheel_loads_apparent(F, VEH)
    np.testing.assert_allclose(N.sum(1), -F[:, 2], rtol=1e-12)
    # moments about the centre of gravity (contact points at z = -h): the normal forces'
    # moments balance those of the tangential forces the wheels carry, -F_x and -F_y in all
    np.testing.assert_allclose((N * WX).sum(1), h * F[:, 0], atol=1e-9)
    np.testing.assert_allclose((N * WY).sum(1), h * F[:, 1], atol=1e-9)
    # with no acceleration they are the paper's Eqs. 18-21 (equilibrium-consistent Eq. 21)
    N0 = wheel_loads_apparent(m * g_body, VEH)
    np.testing.assert_allclose(N0, wheel_loads(rpy[:, 0], rpy[:, 1], VEH), rtol=1e-12)
    np.testing.assert_allclose(
        N0.sum(1), VEH.weight_n * np.cos(rpy[:, 0]) * np.cos(rpy[:, 1]), rtol=1e-9
    )


def test_quarter_vehicle_is_the_papers_model_and_starts_at_rest():
    rng = np.random.default_rng(1)
    z = np.cumsum(rng.standard_normal(2000)) * 1e-4
    z -= z[0]
    zb, zb_dot, acc = quarter_vehicle_response(z, 0.01, VEH)
    np.testing.assert_allclose(acc, simulate_body_acceleration(z, 0.01, VEH), atol=1e-10)
    # resting on a raised profile: no start transient, unit static gain
    zb2, _, acc2 = quarter_vehicle_response(np.column_stack([z + 0.3, z]), 0.01, VEH)
    np.testing.assert_allclose(acc2[:, 0], acc, atol=1e-10)
    np.testing.assert_allclose(zb2[:, 0], zb + 0.3, atol=1e-12)
    step = quarter_vehicle_response(np.r_[np.zeros(10), np.full(2000, 0.01)], 0.01, VEH)[0]
    assert step[-1] == pytest.approx(0.01, abs=1e-9)


def test_drive_torque_is_eq12_on_level_ground_and_current_gives_back_f_r():
    n = 50
    loads = wheel_loads(np.zeros(n), np.zeros(n), VEH)
    f_r = np.full((n, 4), 0.09)
    T = drive_torques(loads, f_r, np.zeros(n), np.full(n, 0.5), np.zeros(n), VEH, 0.3)
    np.testing.assert_allclose(T, VEH.wheel_radius_m * 0.09 * loads, rtol=1e-6)
    current = T / (VEH.gear_ratio * VEH.torque_constant_nm_a)  # Eq. 13
    np.testing.assert_allclose(motion_resistance(current, loads, VEH), 0.09, rtol=1e-6)
    # a grade/inertial force adds X/4 per wheel; a left turn shifts torque to the right side
    T2 = drive_torques(loads, f_r, np.full(n, 20.0), np.full(n, 0.5), np.full(n, 0.1), VEH, 0.3)
    np.testing.assert_allclose(T2.sum(1), T.sum(1) + VEH.wheel_radius_m * 20.0, rtol=1e-9)
    assert np.all(T2[:, 2:].sum(1) > T2[:, :2].sum(1))


def test_catalogue_is_anchored_to_the_paper():
    cat = default_catalogue()
    paper = {
        "dirt_road": (0.0021, 0.026),
        "unploughed": (0.0029, 0.053),
        "gravel": (0.0041, 0.063),
        "ploughed": (0.0057, 0.084),
    }
    for name, (slip, az) in paper.items():
        assert cat[name].slip.mean == slip
        assert cat[name].profile.az_std_m_s2 == az
    assert 0.05 <= cat["soft_ploughed"].slip.mean <= 0.15
    assert cat["ploughed"].profile.furrow_amplitude_m > 0
    assert all(cat[c].profile.furrow_amplitude_m == 0 for c in ("dirt_road", "gravel"))


def test_user_catalogue_with_a_new_class(tmp_path):
    data = default_catalogue().model_dump(mode="json")
    sand = dict(data["classes"]["gravel"])
    sand["slip"] = {"mean": 0.03, "std": 0.01, "corr_length_m": 1.0}
    data["classes"]["sand"] = sand
    cat_file = tmp_path / "cat.yaml"
    cat_file.write_text(yaml.safe_dump(data))
    route_file = tmp_path / "route.yaml"
    route_file.write_text(
        yaml.safe_dump(
            {
                "name": "sandy",
                "catalogue": "cat.yaml",  # relative to the route file
                "segments": [
                    {"terrain": "dirt_road", "length_m": 4},
                    {"terrain": "sand", "length_m": 4},
                ],
            }
        )
    )
    sim = build_run(route_file, seed=0, images=False)
    assert set(sim.run.metadata["classes"]) == {"dirt_road", "sand"}
    assert "sand" in set(sim.run.ground_truth.labels)
    moving = sim.motion.speed_m_s > 0.4
    on_sand = moving & (sim.run.ground_truth.labels == "sand")
    assert sim.motion.slip[on_sand].mean() > 0.02


def test_bad_catalogue_and_route_name_the_problem(tmp_path):
    bad = default_catalogue().model_dump(mode="json")
    bad["classes"]["gravel"]["slipp"] = bad["classes"]["gravel"].pop("slip")
    with pytest.raises(ConfigError, match=r"unknown key 'classes.gravel.slipp'"):
        load_catalogue(bad)
    with pytest.raises(ConfigError, match="not in the catalogue; known: ploughed"):
        build_run({"segments": [{"terrain": "asphalt", "length_m": 5}]}, images=False)
    with pytest.raises(ConfigError, match="no such route file and not a preset"):
        load_route(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="unknown key 'segment'"):
        load_route({"segment": []})


def test_route_presets():
    assert set(ROUTE_PRESETS) == {
        "train-ploughed",
        "train-unploughed",
        "train-dirt-road",
        "train-gravel",
        "mixed",
        "olive-grove",
        "high-slip",
        "reference",
        "parcels",
    }
    for name in ROUTE_PRESETS:
        r = load_route(name)
        assert r.speed_m_s == pytest.approx(0.5)
        terrains = [s.terrain for s in r.segments]
        if name.startswith("train-"):
            assert len(set(terrains)) == 1 and r.length_m >= 15
            assert all(s.turn_deg == 0 and s.grade_deg == 0 for s in r.segments)
    assert [s.terrain for s in load_route("mixed").segments] == ["dirt_road", "gravel"]
    assert {s.terrain for s in load_route("olive-grove").segments} == {"unploughed"}
    assert {s.terrain for s in load_route("reference").segments} == {"concrete"}
    assert {p.terrain for p in load_route("parcels").parcels} == {
        "ploughed",
        "unploughed",
        "dirt_road",
        "gravel",
    }


def test_speed_profile_starts_and_stops():
    r = load_route("mixed")
    sp = speed_profile(r, np.random.default_rng(0), 0.01)
    assert sp.v_m_s[0] == 0 and sp.v_m_s[-1] == 0
    cruise = sp.v_m_s[sp.v_m_s > 0.3]
    assert abs(np.median(cruise) - 0.5) < 0.02 and cruise.max() < 0.56
    assert np.abs(sp.a_m_s2).max() <= r.accel_m_s2 + 1e-6
    assert sp.s_m[-1] == pytest.approx(r.length_m, abs=0.05)
    stop = r.stops[0]
    at_rest = (sp.v_m_s == 0) & (np.abs(sp.s_m - stop.at_m) < 0.05)
    assert at_rest.sum() * 0.01 >= stop.duration_s - 0.02
    line = centreline(r, np.random.default_rng(0))
    turn = np.degrees(
        line.heading_rad[np.searchsorted(line.s_m, r.length_m)]
        - line.heading_rad[np.searchsorted(line.s_m, 0.0)]
    )
    assert turn == pytest.approx(15.0 - 10.0, abs=2.0)  # the segments' turns, plus wander


def test_high_slip_route_slips_5_to_15_percent():
    sim = build_run("high-slip", seed=3, images=False)
    m, lab = sim.motion, sim.run.ground_truth.labels
    soft = (m.speed_m_s > 0.4) & (lab == "soft_ploughed")
    assert 0.05 <= m.slip[soft].mean() <= 0.15
    # the climb (negative pitch: nose up) slips more than the flat soft soil
    climb = soft & (m.rpy_rad[:, 1] < -math.radians(3))
    flat = soft & (np.abs(m.rpy_rad[:, 1]) < math.radians(1))
    assert climb.any() and flat.any()
    assert m.slip[climb].mean() > m.slip[flat].mean() + 0.01
    dirt = (m.speed_m_s > 0.4) & (lab == "dirt_road")
    assert m.slip[dirt].mean() < 0.01


def test_drive_current_follows_pitch_in_the_olive_grove():
    """The paper's Fig. 8: on undulating ground the tractive effort rises uphill."""
    sim = build_run("olive-grove", seed=2, images=False)
    w, truth = sim.run.wheels, sim.run.ground_truth
    pitch = np.interp(w.t_ns, truth.t_ns, truth.extra["pitch"])
    moving = np.interp(w.t_ns, truth.t_ns, truth.extra["speed"]) > 0.45
    assert np.degrees(np.ptp(pitch[moving])) > 4.0  # undulation of a few degrees
    uphill = -pitch[moving]  # positive pitch is nose down
    assert np.corrcoef(w.current_a.sum(1)[moving], uphill)[0, 1] > 0.9
