"""Simulated runs written as bags, read back through furrow's reader, checked against their
ground truth (no images here: see test_sim_render.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from furrow.config import VehicleConfig
from furrow.estimation.attitude import rpy_from_quat_wxyz
from furrow.io import read_run
from furrow.io.trajectory import read_tum
from furrow.jobs.simulate import simulate
from furrow.sim import default_catalogue, load_route
from furrow.sim.sensors import drivetrain_loss_current
from furrow.sim.vehicle import GRAVITY_M_S2, rotation_rpy

VEH = VehicleConfig()


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "mixed"
    res = simulate("mixed", 7, out, images=False)  # the whole route: dirt road, then gravel
    return res, read_run(out)


def _at(t_ns, truth, name):
    return np.interp(t_ns, truth.t_ns, truth.extra[name])


def test_outputs_and_reader_round_trip(mixed):
    res, run = mixed
    assert {p.name for p in res.out_dir.iterdir()} == {
        "run.mcap",
        "ground_truth.csv",
        "ground_truth_tum.txt",
        "label_map.npz",
        "route.yaml",
        "sim_truth.json",
    }
    assert run.wheels.omega_rad_s.shape[1] == 4 and run.wheels.current_a.shape[1] == 4
    assert run.imu.quat_wxyz is not None and run.gnss is not None and run.stereo is None
    truth = run.ground_truth
    for col in ("speed", "roll", "pitch", "F1", "F2", "F3", "F4", "f_r", "a_z", "distance"):
        assert col in truth.extra
    assert set(truth.labels) == {"dirt_road", "gravel"}
    tum = read_tum(res.ground_truth_tum)
    np.testing.assert_array_equal(tum.t_ns, truth.t_ns)
    np.testing.assert_allclose(tum.position_xyz_m, truth.position_xyz_m, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(truth.quat_wxyz, axis=1), 1.0, atol=1e-9)
    # rates: IMU 100 Hz, wheels 20 Hz, GNSS 5 Hz
    assert np.median(np.diff(run.imu.t_ns)) == 10_000_000
    assert np.median(np.diff(run.wheels.t_ns)) == 50_000_000
    assert np.median(np.diff(run.gnss.t_ns)) == 200_000_000


def test_encoders_integrate_to_the_true_path_length(mixed):
    res, run = mixed
    truth, w = run.ground_truth, run.wheels
    st = json.loads(res.sim_truth.read_text())
    r0 = np.array([st["r0_left_m"]] * 2 + [st["r0_right_m"]] * 2)  # FL, RL, FR, RR
    dt = 0.05  # each sample is the count difference over the previous wheel period
    slip = np.interp(w.t_ns, truth.t_ns, truth.slip)  # the travel reduction, against r0
    travelled = np.sum((w.omega_rad_s * r0).mean(1) * (1.0 - slip) * dt)
    start_ns, end_ns = w.t_ns[0] - int(dt * 1e9), w.t_ns[-1]
    sel = (truth.t_ns >= start_ns) & (truth.t_ns <= end_ns)
    path = np.sum(np.linalg.norm(np.diff(truth.position_xyz_m[sel], axis=0), axis=1))
    assert path > 15.0
    assert travelled == pytest.approx(path, rel=0.005)  # the bound
    assert travelled == pytest.approx(path, rel=2e-4)  # what quantisation and noise leave
    # the slip is what makes it close: omega * r0 alone overshoots by the mean slip (~0.3 %)
    free_rolling = np.sum((w.omega_rad_s * r0).mean(1) * dt)
    assert free_rolling / path - 1 > 0.0015
    # and against the undeformed radius, the paper's Eq. 22 slip closes it
    eq22 = np.interp(w.t_ns, truth.t_ns, truth.extra["slip_eq22"])
    travelled_r = np.sum(w.mean_omega_rad_s() * VEH.wheel_radius_m * (1.0 - eq22) * dt)
    assert travelled_r == pytest.approx(path, rel=2e-4)
    d = truth.extra["distance"]
    assert d[sel][-1] - d[sel][0] == pytest.approx(path, rel=1e-3)


def test_currents_follow_eq13(mixed):
    _, run = mixed
    truth, w = run.ground_truth, run.wheels
    k = VEH.gear_ratio * VEH.torque_constant_nm_a
    torque = np.column_stack([_at(w.t_ns, truth, f"T{i}") for i in range(1, 5)])
    omega = np.column_stack([_at(w.t_ns, truth, f"omega{i}") for i in range(1, 5)])
    loss = drivetrain_loss_current(omega, load_route("mixed").settings)
    assert 1.2 < loss[omega[:, 0] > 2.5].mean() < 1.7  # half a side's, per wheel (A)
    current = w.current_a - loss  # the drivetrain's losses removed
    resid = current - torque / k  # Eq. 13: T = tau k_t I
    assert abs(resid.mean()) < 0.003
    assert 0.012 < resid.std() < 0.03  # the sensor noise (0.02 A) and ADC step
    # on the move, Eq. 13 with the grade and inertial force removed gives back f_r
    speed = _at(w.t_ns, truth, "speed")
    moving = speed > 0.45
    loads = np.column_stack([_at(w.t_ns, truth, f"F{i}") for i in range(1, 5)])
    rpy = np.column_stack([_at(w.t_ns, truth, n) for n in ("roll", "pitch", "yaw")])
    f_body = np.einsum("nji,j->ni", rotation_rpy(rpy), [0.0, 0.0, GRAVITY_M_S2])
    accel_x = np.gradient(speed, w.t_ns * 1e-9)
    traction = VEH.mass_kg * (f_body[:, 0] + accel_x)
    drive = k * current.sum(1) / VEH.wheel_radius_m
    f_r_est = (drive - traction)[moving].sum() / loads.sum(1)[moving].sum()
    f_r_true = (_at(w.t_ns, truth, "f_r") * loads.sum(1))[moving].sum() / loads.sum(1)[moving].sum()
    assert f_r_est == pytest.approx(f_r_true, rel=0.03)


def test_imu_and_gnss_against_truth(mixed):
    _, run = mixed
    truth, imu = run.ground_truth, run.imu
    rpy_imu = rpy_from_quat_wxyz(imu.quat_wxyz)
    for i, name in enumerate(("roll", "pitch")):
        err = rpy_imu[:, i] - _at(imu.t_ns, truth, name)
        assert np.degrees(np.abs(err)).max() < 1.0  # Xsens-like: 0.2 deg std
    g = np.linalg.norm(imu.accel_m_s2, axis=1)
    assert abs(np.median(g) - GRAVITY_M_S2) < 0.05
    pos = np.column_stack(
        [np.interp(run.gnss.t_ns, truth.t_ns, truth.position_xyz_m[:, i]) for i in range(3)]
    )
    err = run.gnss.position_enu_m - pos
    assert np.sqrt((err[:, :2] ** 2).mean()) < 0.05  # RTK: cm level
    assert np.abs(np.degrees(truth.extra["pitch"])).max() > 1.0  # undulation: a few degrees
    assert np.abs(np.degrees(truth.extra["pitch"])).max() < 10.0


def test_label_map_matches_truth_labels(mixed):
    res, run = mixed
    lm = np.load(res.label_map)
    names = [str(n) for n in lm["class_names"]]
    xy = run.ground_truth.position_xyz_m[:, :2]
    ij = np.rint((xy - lm["origin_xy_m"]) / float(lm["cell_size_m"])).astype(int)
    got = np.asarray(names)[lm["labels"][ij[:, 0], ij[:, 1]]]
    assert (got == run.ground_truth.labels).mean() > 0.99
    assert set(got) == {"dirt_road", "gravel"}


@pytest.mark.slow
def test_same_seed_same_ground_truth_bytes(tmp_path):
    a = simulate("high-slip", 11, tmp_path / "a", duration_s=8.0, images=False)
    b = simulate("high-slip", 11, tmp_path / "b", duration_s=8.0, images=False)
    c = simulate("high-slip", 12, tmp_path / "c", duration_s=8.0, images=False)
    d = simulate("high-slip", 11, tmp_path / "d", duration_s=8.0, resolution=(64, 48))
    assert a.ground_truth.read_bytes() == b.ground_truth.read_bytes()
    assert a.ground_truth.read_bytes() == d.ground_truth.read_bytes()  # images change nothing
    assert a.label_map.read_bytes() != b"" and np.array_equal(
        np.load(a.label_map)["labels"], np.load(b.label_map)["labels"]
    )
    assert a.route_file.read_text() == b.route_file.read_text()
    again = simulate(a.route_file, 11, tmp_path / "e", duration_s=8.0, images=False)
    assert again.ground_truth.read_bytes() == a.ground_truth.read_bytes()  # route.yaml reproduces
    assert a.ground_truth.read_bytes() != c.ground_truth.read_bytes()


def _vertical_accel(run):
    """Gravity-compensated vertical acceleration from the IMU's own attitude (m/s^2)."""
    from scipy.spatial.transform import Rotation

    q = run.imu.quat_wxyz
    R = Rotation.from_quat(np.column_stack([q[:, 1:], q[:, :1]])).as_matrix()
    return np.einsum("nij,nj->ni", R, run.imu.accel_m_s2)[:, 2] - GRAVITY_M_S2


