"""Proprioceptive patch features (paper Section 5.2) on synthetic runs with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from furrow.config import FurrowConfig, rpy_to_matrix
from furrow.errors import DataError
from furrow.estimation.load import wheel_loads
from furrow.features.proprio import (
    PROPRIO_EXT_FEATURES,
    VehicleStates,
    patch_boundaries_ns,
    patch_index,
    proprio_feature_table,
    travelled_distance_m,
    vertical_acceleration,
)
from furrow.features.table import set_columns
from furrow.streams import GroundTruth, ImuData, Run, WheelData

G = 9.80665
CFG = FurrowConfig()
V = CFG.vehicle
TAU_KT_R = V.gear_ratio * V.torque_constant_nm_a / V.wheel_radius_m


def synthetic_run(
    duration_s=14.1,
    speed=0.5,
    roll=0.0,
    pitch=0.0,
    current=(3.0, 4.0),
    vib_amp=0.0,
    vib_hz=5.0,
    imu_gap_s=None,
    label="LOAM",
    truth=None,
):
    """A Husky driving at constant speed on a constant tilt, optionally with a world-vertical
    sinusoidal vibration, IMU at 50 Hz and wheels at 15 Hz per side."""
    t_imu = np.arange(0, duration_s, 0.02)
    if imu_gap_s is not None:
        t_imu = t_imu[(t_imu < imu_gap_s[0]) | (t_imu >= imu_gap_s[1])]
    R = rpy_to_matrix(roll, pitch, 0.0)
    a_vert = vib_amp * np.sin(2 * np.pi * vib_hz * t_imu)
    f_world = np.column_stack([np.zeros_like(t_imu), np.zeros_like(t_imu), G + a_vert])
    accel = f_world @ R  # f_body = R^T f_world, row-wise
    t_w = np.arange(0, duration_s, 1 / 15)
    omega = np.full((t_w.size, 2), speed / V.wheel_radius_m)
    cur = np.tile(current, (t_w.size, 1))
    return Run(
        name="synthetic/1",
        imu=ImuData(
            t_ns=np.round(t_imu * 1e9).astype(np.int64),
            gyro_rad_s=np.zeros((t_imu.size, 3)),
            accel_m_s2=accel,
        ),
        wheels=WheelData(
            t_ns=np.round(t_w * 1e9).astype(np.int64), omega_rad_s=omega, current_a=cur
        ),
        label=label,
        ground_truth=truth,
    )


def cfg_with(**features):
    cfg = FurrowConfig()
    for k, v in features.items():
        setattr(cfg.features, k, v)
    return cfg


def test_distance_and_boundaries():
    t = np.arange(0, 10_000_000_001, 100_000_000, dtype=np.int64)  # 0..10 s
    d = travelled_distance_m(t, np.full(t.size, -0.5))  # reversing counts as travel
    assert np.isclose(d[-1], 5.0)
    b = patch_boundaries_ns(t, d, 0.7)
    assert len(b) == 8  # 7 complete patches of 0.7 m in 5 m
    assert np.allclose(np.diff(b), 1.4e9, atol=2)
    idx = patch_index(np.array([0, 1_399_999_999, 1_400_000_001, 9_900_000_000]), b)
    assert list(idx) == [0, 0, 1, -1]


def test_patches_from_wheel_speed():
    t = proprio_feature_table(synthetic_run(), CFG)
    assert len(t) == 10  # 0.5 m/s for 14.1 s: 7.05 m
    assert np.allclose(np.diff(t["t_start_ns"]) / 1e9, 1.4, atol=1e-6)
    assert (t["n_imu"].between(69, 71)).all() and (t["n_wheel"].between(20, 22)).all()
    assert t["valid_proprio"].all() and (t["label"] == "LOAM").all()
    assert list(t.columns[:4]) == ["patch_id", "run", "t_start_ns", "t_end_ns"]
    assert "slip_mean" not in t.columns  # no slip without estimated states


@pytest.mark.parametrize(("roll", "pitch"), [(0.0, 0.0), (0.08, -0.12), (-0.15, 0.2)])
def test_motion_resistance_eq13_with_load_compensation(roll, pitch):
    i_l, i_r = 3.0, 4.0
    run = synthetic_run(roll=roll, pitch=pitch, current=(i_l, i_r))
    F = wheel_loads(roll, pitch, V)
    # by hand: tau k_t I / (r F_z), sums per side and for the vehicle
    fr_paper = TAU_KT_R * (i_l + i_r) / F.sum()
    fr_uncomp = TAU_KT_R * (i_l + i_r) / V.weight_n
    fr_left = TAU_KT_R * i_l / (F[0] + F[1])
    fr_right_uncomp = TAU_KT_R * i_r / (V.weight_n / 2)
    # extended: the grade force m g sin(pitch) helps a nose-down vehicle, so the resistance
    # is the traction plus it (f_x = -g sin(pitch) on a still, tilted accelerometer)
    fr_ext = (TAU_KT_R * (i_l + i_r) + V.mass_kg * G * np.sin(pitch)) / F.sum()
    t = proprio_feature_table(run, cfg_with(load_compensation="paper"))
    assert np.allclose(t["fr"], fr_paper, rtol=1e-6)
    assert np.allclose(t["fr_paper"], fr_paper, rtol=1e-6)
    assert np.allclose(t["fr_uncomp"], fr_uncomp, rtol=1e-9)
    assert np.allclose(t["fr_left"], fr_left, rtol=1e-6)
    assert np.allclose(t["fr_right_uncomp"], fr_right_uncomp, rtol=1e-9)
    assert np.allclose(t["fr_extended"], fr_ext, rtol=1e-6)
    assert np.allclose(t["fr_std"], 0.0, atol=1e-9)
    t_ext = proprio_feature_table(run, cfg_with(load_compensation="extended"))
    assert np.allclose(t_ext["fr"], fr_ext, rtol=1e-6)
    t_none = proprio_feature_table(run, cfg_with(load_compensation="none"))
    assert np.allclose(t_none["fr"], fr_uncomp, rtol=1e-9)


def test_four_wheel_currents_sum_per_side():
    run = synthetic_run(current=(3.0, 4.0))
    w = run.wheels
    four = WheelData(w.t_ns, w.omega_rad_s, np.tile([1.0, 2.0, 1.5, 2.5], (len(w), 1)))
    run4 = Run(name="four", imu=run.imu, wheels=four, label="x")
    t = proprio_feature_table(run4, CFG)
    assert np.allclose(t["current_left_a"], 3.0) and np.allclose(t["current_right_a"], 4.0)


def test_vertical_acceleration_removes_gravity_on_any_tilt():
    rng = np.random.default_rng(0)
    rp = rng.uniform(-0.4, 0.4, (50, 2))
    a = rng.normal(0, 0.3, 50)  # world-vertical body acceleration
    f = np.stack(
        [rpy_to_matrix(r, p, 0.0).T @ [0, 0, G + ai] for (r, p), ai in zip(rp, a, strict=True)]
    )
    assert np.allclose(vertical_acceleration(f, rp), a)


def test_vibration_rms_std_and_bands():
    amp = 0.2
    run = synthetic_run(vib_amp=amp, vib_hz=5.0, roll=0.05, pitch=-0.1)
    raw = proprio_feature_table(run, cfg_with(az_lowpass_hz=0.0))
    # 7 whole cycles per patch at 50 Hz: RMS = std = A / sqrt(2), gravity fully removed
    assert np.allclose(raw["az_rms_m_s2"], amp / np.sqrt(2), rtol=0.02)
    assert np.allclose(raw["az_std_m_s2"], amp / np.sqrt(2), rtol=0.02)
    # the default 2 Hz low-pass keeps the body motion and drops this 5 Hz vibration
    lp = proprio_feature_table(run, CFG)
    assert (lp["az_rms_m_s2"] < 0.1 * amp).all()
    # the 5 Hz energy lands in the 4-8 Hz band of a_z, and is A^2/2 there
    inner = raw.iloc[1:-1]
    bands = inner[[f"az_band{k}_log" for k in range(6)]].to_numpy()
    assert (bands.argmax(axis=1) == 2).all()
    assert np.allclose(10 ** bands[:, 2], amp**2 / 2, rtol=0.1)
    assert set(PROPRIO_EXT_FEATURES) <= set(raw.columns)


def profile_run(speed, distance_m=24.0):
    """A Husky at constant ``speed`` over the same ground: the profile
    h(x) = sum_i A_i sin(2 pi f_i x) (f in cycles/m) felt by a rigid wheel as the vertical
    acceleration v^2 h''(x(t)) and the pitch rate v h'(x(t)) / 0.5 m."""
    comps = ((0.004, 1.0), (0.001, 6.0), (0.0003, 11.0), (0.0001, 20.0))  # (m, cycles/m)
    run = synthetic_run(duration_s=distance_m / speed, speed=speed)
    t = (run.imu.t_ns - run.imu.t_ns[0]) * 1e-9
    x = speed * t
    h2 = sum(-a * (2 * np.pi * f) ** 2 * np.sin(2 * np.pi * f * x) for a, f in comps)
    h1 = sum(a * 2 * np.pi * f * np.cos(2 * np.pi * f * x) for a, f in comps)
    run.imu.accel_m_s2[:, 2] += speed**2 * h2
    run.imu.gyro_rad_s[:, 1] = speed * h1 / 0.5
    return run


