"""``furrow calibrate``: the zero-condition rolling radii, VO scale, track and loss current
recovered from synthetic reference runs with known errors, and each refusal."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from furrow.config import FurrowConfig, load_config
from furrow.jobs.calibrate import CalibrationError, calibrate, write_calibration
from furrow.streams import GnssData, ImuData, Run, WheelData

R = 0.165
TRACK_TRUE = 0.60  # a skid-steer's effective track is wider than the geometric 0.54 m


def reference_run(
    rho=(-0.011, -0.008),
    legs: int = 4,
    leg_m: float = 25.0,
    seed: int = 0,
    gnss_white_m: float = 0.01,
    gnss_drift_m: float = 0.01,
    gnss_jumps_m: float = 0.0,
    label: str | None = "concrete",
    with_gnss: bool = True,
    loss=((2.0, 1.5), (2.2, 1.3)),
) -> Run:
    """Straight legs joined by 180 deg turns of 3 m radius at 0.5 m/s on level hard ground
    (travel reduction 0): wheel rates from each side's r0 = r (1 + rho), a gyro with a
    bias, RTK GNSS with white noise and a Gauss-Markov drift (30 s), side currents of a
    drivetrain loss I0 + k v plus 1.5 % rolling resistance."""
    rng = np.random.default_rng(seed)
    v, hz = 0.5, 100.0
    seg = []
    for k in range(legs):
        seg.append(("straight", leg_m / v, 0.0))
        if k < legs - 1:
            seg.append(("turn", math.pi * 3.0 / v, v / 3.0 * (1 if k % 2 == 0 else -1)))
    rates = np.concatenate([np.full(int(d * hz), w) for _, d, w in seg])
    rates = np.concatenate([np.zeros(int(2 * hz)), rates, np.zeros(int(2 * hz))])
    speed = np.concatenate(
        [np.zeros(int(2 * hz)), np.full(rates.size - int(4 * hz), v), np.zeros(int(2 * hz))]
    )
    # smooth starts and stops (1 s ramps)
    kern = np.ones(int(hz)) / hz
    speed = np.convolve(speed, kern, "same")
    rates = np.convolve(rates, kern, "same")
    n = speed.size
    t = np.arange(n) / hz
    t_ns = (t * 1e9).astype(np.int64) + 1_000_000_000_000
    yaw = np.concatenate([[0.0], np.cumsum(rates[:-1] / hz)])
    pos = np.concatenate(
        [
            [[0.0, 0.0]],
            np.cumsum(
                np.column_stack([speed[:-1] * np.cos(yaw[:-1]), speed[:-1] * np.sin(yaw[:-1])])
                / hz,
                axis=0,
            ),
        ]
    )
    vl = speed - rates * TRACK_TRUE / 2
    vr = speed + rates * TRACK_TRUE / 2
    om_l, om_r = vl / (R * (1 + rho[0])), vr / (R * (1 + rho[1]))
    tw = np.arange(5, n, 5)  # 20 Hz, each the mean over the period ending at its stamp
    mean5 = lambda x: x[: (n // 5) * 5].reshape(-1, 5).mean(axis=1)[: tw.size]  # noqa: E731
    om = np.column_stack([mean5(om_l), mean5(om_l), mean5(om_r), mean5(om_r)])
    om = om + rng.normal(0, 0.002, om.shape)
    cur_side = []
    per_amp = 78.71 * 0.044 / R
    for side, vs in ((0, vl), (1, vr)):
        i0, k = loss[side]
        cur_side.append(
            np.tanh(vs / 0.02) * (i0 + k * np.abs(vs))
            + 0.015 * 313.6 / 2 / per_amp * np.tanh(vs / 0.02)
        )
    cur = np.column_stack([cur_side[0] / 2, cur_side[0] / 2, cur_side[1] / 2, cur_side[1] / 2])
    wheels = WheelData(t_ns[tw], om, cur[tw] + rng.normal(0, 0.02, (tw.size, 4)))
    bias = 0.003
    gyro = np.column_stack(
        [rng.normal(0, 0.002, n), rng.normal(0, 0.002, n), rates + bias + rng.normal(0, 0.003, n)]
    )
    acc = np.column_stack([np.gradient(speed, t), speed * rates, np.full(n, 9.80665)])
    acc = acc + rng.normal(0, 0.02, acc.shape)
    imu = ImuData(t_ns, gyro, acc)
    gnss = None
    if with_gnss:
        tg = np.arange(0, n, 20)  # 5 Hz
        phi = math.exp(-0.2 / 30.0)
        drift = np.zeros((tg.size, 2))
        e = rng.normal(0, gnss_drift_m * math.sqrt(1 - phi**2), (tg.size, 2))
        drift[0] = rng.normal(0, gnss_drift_m, 2)
        for i in range(1, tg.size):
            drift[i] = phi * drift[i - 1] + e[i]
        p = pos[tg] + drift + rng.normal(0, gnss_white_m, (tg.size, 2))
        if gnss_jumps_m:
            p[tg.size // 3 : tg.size // 3 + 15] += gnss_jumps_m
        xyz = np.column_stack([p, rng.normal(0, 0.02, tg.size)])
        cov = np.tile(np.diag([gnss_white_m**2, gnss_white_m**2, 0.02**2]), (tg.size, 1, 1))
        gnss = GnssData(t_ns[tg], xyz, cov, (40.0, 18.0, 80.0))
    truth = {"t_ns": t_ns[::10], "xy": pos[::10]}
    return Run(name=f"ref-{seed}", wheels=wheels, imu=imu, gnss=gnss, label=label, metadata=truth)


@pytest.fixture(scope="module")
def calibrated():
    run = reference_run()
    return run, calibrate([run], FurrowConfig())


def test_recovers_each_sides_rolling_radius_within_its_sigma(calibrated):
    _, res = calibrated
    c = res.calibration
    assert c.calibrated and c.reference == "rtk_gnss"
    sd = np.sqrt(np.diag(np.asarray(c.covariance)))
    for got, rho, s in (
        (c.rolling_radius_left_m, -0.011, sd[0]),
        (c.rolling_radius_right_m, -0.008, sd[1]),
    ):
        err = got / R - 1 - rho
        assert abs(err) < 3 * s, (err, s)
        assert s < 3e-4  # 0.03 % on 100 m of straight legs with RTK
    assert len(res.legs) == 4
    # the sides are strongly correlated (the common part is the GNSS's)
    C = np.asarray(c.covariance)
    assert C[0, 1] / (sd[0] * sd[1]) > 0.5


def test_effective_track_and_loss_current(calibrated):
    _, res = calibrated
    c = res.calibration
    assert c.effective_track_m == pytest.approx(
        TRACK_TRUE, abs=max(3 * c.effective_track_std_m, 0.01)
    )
    # at the legs' 0.5 m/s, and its growth from the speed-ups and slow-downs
    at = np.array(c.loss_current_a) + 0.5 * np.array(c.loss_current_a_per_m_s)
    np.testing.assert_allclose(at, [2.75, 2.85], atol=0.05)
    np.testing.assert_allclose(c.loss_current_a_per_m_s, [1.5, 1.3], atol=0.4)


def test_overlay_round_trips_and_feeds_the_graph_prior(calibrated, tmp_path):
    _, res = calibrated
    files = write_calibration(res, tmp_path / "calibration.yaml")
    assert files["html"].is_file() and "furrow calibration" in files["html"].read_text()
    extra = tmp_path / "other.yaml"
    extra.write_text("graph:\n  max_iterations: 9\n")
    cfg = load_config([files["calibration"], extra])
    assert cfg.graph.max_iterations == 9
    assert cfg.calibration == res.calibration
    mean, cov = cfg.calibration.constants_prior(cfg.vehicle, cfg.graph.vo_scale_prior_sigma)
    assert mean[0] == pytest.approx(res.calibration.rolling_radius_left_m / R - 1)
    assert np.sqrt(cov[0, 0]) < 3e-4  # against 2 % uncalibrated
    un = FurrowConfig().calibration.constants_prior(FurrowConfig().vehicle, 0.01)[1]
    assert np.sqrt(un[0, 0]) == pytest.approx(math.hypot(0.02, 0.005))
    assert cfg.calibration.sha256 and cfg.calibration.runs[0].name == "ref-0"


def test_report_names_a_run_given_in_memory_and_its_legs(calibrated, tmp_path):
    """calibration.html: a run given as an object (no file, no checksum) is named with where
    it came from, not "(None)"; the legs table is headed in short words with units that
    wrap, inside the report's scrolling box."""
    run, res = calibrated
    assert run.source is None
    assert res.calibration.runs[0].path == "given in memory, not read from a file"
    page = write_calibration(res, tmp_path / "calibration.yaml")["html"].read_text()
    header = page[page.index("<header>") : page.index("</header>")]
    assert "(None)" not in header and "ref-0 (given in memory, not read from a file)" in header
    tables = page[page.index("<h2>Tables</h2>") :]
    assert tables.index("<h3>Straight legs</h3>") < tables.index('<div class="scroll"><table')
    heads = re.findall(r"<th>([^<]*)</th>", tables)
    assert heads[:3] == ["leg", "start (s)", "end (s)"] and "reference (m)" in heads
    assert not [h for h in heads if "_" in h]  # no snake_case names that cannot wrap


