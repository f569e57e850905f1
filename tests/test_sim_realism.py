"""Simulator realism (issue 14): effective rolling radius per side, stereo rig error,
drivetrain losses, the concrete class and the reference preset; each effect off by its
setting, and all off giving the simulator of before."""

from __future__ import annotations

import json

import numpy as np
import pytest

from furrow.config import VehicleConfig
from furrow.io import read_run
from furrow.jobs.simulate import simulate
from furrow.sim import SimSettings, build_run, load_route
from furrow.sim.sensors import drivetrain_loss_current
from furrow.sim.simulate import rolling_radius_model

VEH = VehicleConfig()
R = VEH.wheel_radius_m
LEFT = np.array([True, True, False, False])  # FL, RL, FR, RR


def _route(terrain: str = "dirt_road", length_m: float = 12.0, speed: float = 0.5, **settings):
    return {
        "name": f"straight-{terrain}",
        "segments": [{"terrain": terrain, "length_m": length_m}],
        "speed_m_s": speed,
        "undulation": {"slope_deg": 0.5},
        "settings": settings,
    }


@pytest.fixture(scope="module")
def reference():
    return build_run("reference", seed=1, images=False)


def test_r0_per_side_is_below_the_config_radius_by_the_settings():
    s = SimSettings()
    m = rolling_radius_model(s, R, VEH.weight_n)
    r0 = R * (1 - s.rolling_radius_drop_frac)
    assert m.r0_left_m == pytest.approx(r0 * (1 + s.rolling_radius_side_diff_frac / 2), rel=1e-12)
    assert m.r0_right_m == pytest.approx(r0 * (1 - s.rolling_radius_side_diff_frac / 2), rel=1e-12)
    assert (m.r0_left_m - m.r0_right_m) / r0 == pytest.approx(0.003, rel=1e-9)
    assert 1 - (m.r0_left_m + m.r0_right_m) / 2 / R == pytest.approx(0.01, rel=1e-9)
    # at the static load on hard ground each wheel rolls on its side's r0; more load, smaller
    static = np.full((1, 4), VEH.weight_n / 4)
    np.testing.assert_allclose(m.effective(static, np.zeros((1, 4)))[0], m.r0_wheel_m, rtol=1e-12)
    heavy = m.effective(1.2 * static, np.zeros((1, 4)))[0]
    np.testing.assert_allclose(heavy / m.r0_wheel_m - 1, -0.2 * 0.01 / 0.99, rtol=1e-9)
    # sinkage raises it (soft ground takes part of the tyre's deflection)
    sunk = m.effective(static, np.full((1, 4), 0.01))[0]
    np.testing.assert_allclose(sunk - m.r0_wheel_m, 0.02 * 0.01, rtol=1e-9)
    for off in (SimSettings(rolling_radius=False), SimSettings(realism=False)):
        m_off = rolling_radius_model(off, R, VEH.weight_n)
        assert (m_off.r0_left_m, m_off.r0_right_m) == (R, R) and m_off.is_off
        np.testing.assert_array_equal(m_off.effective(heavy[None], np.ones((1, 4))), R)


def test_simulated_wheels_roll_on_r0_per_side_varying_with_load(reference):
    m, t = reference.motion, reference.truth
    assert (t.r_undeformed_m, t.r0_left_m, t.r0_right_m) == (
        R,
        m.radius.r0_left_m,
        m.radius.r0_right_m,
    )
    assert t.r0_left_m < R and t.r0_right_m < t.r0_left_m
    # near-level concrete: each wheel's radius within 0.05 % of its side's r0 (the turns'
    # load transfer the most), but not equal to it
    rel = m.r_eff_m / m.radius.r0_wheel_m - 1
    assert np.abs(rel).max() < 5e-4 and rel.std() > 1e-6
    # load transfer in the turns: the outer wheels carry more and roll on smaller radii
    turning = np.abs(m.omega_body_rad_s[:, 2]) > 0.2
    dl = m.loads_n[turning][:, LEFT].mean(1) - m.loads_n[turning][:, ~LEFT].mean(1)
    dr = m.r_eff_m[turning][:, LEFT].mean(1) - m.r_eff_m[turning][:, ~LEFT].mean(1)
    assert np.corrcoef(dl, dr)[0, 1] < -0.9