def test_vibration_per_metre_is_the_same_at_two_speeds():
    from furrow.features.sets import PROPRIO_DIST_FEATURES

    slow, fast = (proprio_feature_table(profile_run(v), CFG) for v in (0.3, 0.75))
    inner = slice(6, -8)  # the band-pass transients at the run's ends (a few metres)
    cols = [c for c in PROPRIO_DIST_FEATURES if c.startswith(("az_dband", "gy_dband"))]
    a = slow[cols].to_numpy()[inner]
    b = fast[cols].to_numpy()[: len(slow)][inner]
    assert np.isfinite(a).all() and np.isfinite(b).all()
    # per metre: equal (log10 within 0.05, i.e. 12 % in energy); per second: far apart
    assert np.abs(a - b).max() < 0.05
    per_s = [f"az_band{k}_log" for k in range(6)]
    assert np.abs(slow[per_s].to_numpy()[inner] - fast[per_s].to_numpy()[inner]).max() > 0.5
    # the 1 cycle/m undulation lands in the 0.5-1.5 cycles/m band: (v^2 h'')^2 / 2 over v^4
    # on average (a 0.7 m patch holds 0.7 of its cycles)
    e0 = 10 ** a[:, cols.index("az_dband0_log")]
    assert np.isclose(e0.mean(), (0.004 * (2 * np.pi) ** 2) ** 2 / 2, rtol=0.1)
    assert set_columns(slow, "proprio_dist")
    # at 1 m/s the 50 Hz IMU cannot resolve 32 cycles/m: that band is NaN, the others are not
    quick = proprio_feature_table(profile_run(1.0), CFG)
    assert quick["az_dband4_log"].isna().all() and quick["az_dband3_log"].notna().all()