def test_leg_plot_puts_the_legs_on_whole_numbers(calibrated):
    import matplotlib.pyplot as plt

    from furrow.jobs.calibrate import _leg_figure

    _, res = calibrated
    fig = _leg_figure(res)
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        ticks = [t for t in ax.get_xticks() if lo <= t <= hi]
        assert ticks == list(range(len(res.legs))), ticks  # 0, 1, 2, 3: no 0.5 steps
    plt.close(fig)


def test_with_a_surveyed_distance_instead_of_gnss():
    run = reference_run(with_gnss=False, legs=2)
    # marker to marker: the two legs (each from or to rest) have the same length; take it
    # from the RTK fixes of the same drive
    legs = calibrate([reference_run(legs=2)], FurrowConfig()).legs
    d = float(
        np.mean(0.5 * (legs["wheel_left_m"] * (1 - 0.011) + legs["wheel_right_m"] * (1 - 0.008)))
    )
    res = calibrate([run], FurrowConfig(), distance_m=d, distance_sigma_m=0.005)
    c = res.calibration
    assert c.reference == "distance"
    assert c.rolling_radius_left_m / R - 1 == pytest.approx(-0.011, abs=1e-3)


def test_refuses_too_little_straight_travel():
    with pytest.raises(CalibrationError, match=r"m of straight travel, a calibration needs >= 20"):
        calibrate([reference_run(legs=1, leg_m=12.0)], FurrowConfig())


