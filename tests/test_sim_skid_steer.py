"""Skid-steer kinematics of the simulator (issue 15): the ICR model in a steady turn."""

from __future__ import annotations

import numpy as np
import pytest

from furrow.sim import build_run, default_catalogue

B = 0.54  # VehicleConfig().track_m


def _turn(skid_steer: bool):
    route = {
        "name": "turn",
        "segments": [
            {"terrain": "dirt_road", "length_m": 4.0},
            {"terrain": "dirt_road", "length_m": 12.0, "turn_deg": 120.0},
            {"terrain": "dirt_road", "length_m": 4.0},
        ],
        "wander_deg": 0.0,
        "speed_jitter": 0.0,
        # r_eff = r on every wheel: the peripheral speeds are the wheels' rates times r
        "settings": {"rolling_radius": False, "skid_steer": skid_steer, "gnss_profile": "rtk"},
    }
    return build_run(route, seed=4, images=False)


@pytest.mark.parametrize("skid_steer", [True, False])
def test_wheel_travel_per_side_in_a_turn_follows_the_icr_model(skid_steer):
    sim = _turn(skid_steer)
    m = sim.motion
    chi = default_catalogue()["dirt_road"].track_factor if skid_steer else 1.0
    assert 1.3 <= default_catalogue()["dirt_road"].track_factor <= 2.0
    np.testing.assert_allclose(m.track_factor, chi)
    r = sim.config.vehicle.wheel_radius_m
    v = m.omega_wheel_rad_s * r
    v_left, v_right = v[:, :2].mean(axis=1), v[:, 2:].mean(axis=1)
    yaw_rate = m.omega_body_rad_s[:, 2]
    turning = (np.abs(yaw_rate) > 0.6 * np.abs(yaw_rate).max()) & (m.speed_m_s > 0.2)
    assert turning.sum() > 100
    # pointwise: (v_R - v_L) / (v_R + v_L) = yaw rate chi B / (2 V), whatever the slip
    got = (v_right - v_left)[turning] / (v_right + v_left)[turning]
    want = yaw_rate[turning] * chi * B / (2 * m.speed_m_s[turning])
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    # integrated over the turn, from the simulated encoders: the difference of the sides'
    # travel is chi B times the heading change, over (1 - travel reduction)
    w = sim.run.wheels
    t = (w.t_ns - sim.run.ground_truth.t_ns[0]) * 1e-9
    win = (t > m.t_s[turning][0]) & (t < m.t_s[turning][-1])
    dt = float(np.median(np.diff(t)))
    travel = w.omega_rad_s[win].sum(axis=0) * dt * r
    d_side = travel[2:].mean() - travel[:2].mean()
    sel = (m.t_s > t[win][0]) & (m.t_s <= t[win][-1] + dt)
    dpsi = np.trapezoid(yaw_rate[sel], m.t_s[sel])
    tr = float(m.slip[sel].mean())
    assert d_side == pytest.approx(chi * B * dpsi / (1 - tr), rel=0.02)
    # per side: the inner (left) side skids back, the outer slips more than the vehicle
    left, right = m.side_slip[turning].mean(axis=0)
    if skid_steer:
        assert left < -0.05 and right > 0.05
    else:
        np.testing.assert_allclose(m.side_slip[turning], np.c_[m.slip, m.slip][turning], atol=1e-9)


def test_realism_off_turns_the_skid_steer_off():
    from furrow.sim.settings import SimSettings

    assert SimSettings().skid_steer_on
    assert not SimSettings(realism=False).skid_steer_on