def _straight_stretch(truth, w_t_ns, min_m: float = 20.0):
    """Wheel-sample mask of the longest stretch at cruise speed with a low yaw rate."""
    speed = np.interp(w_t_ns, truth.t_ns, truth.extra["speed"])
    yaw = np.unwrap(truth.extra["yaw"])
    yaw_rate = np.interp(w_t_ns, truth.t_ns, np.gradient(yaw, truth.t_ns * 1e-9))
    ok = (speed > 0.45) & (np.abs(yaw_rate) < 0.02)
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(int), 0]))
    starts, ends = edges[::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    sel = np.zeros(ok.size, bool)
    sel[starts[k] : ends[k]] = True
    assert (ends[k] - starts[k]) * 0.05 * 0.5 >= min_m
    return sel


def test_truth_columns_agree_with_the_counted_encoder_travel(tmp_path):
    """On a straight leg of the reference run, read back from its bag: the counted wheel
    travel with r0 per side, scaled by (1 - travel_reduction), is the true distance; with
    the undeformed r, scaled by (1 - slip_eq22), too; each within the encoder's noise."""
    out = tmp_path / "ref"
    res = simulate("reference", 1, out, images=False)
    run = read_run(out)
    truth, w = run.ground_truth, run.wheels
    st = json.loads((out / "sim_truth.json").read_text())
    assert {
        "r_undeformed_m",
        "r0_left_m",
        "r0_right_m",
        "baseline_nominal_m",
        "baseline_true_m",
        "baseline_error_frac",
        "disparity_offset_px",
        "track_m",
        "drivetrain_noload_current_a",
        "drivetrain_viscous_a_per_rad_s",
    } <= set(st)
    assert res.sim_truth == out / "sim_truth.json"
    np.testing.assert_array_equal(truth.slip, truth.extra["travel_reduction"])
    sel = _straight_stretch(truth, w.t_ns)
    dt = 0.05  # each encoder sample is the count difference over the previous period
    t_lo, t_hi = w.t_ns[sel][0] - int(dt * 1e9), w.t_ns[sel][-1]
    dist = np.interp([t_lo, t_hi], truth.t_ns, truth.extra["distance"])
    true_m = dist[1] - dist[0]
    r0 = np.where(LEFT, st["r0_left_m"], st["r0_right_m"])
    tr = np.interp(w.t_ns[sel], truth.t_ns, truth.extra["travel_reduction"])
    eq22 = np.interp(w.t_ns[sel], truth.t_ns, truth.extra["slip_eq22"])
    omega = w.omega_rad_s[sel]
    wheel_r0 = np.sum((omega * r0).mean(1) * (1 - tr) * dt)
    wheel_r = np.sum(omega.mean(1) * R * (1 - eq22) * dt)
    # the encoders' noise (SimSettings): a count (1/78,000 m) at each end, the 1 ms latch
    # jitter at each end (0.5 mm at 0.5 m/s), 0.001 rad/s white noise per sample and wheel;
    # 3 sigma (2.2 mm on 30 m; a 0.01 % radius error would be 3 mm)
    s = SimSettings()
    sigma = np.hypot(
        np.sqrt(2) * s.encoder_jitter_s * 0.5,
        s.encoder_noise_rad_s * R * dt * np.sqrt(sel.sum()) / 2,
    )
    noise_m = 2 / s.encoder_pulses_per_m + 3 * sigma
    assert true_m > 20.0
    assert abs(wheel_r0 - true_m) < noise_m
    assert abs(wheel_r - true_m) < noise_m
    # concrete: travel reduction about 0; Eq. 22 carries the 1 % radius drop
    assert abs(tr.mean()) < 0.001
    assert eq22.mean() == pytest.approx(1 - (1 - tr.mean()) * np.mean(r0) / R, abs=2e-5)
    assert 0.009 < eq22.mean() < 0.012


def test_stereo_rig_error_in_the_rendered_disparity(tmp_path):
    """Every right-image pixel's ground point projects into the left image with disparity
    fx B_true / Z + offset; the bag's CameraInfo says the nominal baseline."""
    sim = build_run(_route(length_m=4.0), seed=2, duration_s=4.0, resolution=(160, 120))
    r, cal, t = sim.renderer, sim.run.stereo.calibration, sim.truth
    assert cal.baseline_m == t.baseline_nominal_m == 0.24
    assert t.baseline_true_m == pytest.approx(0.24 * 1.002, rel=1e-12)
    assert r.baseline_m == t.baseline_true_m and r.disparity_offset_px == t.disparity_offset_px
    # the setting's 0.2 px at the XB3's 1280 px, scaled to the 160 px rendered here
    assert t.disparity_offset_px == pytest.approx(0.2 * 160 / 1280) and t.image_width_px == 160
    T = sim.T_world_body(float(sim.camera_t_s[10]))
    Tr = r.T_world_cam(T, 1)
    ray = r.raycast(Tr, T, 1)
    hit = ray["hit"] & (ray["t"] < 10.0)
    P = Tr[:3, 3] + ray["t"][:, None] * np.column_stack([ray["dx"], ray["dy"], ray["dz"]])
    Tl = r.T_world_cam(T, 0)
    Xl = (P - Tl[:3, 3]) @ Tl[:3, :3]  # in the left camera frame
    u_l = cal.fx * Xl[:, 0] / Xl[:, 2] + cal.cx
    v_l = cal.fy * Xl[:, 1] / Xl[:, 2] + cal.cy
    u, v = np.meshgrid(np.arange(cal.width, dtype=float), np.arange(cal.height, dtype=float))
    d = u_l - u.ravel()
    expect = cal.fx * t.baseline_true_m / Xl[:, 2] + t.disparity_offset_px
    assert hit.mean() > 0.3
    np.testing.assert_allclose(d[hit], expect[hit], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(v_l[hit], v.ravel()[hit], atol=1e-4)  # still rectified
    # the nominal rig would have been off by 0.2 % of the disparity plus the offset
    assert np.median(d[hit] - cal.fx * 0.24 / Xl[hit, 2]) > t.disparity_offset_px
    # through the bag: CameraInfo stays nominal
    out = tmp_path / "rig"
    simulate(_route(length_m=2.0), 2, out, duration_s=1.0, resolution=(64, 48))
    back = read_run(out)
    assert back.stereo.calibration.baseline_m == pytest.approx(0.24, rel=1e-12)
    assert json.loads((out / "sim_truth.json").read_text())["baseline_true_m"] == pytest.approx(
        0.24048
    )


def test_rig_error_off_renders_the_nominal_rig():
    off = build_run(
        _route(length_m=3.0, stereo_rig_error=False), seed=2, duration_s=2.0, resolution=(64, 48)
    )
    assert off.renderer.baseline_m == 0.24 and off.renderer.disparity_offset_px == 0.0
    assert off.truth.baseline_error_frac == 0.0 and off.truth.disparity_offset_px == 0.0
    assert off.renderer.u_n_right is off.renderer.u_n


def _side_current(sim) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steady cruise samples: wheel rate per side (rad/s) and side current (A, two wheels)."""
    w, truth = sim.run.wheels, sim.run.ground_truth
    speed = np.interp(w.t_ns, truth.t_ns, truth.extra["speed"])
    t = w.t_ns * 1e-9
    accel = np.gradient(np.interp(w.t_ns, truth.t_ns, truth.extra["speed"]), t)
    ok = (speed > 0.8 * sim.route.speed_m_s) & (np.abs(accel) < 0.05)
    side_w = np.column_stack([w.omega_rad_s[:, :2].mean(1), w.omega_rad_s[:, 2:].mean(1)])
    side_i = np.column_stack([w.current_a[:, :2].sum(1), w.current_a[:, 2:].sum(1)])
    return side_w[ok], side_i[ok], speed[ok]


@pytest.mark.parametrize("speed", [0.30, 0.57])
def test_concrete_current_against_speed_is_the_fitted_curve(speed):
    s = SimSettings()
    sim = build_run(_route("concrete", 10.0, speed), seed=5, images=False)
    omega, current, _ = _side_current(sim)
    assert omega.shape[0] > 100
    rolling = 2 * 0.015 * R * VEH.weight_n / 4 / (VEH.gear_ratio * VEH.torque_constant_nm_a)
    for k in range(2):  # left, right
        w = omega[:, k].mean()
        fitted = s.drivetrain_noload_current_a[k] + s.drivetrain_viscous_a_per_rad_s[k] * w
        assert current[:, k].mean() == pytest.approx(fitted + rolling, rel=0.02)
    # the real Husky draws 2.5-5 A per side there (../shared/data/vulpi_husky)
    assert 2.5 < current.mean() < 5.0


def test_loss_current_opposes_rotation_and_vanishes_at_rest():
    s = SimSettings()
    w = np.array([[-3.0, -3.0, 3.0, 3.0], [0.0, 0.0, 0.0, 0.0], [0.05, 0.05, -0.05, -0.05]])
    i = drivetrain_loss_current(w, s)
    assert np.all(np.sign(i[0]) == np.sign(w[0])) and np.all(i[1] == 0.0)
    assert np.all(np.abs(i[2]) < np.abs(i[0])) and np.all(np.sign(i[2]) == np.sign(w[2]))
    np.testing.assert_allclose(i[0, 2], 0.5 * np.tanh(15.0) * (3.15 + 0.022 * 3.0))
    np.testing.assert_array_equal(
        drivetrain_loss_current(w, SimSettings(drivetrain_losses=False)), 0.0
    )


def test_each_effect_off_and_all_off_give_the_simulator_of_before():
    route = _route("gravel", 8.0)
    on = build_run(route, seed=3, images=False)
    off = build_run(_route("gravel", 8.0, realism=False), seed=3, images=False)
    no_loss = build_run(_route("gravel", 8.0, drivetrain_losses=False), seed=3, images=False)
    no_radius = build_run(
        _route("gravel", 8.0, rolling_radius=False, skid_steer=False), seed=3, images=False
    )
    no_skid = build_run(_route("gravel", 8.0, skid_steer=False), seed=3, images=False)
    m = off.motion
    # all off: r0 = r, and travel reduction = Eq. 22 slip = the model's slip, exactly
    assert (off.truth.r0_left_m, off.truth.r0_right_m) == (R, R)
    np.testing.assert_array_equal(m.r_eff_m, R)
    np.testing.assert_array_equal(m.travel_reduction, m.slip)
    np.testing.assert_array_equal(m.slip_eq22, m.slip)
    np.testing.assert_array_equal(off.run.ground_truth.slip, m.slip)
    side = m.speed_m_s[:, None] - m.omega_body_rad_s[:, 2, None] * VEH.track_m / 2 * np.array(
        [1.0, 1.0, -1.0, -1.0]
    )
    np.testing.assert_array_equal(m.omega_wheel_rad_s, side / ((1.0 - m.slip)[:, None] * R))
    # losses off: the currents of the simulator of before (Eq. 13 alone), to the bit
    np.testing.assert_array_equal(no_loss.run.wheels.current_a, off.run.wheels.current_a)
    assert on.run.wheels.current_a.mean() > off.run.wheels.current_a.mean() + 1.0
    # radius and skid-steer off (issue 15): the wheel rates of before; on: larger by r / r_eff
    np.testing.assert_array_equal(no_radius.run.wheels.omega_rad_s, off.run.wheels.omega_rad_s)
    moving = on.motion.speed_m_s > 0.4
    ratio = on.motion.omega_wheel_rad_s[moving] / m.omega_wheel_rad_s[moving]
    assert 1.008 < ratio.mean() < 1.012
    # skid-steer off alone: the sides' mean wheel rate is the same (the ICR model moves the
    # sides apart by the yaw rate, symmetrically), and chi = 1
    np.testing.assert_array_equal(no_skid.motion.track_factor, 1.0)
    assert (on.motion.track_factor > 1.3).all()
    np.testing.assert_allclose(
        on.motion.omega_wheel_rad_s.mean(axis=1),
        no_skid.motion.omega_wheel_rad_s.mean(axis=1),
        rtol=1e-3,
        atol=1e-4,
    )
    # the model's travel reduction is shared; the truth columns stay close to it
    np.testing.assert_array_equal(on.motion.slip, m.slip)
    assert np.abs(on.motion.travel_reduction - m.slip)[moving].max() < 0.002


def test_catalogue_concrete_and_sinkage():
    from furrow.sim import default_catalogue

    cat = default_catalogue()
    c = cat["concrete"]
    assert c.slip.mean < 0.001 and c.sinkage_m == 0.0
    assert c.motion_resistance.mean == pytest.approx(0.015)
    assert cat["ploughed"].sinkage_m > cat["gravel"].sinkage_m > cat["dirt_road"].sinkage_m
    # the paper's four classes keep their order in the travel-reduction truth
    means = {}
    for name in ("dirt_road", "unploughed", "gravel", "ploughed"):
        sim = build_run(f"train-{name.replace('_', '-')}", seed=4, images=False)
        moving = sim.motion.speed_m_s > 0.45
        means[name] = sim.motion.travel_reduction[moving].mean()
        assert abs(means[name] - cat[name].slip.mean) < 0.0015  # the seed's own variation
    assert list(means) == sorted(means, key=means.get)


def test_reference_preset_has_long_straight_legs_and_gentle_turns(reference):
    route = load_route("reference")
    assert route.gnss and route.speed_m_s == 0.5
    assert {s.terrain for s in route.segments} == {"concrete"}
    run, m = reference.run, reference.motion
    assert run.gnss is not None and run.wheels is not None
    # straight legs (|yaw rate| < 0.02 rad/s at cruise) of >= 20 m each: at least two
    moving = m.speed_m_s > 0.45
    straight = moving & (np.abs(m.omega_body_rad_s[:, 2]) < 0.02)
    edges = np.flatnonzero(np.diff(np.r_[0, straight.astype(int), 0]))
    dt = float(m.t_s[1] - m.t_s[0])
    legs = [
        float(np.sum(m.speed_m_s[a:b]) * dt) for a, b in zip(edges[::2], edges[1::2], strict=True)
    ]
    assert sum(leg >= 20.0 for leg in legs) >= 2
    # the turns: radius 1.5-4 m at their tightest, both directions
    yaw_rate = m.omega_body_rad_s[:, 2]
    turning = moving & (np.abs(yaw_rate) > 0.1)
    radius = m.speed_m_s[turning] / np.abs(yaw_rate[turning])
    assert 1.2 < radius.min() < 2.5 and np.median(radius) < 4.5
    assert yaw_rate.max() > 0.2 and yaw_rate.min() < -0.2
    # near level, RTK-grade GNSS
    assert np.degrees(np.abs(m.rpy_rad[:, :2])).max() < 1.5
    assert route.settings.gnss_noise_h_m <= 0.02


def test_ground_truth_files_of_before_still_read(tmp_path):
    """A ground_truth.csv with ``slip`` alone (written before issue 14, when r0 = r): both
    travel_reduction and slip_eq22 come back as its slip; new files keep their own."""
    from furrow.io.ground_truth import read_ground_truth, write_ground_truth
    from furrow.streams import GroundTruth

    t = np.arange(5, dtype=np.int64) * 10_000_000
    slip = np.linspace(0.001, 0.005, 5)
    old = read_ground_truth(write_ground_truth(GroundTruth(t, slip=slip), tmp_path / "old.csv"))
    np.testing.assert_array_equal(old.slip, slip)
    np.testing.assert_array_equal(old.extra["travel_reduction"], slip)
    np.testing.assert_array_equal(old.extra["slip_eq22"], slip)
    extra = {"travel_reduction": slip, "slip_eq22": slip + 0.01}
    new = read_ground_truth(
        write_ground_truth(GroundTruth(t, slip=slip, extra=extra), tmp_path / "new.csv")
    )
    np.testing.assert_array_equal(new.extra["slip_eq22"], slip + 0.01)
    no_slip = read_ground_truth(write_ground_truth(GroundTruth(t), tmp_path / "none.csv"))
    assert no_slip.slip is None and "slip_eq22" not in no_slip.extra