def test_refuses_without_an_absolute_reference():
    with pytest.raises(CalibrationError, match="no absolute reference.*RTK GNSS.*--distance-m"):
        calibrate([reference_run(with_gnss=False)], FurrowConfig())


def test_refuses_soft_ground_and_an_unknown_surface():
    with pytest.raises(CalibrationError, match="not hard ground"):
        calibrate([reference_run(label="ploughed")], FurrowConfig())
    with pytest.raises(CalibrationError, match="surface is not known.*--surface concrete"):
        calibrate([reference_run(label=None)], FurrowConfig())
    res = calibrate([reference_run(label=None)], FurrowConfig(), surface="asphalt")
    assert res.calibration.calibrated


def test_refuses_residuals_too_large():
    with pytest.raises(CalibrationError, match="residuals .* RMS"):
        calibrate([reference_run(gnss_jumps_m=0.8)], FurrowConfig())


def test_vo_scale_relative_and_absolute(monkeypatch):
    """A VO 0.4 % short (a baseline 0.4 % too short in the calibration) against wheels on a
    1.1 % small rolling radius: the ratio and, with RTK, lambda itself."""
    import furrow.estimation.vo as vo_mod

    run = reference_run()
    lam_true = 0.004

    class FakeVO:
        def __init__(self, t_ns, T):
            self.t_ns, self._T = t_ns, T

        def T_world_body(self, T_bc):
            return self._T

    def fake_run_vo(stereo, cfg):
        # the truth's positions shrunk by 1 + lambda (what a short baseline does)
        t_ns, xy = stereo
        T = np.tile(np.eye(4), (len(t_ns), 1, 1))
        T[:, :2, 3] = xy / (1 + lam_true)
        return FakeVO(t_ns, T)

    monkeypatch.setattr(vo_mod, "run_vo", fake_run_vo)
    run = replace(run, stereo=(run.metadata["t_ns"], run.metadata["xy"]))
    res = calibrate([run], FurrowConfig())
    c = res.calibration
    sd = np.sqrt(np.diag(np.asarray(c.covariance)))
    assert c.vo_scale == pytest.approx(lam_true, abs=max(3 * sd[2], 5e-4))
    assert "vo_m" in res.legs