def test_flagged_patch_with_few_samples():
    cfg = FurrowConfig()
    cfg.patches.min_samples = 20
    t = proprio_feature_table(synthetic_run(imu_gap_s=(3.0, 4.1)), cfg)
    # patch 2 spans 2.8-4.2 s: 10 IMU samples left
    assert not t.loc[2, "valid_proprio"]
    assert t.drop(index=2)["valid_proprio"].all()


def test_states_give_patches_tilt_and_slip():
    run = synthetic_run(pitch=0.1)
    tk = np.arange(0, 14.1, 0.1)
    x = 0.4 * tk  # the vehicle really moves at 0.4 m/s: 20 % slip
    slip = np.full(tk.size, 0.2)
    states = VehicleStates(
        t_ns=np.round(tk * 1e9).astype(np.int64),
        position_xyz_m=np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]),
        roll_pitch_rad=np.column_stack([np.zeros_like(tk), np.zeros_like(tk)]),  # level
        slip=slip,
        slip_sigma=np.full(tk.size, 0.01),
    )
    t = proprio_feature_table(run, CFG, states)
    assert len(t) == 8  # 5.6 m of real travel
    assert np.allclose(np.diff(t["t_start_ns"]) / 1e9, 1.75, atol=1e-6)
    assert np.allclose(t["slip_mean"], 0.2) and np.allclose(t["slip_std"], 0.0, atol=1e-12)
    assert np.allclose(t["slip_sigma_mean"], 0.01)
    # the states say level: the paper's loads are W/4, so f_r equals the uncompensated one
    assert np.allclose(t["fr_paper"], t["fr_uncomp"])
    assert set_columns(t, "proprio") == ["fr", "slip_mean", "az_rms_m_s2", "az_std_m_s2"]


def test_states_from_a_smoothed_run():
    from types import SimpleNamespace

    tk = np.arange(0, 14.1, 0.1)
    T = np.tile(np.eye(4), (tk.size, 1, 1))
    T[:, 0, 3] = 0.45 * tk
    sm = SimpleNamespace(
        t_ns=np.round(tk * 1e9).astype(np.int64),
        position_xyz_m=T[:, :3, 3],
        rpy_rad=np.column_stack([np.full(tk.size, 0.02), np.full(tk.size, -0.03), tk]),
        slip=np.full(tk.size, 0.1),
        slip_std=np.full(tk.size, 0.02),
    )
    states = VehicleStates.from_smoothed(sm)
    assert np.allclose(states.roll_pitch_rad, [0.02, -0.03])
    t = proprio_feature_table(synthetic_run(), CFG, states)
    assert np.allclose(t["slip_mean"], 0.1) and np.allclose(t["slip_sigma_mean"], 0.02)
    assert len(t) == int(0.45 * 14.0 / 0.7)


