"""Simulated GNSS profiles (issue 15): the error statistics match the settings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from furrow.sim import build_run
from furrow.sim.sensors import gnss_error
from furrow.sim.settings import GNSS_PROFILES, SimSettings

HOURS = 40.0
"""Length of the simulated error record: 40 h hold 400-1200 time constants."""


def _record(profile: str, seed: int = 3):
    s = SimSettings(gnss_profile=profile)
    t = np.arange(0.0, HOURS * 3600.0, 1.0 / s.gnss_rate_hz)
    return s, t, gnss_error(t, s, np.random.default_rng(seed))


def _rising_edges(mask: np.ndarray) -> np.ndarray:
    return np.flatnonzero(np.diff(mask.astype(np.int8)) == 1) + 1


@pytest.mark.parametrize("profile", ["sbas", "consumer"])
def test_profile_statistics_match_the_settings(profile):
    s, t, err = _record(profile)
    dt = 1.0 / s.gnss_rate_hz
    quiet = ~err.in_jump
    e = err.total[quiet]
    # std per axis of white + Gauss-Markov (the jumps left out)
    want = np.sqrt(
        np.array([s.gnss_noise_h_m, s.gnss_noise_h_m, s.gnss_noise_v_m]) ** 2
        + np.array([s.gnss_drift_m, s.gnss_drift_m, s.gnss_drift_v_m]) ** 2
    )
    np.testing.assert_allclose(e.std(axis=0), want, rtol=0.1)
    assert 2.0 <= want[2] / want[0] <= 3.0  # vertical 2-3x the horizontal
    assert 0.5 <= want[0] <= 3.0
    # time constant of the Gauss-Markov part from its lag-one regression
    x = err.drift
    phi = np.sum(x[1:] * x[:-1], axis=0) / np.sum(x[:-1] ** 2, axis=0)
    tau = -dt / np.log(phi)
    np.testing.assert_allclose(tau, s.gnss_drift_corr_s, rtol=0.15)
    # ... and from the autocorrelation of the total error at one and two time constants
    k = int(round(s.gnss_drift_corr_s / dt))
    xe = err.total[:, 0] - err.jump[:, 0]
    acf = [np.mean(xe[j:] * xe[: xe.size - j]) for j in (k, 2 * k)]
    assert acf[0] / acf[1] == pytest.approx(math.e, rel=0.25)
    # jumps: rate, size and duration
    starts = _rising_edges(err.in_jump)
    rate = starts.size / HOURS
    n_want = s.gnss_jump_rate_per_h * HOURS
    assert abs(rate * HOURS - n_want) < 4 * math.sqrt(n_want)
    size = np.hypot(err.jump[starts, 0], err.jump[starts, 1])
    single = size < s.gnss_jump_max_m + 1e-9  # overlapping jumps add up
    assert single.mean() > 0.9
    assert size[single].min() >= s.gnss_jump_min_m - 1e-9
    ends = np.flatnonzero(np.diff(err.in_jump.astype(np.int8)) == -1) + 1
    ends = ends[ends > starts[0]][: starts.size]
    dur = (ends - starts[: ends.size]) * dt
    assert np.median(dur) == pytest.approx(s.gnss_jump_duration_s, rel=0.2)
    # the reported std: optimistic by the profile's scale outside jumps, larger inside
    np.testing.assert_allclose(err.reported_std_m[quiet][0], want * s.gnss_reported_scale)
    assert s.gnss_reported_scale < 1
    inside = err.reported_std_m[err.in_jump][:, 0]
    np.testing.assert_allclose(
        inside, want[0] * s.gnss_reported_scale * s.gnss_jump_reported_factor
    )
    assert 1.0 <= s.gnss_rate_hz <= 10.0


def test_rtk_profile_is_the_old_simulator_and_route_fields_win():
    assert SimSettings().gnss_profile == "rtk"
    assert SimSettings().gnss_drift_m == 0.01 and SimSettings().gnss_jump_rate_per_h == 0
    c = SimSettings(gnss_profile="consumer", gnss_drift_m=2.0)
    assert c.gnss_drift_m == 2.0  # the route's own value
    assert c.gnss_drift_v_m == GNSS_PROFILES["consumer"]["gnss_drift_v_m"]
    # switching a route's profile keeps its own choices
    sw = c.with_gnss_profile("sbas")
    assert sw.gnss_drift_m == 2.0 and sw.gnss_rate_hz == GNSS_PROFILES["sbas"]["gnss_rate_hz"]
    assert SimSettings().with_gnss_profile("consumer") == SimSettings(gnss_profile="consumer")
    with pytest.raises(ValidationError, match="gnss_profile"):
        SimSettings(gnss_profile="ppp")
    with pytest.raises(ValidationError, match="gnss_jump_max_m"):
        SimSettings(gnss_jump_min_m=5.0, gnss_jump_max_m=4.0)


def test_route_setting_gnss_profile_reaches_the_fixes():
    route = {
        "name": "gnss",
        "segments": [{"terrain": "dirt_road", "length_m": 20.0}],
        "settings": {"gnss_profile": "consumer", "gnss_jump_rate_per_h": 0.0},
    }
    sim = build_run(route, seed=2, duration_s=30.0, images=False)
    g = sim.run.gnss
    s = sim.route.settings
    assert np.diff(g.t_ns).mean() == pytest.approx(1e9 / s.gnss_rate_hz, rel=1e-3)
    std = math.hypot(s.gnss_noise_h_m, s.gnss_drift_m) * s.gnss_reported_scale
    np.testing.assert_allclose(np.sqrt(g.cov_3x3[:, 0, 0]), std)
    truth = sim.run.ground_truth
    xy = np.column_stack(
        [np.interp(g.t_ns, truth.t_ns, truth.position_xyz_m[:, i]) for i in range(2)]
    )
    # metres of error, not centimetres (lever arm 0.3 m at most)
    assert np.abs(g.position_enu_m[:, :2] - xy).max() > 0.3