def test_vo_scale_counts_only_the_travel_the_vo_measured(monkeypatch):
    """A VO that loses the images for 1.2 s in each straight leg starts a new segment at its
    last pose (furrow.estimation.vo), so its path lacks the lost frames' travel. The ratio is
    taken over what each segment measured; the wheels' travel over the gaps made the VO look
    1.6 % short on furrow.sim's reference seed 6 (lambda +1.23 % against the true -0.12 %,
    sigma 0.04 %)."""
    import furrow.estimation.vo as vo_mod

    run = reference_run()
    lam_true = 0.004
    t_ns, xy = run.metadata["t_ns"], run.metadata["xy"]
    t = (t_ns - t_ns[0]) * 1e-9
    lost = np.zeros(t.size, bool)
    for k in range(4):  # the middle of each 50 s leg (legs and 18.8 s turns from t = 2 s)
        mid = 2.0 + k * (50.0 + math.pi * 3.0 / 0.5) + 25.0
        lost |= (t >= mid) & (t < mid + 1.2)
    keep = ~lost
    restart = np.flatnonzero(np.diff(lost.astype(int)) == -1) + 1  # first frame after a gap
    seg = np.cumsum(np.isin(np.arange(t.size), restart))
    pos = xy / (1 + lam_true)
    for i in restart:  # each new segment starts at the last pose before its gap
        last = np.flatnonzero(keep[:i])[-1]
        pos[i:] -= pos[i] - pos[last]

    class FakeVO:
        def __init__(self, segment):
            self.t_ns, self._T = t_ns[keep], np.tile(np.eye(4), (int(keep.sum()), 1, 1))
            self._T[:, :2, 3] = pos[keep]
            if segment:
                self.segment = seg[keep]

        def T_world_body(self, T_bc):
            return self._T

    lams = {}
    for segment in (False, True):
        monkeypatch.setattr(vo_mod, "run_vo", lambda stereo, cfg, s=segment: FakeVO(s))
        res = calibrate([replace(run, stereo=(t_ns, xy))], FurrowConfig())
        lams[segment] = res.calibration.vo_scale
        sd = float(np.sqrt(np.asarray(res.calibration.covariance)[2, 2]))
    assert lams[False] - lam_true > 0.004  # the gaps' 4 x 0.6 m of 100 m counted as VO's
    assert lams[True] == pytest.approx(lam_true, abs=max(3 * sd, 5e-4))


class _OffsetVO:
    """A VO whose scale follows its disparity offset's error, as the stereo VO's does: its path
    is the truth / (1 + lambda) x (1 + GAIN (offset - the rig's true offset)). Estimated, the
    offset lands at ``estimate`` (the ground's texture pulls it); held, at the given value."""

    GAIN = 0.02  # scale per px of offset error (furrow.sim's rig at 320 px: 0.9-2.2 %/px)
    TRUE = -0.05

    def __init__(self, t_ns, xy, lam, offset, estimated, width=320):
        self.t_ns = t_ns
        self._T = np.tile(np.eye(4), (t_ns.size, 1, 1))
        self._T[:, :2, 3] = xy / (1 + lam) * (1 + self.GAIN * (offset - self.TRUE))
        self.disparity_offset_px = offset
        self.disparity_offset_sigma_px = 0.004 if estimated else float("nan")
        self.disparity_offset_estimated = estimated
        self.image_width_px = width

    def T_world_body(self, T_bc):
        return self._T