@pytest.mark.slow
def test_vibration_per_class_matches_catalogue(tmp_path):
    cat = default_catalogue()
    stds = {}
    for name in ("dirt_road", "unploughed", "gravel", "ploughed"):
        out = tmp_path / name
        simulate(f"train-{name.replace('_', '-')}", 5, out, duration_s=40.0, images=False)
        run = read_run(out)
        cruise = np.interp(run.imu.t_ns, run.ground_truth.t_ns, run.ground_truth.extra["speed"])
        az = _vertical_accel(run)[cruise > 0.45]
        stds[name] = az.std()
        target = cat[name].profile.az_std_m_s2
        assert stds[name] == pytest.approx(target, rel=0.15), (name, stds[name], target)
    assert max(stds, key=stds.get) == "ploughed"
    assert stds["dirt_road"] < stds["unploughed"] < stds["gravel"] < stds["ploughed"]
    assert math.isclose(stds["dirt_road"], 0.026, rel_tol=0.15)


def _cli(args, capsys, monkeypatch):
    import sys

    from furrow.cli import main

    monkeypatch.setattr(sys, "argv", ["furrow", *args])
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_cli_writes_a_readable_run(tmp_path, capsys, monkeypatch):
    out = tmp_path / "gravel"
    args = ["simulate", "train-gravel", "--seed", "3", "--out", str(out)]
    code, stdout, _ = _cli([*args, "--duration", "4", "--resolution", "96x72"], capsys, monkeypatch)
    assert code == 0, stdout
    assert "train-gravel (seed 3): 4.0 s" in stdout
    run = read_run(out)
    assert len(run.stereo) == 34  # 8.5 Hz for 4 s
    left, right = run.stereo.pair(20)
    assert left.shape == (72, 96, 3) and right.shape == (72, 96)
    assert run.stereo.calibration.baseline_m == pytest.approx(0.24)
    assert set(run.ground_truth.labels) == {"gravel"}
    code, _, err = _cli(["simulate", "nowhere", "--out", str(tmp_path / "x")], capsys, monkeypatch)
    assert code == 1 and "not a preset; presets: train-ploughed" in err
    code, _, err = _cli([*args, "--resolution", "640by480"], capsys, monkeypatch)
    assert code == 1 and "give WIDTHxHEIGHT" in err