def test_labels_from_ground_truth():
    tt = np.arange(0, 14.1, 0.1)
    labels = np.where(tt < 7.0, "gravel", "dirt_road").astype(object)
    truth = GroundTruth(t_ns=np.round(tt * 1e9).astype(np.int64), labels=labels)
    t = proprio_feature_table(synthetic_run(label=None, truth=truth), CFG)
    assert list(t["label"][:5]) == ["gravel"] * 5
    assert list(t["label"][5:]) == ["dirt_road"] * 5
    t2 = proprio_feature_table(synthetic_run(label=None), CFG)
    assert t2["label"].isna().all()


def test_errors():
    run = synthetic_run()
    with pytest.raises(DataError, match="need IMU and wheel data"):
        proprio_feature_table(Run(name="w", wheels=run.wheels), CFG)
    with pytest.raises(DataError, match="less than one patch"):
        proprio_feature_table(synthetic_run(duration_s=1.0), CFG)
    with pytest.raises(DataError, match="slip has shape"):
        VehicleStates(t_ns=np.array([0, 1]), slip=np.zeros(3))


def test_vulpi_tables(data_root):
    from furrow.io import read_runs

    runs = read_runs(data_root / "vulpi_husky")
    t = proprio_feature_table(runs[0], CFG)
    assert len(t) >= 10 and t["valid_proprio"].all()
    assert (t["label"] == runs[0].label).all()
    cols = set_columns(t, "proprio")
    assert cols == ["fr", "az_rms_m_s2", "az_std_m_s2"]  # no slip on these logs
    assert np.isfinite(t[set_columns(t, "proprio_ext")].to_numpy()).all()
    # f_r of a Husky on concrete at 0.5 m/s: a few tenths; a_z low-passed: centimetres/s^2
    assert 0.2 < t["fr"].median() < 0.7
    assert 0.005 < t["az_std_m_s2"].median() < 0.2


def test_patch_slip_from_the_factor_graph_within_two_sigma():
    """Slip per patch from the graph's latent slip (issue: within 2 sigma for >= 90 %)."""
    from furrow.features.proprio import grouped_stats
    from furrow.graph.api import smooth_run
    from furrow.graph.synthetic import synthetic_run as graph_synthetic_run

    sr = graph_synthetic_run(duration_s=60.0, seed=3)
    states = VehicleStates.from_smoothed(smooth_run(sr.run, vo=sr.vo))
    t = proprio_feature_table(sr.run, CFG, states)
    bounds = np.r_[t["t_start_ns"].to_numpy(), t["t_end_ns"].to_numpy()[-1]]
    fine = np.arange(sr.t_ns[0], sr.t_ns[-1], 10_000_000)
    truth = grouped_stats(
        np.interp(fine, sr.t_ns, sr.slip_true), patch_index(fine, bounds), len(t)
    )["mean"]
    z = np.abs(t["slip_mean"] - truth) / t["slip_sigma_mean"]
    assert len(t) > 40
    assert np.mean(z < 2.0) >= 0.9


def test_a_stop_inside_a_patch_does_not_dilute_its_vibration():
    # 0.5 m/s with a 5 Hz vibration felt only while rolling, and a 3 s stop at 3.85 m (in the
    # sixth 0.7 m patch): its band energy and f_r should be those of the patches around it
    run = synthetic_run(duration_s=17.1, vib_amp=0.2, vib_hz=5.0)
    t_w = run.wheels.t_ns * 1e-9
    t_i = run.imu.t_ns * 1e-9
    stop = (7.7, 10.7)
    run.wheels.omega_rad_s[(t_w >= stop[0]) & (t_w < stop[1])] = 0.0
    still = (t_i >= stop[0]) & (t_i < stop[1])
    run.imu.accel_m_s2[still] = run.imu.accel_m_s2[still].mean(axis=0)  # the bare tilt
    rows = {}
    for excluded in (True, False):
        t = proprio_feature_table(run, cfg_with(standing_excluded=excluded, az_lowpass_hz=0.0))
        dur = (t["t_end_ns"] - t["t_start_ns"]) * 1e-9
        k = int(dur.to_numpy().argmax())
        assert dur[k] > 4.0  # the patch with the stop
        rows[excluded] = (t.loc[k, "az_band2_log"], t.loc[[k - 1, k + 1], "az_band2_log"].mean())
        rows[excluded] += (t.loc[k, "fr"], t.loc[[k - 1, k + 1], "fr"].mean())
    e_stop, e_near, fr_stop, fr_near = rows[True]
    assert abs(e_stop - e_near) < 0.05 and abs(fr_stop - fr_near) < 0.02 * fr_near
    e_stop, e_near, _, _ = rows[False]  # all samples: diluted by the standing seconds
    assert e_near - e_stop > 0.3