def test_the_rigs_disparity_offset_is_calibrated_and_held_in_the_field(monkeypatch):
    """The disparity offset is a constant of the rig, but the VO's estimate moves with the
    ground (furrow.sim seeds 1-5: -0.10..-0.18 px on the concrete reference, -0.04..-0.12 on
    the fields, truth -0.05), and the VO's scale moves with it: lambda calibrated with the
    reference's estimate did not carry to a field run that estimated its own (seed 2: the
    concrete VO +0.30 % long, the dirt road's -0.00 %). The calibration keeps the reference's
    offset, measures lambda on a VO held at it, and the field runs hold it too: lambda then
    corrects the field VO exactly, whatever the ground would have pulled its estimate to."""
    import furrow.estimation.vo as vo_mod
    from furrow.estimation.vo import vo_settings

    run = reference_run()
    lam_true = 0.004
    t_ns, xy = run.metadata["t_ns"], run.metadata["xy"]
    calls = []

    def fake_run_vo(stereo, cfg):
        calls.append(cfg)
        if cfg.estimate_disparity_offset:  # concrete pulls the estimate to -0.15 px
            return _OffsetVO(t_ns, xy, lam_true, -0.15, True)
        return _OffsetVO(t_ns, xy, lam_true, cfg.disparity_offset_px, False)

    monkeypatch.setattr(vo_mod, "run_vo", fake_run_vo)
    res = calibrate([replace(run, stereo=(t_ns, xy))], FurrowConfig())
    c = res.calibration
    assert [k.estimate_disparity_offset for k in calls] == [True, False]
    assert calls[1].disparity_offset_px == pytest.approx(-0.15)
    assert c.disparity_offset_px == pytest.approx(-0.15)
    assert c.disparity_offset_width_px == 320
    sd = float(np.sqrt(np.asarray(c.covariance)[2, 2]))
    scale_held = 1 + _OffsetVO.GAIN * (-0.15 - _OffsetVO.TRUE)  # the held VO's scale error
    assert (1 + c.vo_scale) * scale_held == pytest.approx(1 + lam_true, abs=max(3 * sd, 5e-4))

    # a field run at the same width holds the offset; at half the width, half of it in px
    cfg = FurrowConfig()
    cfg.calibration = c

    class Stereo:
        def __init__(self, w):
            self.calibration = type("K", (), {"width": w})()

    held = vo_settings(Stereo(320), cfg)
    assert not held.estimate_disparity_offset and held.disparity_offset_px == pytest.approx(-0.15)
    assert vo_settings(Stereo(160), cfg).disparity_offset_px == pytest.approx(-0.075)
    # the field VO held at it is corrected by lambda exactly; one that re-estimated its offset
    # on a field (-0.05 px there) comes out 0.2 % long
    field_held = (1 + c.vo_scale) * scale_held
    field_own = (1 + c.vo_scale) * (1 + _OffsetVO.GAIN * (-0.05 - _OffsetVO.TRUE))
    assert field_held == pytest.approx(1 + lam_true, abs=5e-4)
    assert field_own - (1 + lam_true) > 1.5e-3
    # off: the config's own settings
    cfg.vo.offset_from_calibration = False
    assert vo_settings(Stereo(320), cfg).estimate_disparity_offset
    # uncalibrated: unchanged
    assert vo_settings(Stereo(320), FurrowConfig()).estimate_disparity_offset


def test_real_vulpi_concrete_runs_are_refused_with_what_to_add(data_root):
    """The six real Vulpi CONCRETE runs are a natural reference, but they log no GNSS and no
    camera: calibrate says what an absolute reference would take."""
    folder = data_root / "vulpi_husky" / "CONCRETE"
    with pytest.raises(CalibrationError, match="no absolute reference.*RTK GNSS.*--distance-m"):
        calibrate([folder], FurrowConfig())


def test_cli_calibrate_refusal_is_one_line(data_root, tmp_path):
    import subprocess
    import sys

    folder = data_root / "vulpi_husky" / "CONCRETE"
    out = tmp_path / "calib.yaml"
    proc = subprocess.run(
        [sys.executable, "-m", "furrow.cli", "calibrate", str(folder), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "reading" not in ln]
    assert len(lines) == 1 and "no absolute reference" in lines[0]
    assert "Traceback" not in proc.stderr and not out.exists()


@pytest.mark.slow
def test_recovers_the_simulators_rolling_radii_on_the_reference_preset():
    """furrow.sim's reference preset (concrete, three 30 m legs, RTK; no images): each side's
    r0, which the simulator puts 1 % below the config's radius and 0.3 % apart, within
    3 sigma, the sigma below 0.03 %; the loss current near the simulator's at 0.5 m/s."""
    from furrow.sim.simulate import build_run

    sim = build_run("reference", seed=2, images=False)
    t = sim.truth
    assert t.r0_left_m < 0.995 * R and t.r0_left_m != t.r0_right_m
    c = calibrate([sim.run], sim.config).calibration
    sd = np.sqrt(np.diag(np.asarray(c.covariance)))
    for got, true, s in (
        (c.rolling_radius_left_m, t.r0_left_m, sd[0]),
        (c.rolling_radius_right_m, t.r0_right_m, sd[1]),
    ):
        assert abs(got / true - 1) < max(3 * s, 1e-4), (got / true - 1, s)
        assert s < 3e-4
    v = 0.5
    for side in range(2):
        om = v / (t.r0_left_m if side == 0 else t.r0_right_m)
        true_i = t.drivetrain_noload_current_a[side] + t.drivetrain_viscous_a_per_rad_s[side] * om
        got_i = c.loss_current_a[side] + c.loss_current_a_per_m_s[side] * v
        assert got_i == pytest.approx(true_i, rel=0.05)
