"""graph.gnss_bias: auto (issue 24): the receiver class read off the log's NavSatStatus and
reported covariance, the bias model it picks, and the note that says so."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from furrow.config import FurrowConfig, load_config
from furrow.errors import DataError
from furrow.graph.gnssbias import receiver_class
from furrow.streams import GnssData

N = 100
RATE_HZ = 2.5


def fixes(
    sigma_h_axis_m: float,
    status: int | None = None,
    cov_type: int | None = 2,
    n: int = N,
) -> GnssData:
    """``n`` fixes at RATE_HZ with a diagonal reported covariance of ``sigma_h_axis_m`` per
    horizontal axis (2x vertical), all of one status and covariance type (None: absent)."""
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * int(1e9 / RATE_HZ)
    cov = np.tile(np.diag([1.0, 1.0, 4.0]) * sigma_h_axis_m**2, (n, 1, 1))
    return GnssData(
        t,
        np.zeros((n, 3)),
        cov,
        (40.0, 18.0, 80.0),
        status=None if status is None else np.full(n, status),
        service=None if status is None else np.ones(n, np.int64),
        cov_type=None if cov_type is None else np.full(n, cov_type),
    )


@pytest.mark.parametrize(
    ("status", "sigma_m", "want"),
    [
        (2, 0.01, "rtk"),  # GBAS_FIX: RTK
        (1, 0.3, "sbas"),  # SBAS_FIX
        (0, 1.5, "consumer"),  # plain FIX
        (0, 0.5, "consumer"),  # plain FIX: an SBAS-level sigma without augmentation is optimism
        (2, 0.3, "sbas"),  # GBAS_FIX with decimetres: RTK float, wider than the status says
        (1, 1.5, "consumer"),  # SBAS_FIX with a single point's sigma (the real Husky bag's)
        (0, 0.01, "rtk"),  # plain FIX with cm: a driver that does not report GBAS_FIX
    ],
)
def test_class_from_navsat_status(status, sigma_m, want):
    rc = receiver_class(fixes(sigma_m, status))
    assert rc.name == want
    name = {0: "FIX", 1: "SBAS_FIX", 2: "GBAS_FIX"}[status]
    assert rc.reason.startswith(f"GNSS receiver class {want}: status {name} on 100 % of {N} fixes")
    assert f"{RATE_HZ:.1f} Hz" in rc.reason and "\n" not in rc.reason


def test_status_majority_decides():
    g = fixes(0.01, 2)
    status = g.status.copy()
    status[:30] = 1  # 70 % GBAS_FIX, 30 % SBAS_FIX
    rc = receiver_class(GnssData(g.t_ns, g.position_enu_m, g.cov_3x3, g.origin_lla, status))
    assert rc.name == "rtk" and "status GBAS_FIX on 70 % of 100 fixes" in rc.reason


@pytest.mark.parametrize(
    ("sigma_m", "want"),
    [
        (0.01, "rtk"),
        (0.05, "rtk"),
        (0.2, "sbas"),
        (0.6, "sbas"),
        (0.8, "consumer"),
        (2.0, "consumer"),
    ],
)
def test_class_from_reported_covariance_without_status(sigma_m, want):
    """No NavSatStatus (a CSV): the reported horizontal sigma sqrt(var_e + var_n) decides,
    < 0.1 m rtk, < 1 m sbas (0.6 m per axis is 0.85 m; 0.8 m per axis 1.13 m)."""
    rc = receiver_class(fixes(sigma_m, status=None, cov_type=None))
    assert rc.name == want
    reported = float(re.search(r"reported horizontal sigma ([0-9.]+) m", rc.reason).group(1))
    assert reported == pytest.approx(np.sqrt(2) * sigma_m, rel=0.05)
    assert "no NavSatStatus" in rc.reason


@pytest.mark.parametrize("status", [None, 0])
def test_unknown_or_zero_covariance_is_consumer(status):
    """Covariance type UNKNOWN, or all zero: nothing says the fixes are good; consumer, the
    widest bias, is the safe choice."""
    assert receiver_class(fixes(0.01, status, cov_type=0)).name == "consumer"
    rc = receiver_class(fixes(0.0, status, cov_type=None))
    assert rc.name == "consumer" and "no reported covariance" in rc.reason


def test_gbas_with_unknown_covariance_trusts_the_status():
    assert receiver_class(fixes(0.0, 2, cov_type=0)).name == "rtk"


def test_gnss_data_checks_and_keeps_its_status():
    g = fixes(0.5, 1)
    sub = g.subset(np.arange(N) % 2 == 0)
    assert len(sub) == N // 2 and (sub.status == 1).all() and (sub.cov_type == 2).all()
    assert sub.service is not None and sub.origin_lla == g.origin_lla
    with pytest.raises(DataError, match="status has shape"):
        GnssData(g.t_ns, g.position_enu_m, g.cov_3x3, g.origin_lla, status=np.zeros(3))
    with pytest.raises(DataError, match="whole numbers"):
        GnssData(g.t_ns, g.position_enu_m, g.cov_3x3, g.origin_lla, status=np.full(N, 0.5))


def test_auto_resolves_through_the_class_and_off_under_fixed_lag():
    gc = FurrowConfig().graph
    assert gc.gnss_bias == "auto"
    assert gc.resolved_gnss_bias("sbas") == "sbas"
    assert gc.gnss_bias_process("consumer") == (1.5, 3.75, 180.0)
    assert gc.resolved_gnss_bias(None) == "off" and gc.gnss_bias_process(None) is None
    gc.smoother = "fixed_lag"  # its windows carry no GNSS bias: white fixes
    assert gc.resolved_gnss_bias("consumer") == "off" and gc.gnss_bias_process("rtk") is None
    gc.smoother = "batch"
    gc.gnss_bias = "rtk"  # an explicit class wins over the receiver's
    assert gc.resolved_gnss_bias("consumer") == "rtk"
    gc.gnss_bias = "off"
    assert gc.gnss_bias_process("consumer") is None


def test_yaml_off_and_auto(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("graph:\n  gnss_bias: off\n")
    assert load_config(p).graph.gnss_bias == "off"
    p.write_text("graph:\n  gnss_bias: auto\n")
    assert load_config(p).graph.gnss_bias == "auto"


@pytest.mark.parametrize("profile", ["rtk", "sbas", "consumer"])
def test_simulated_receiver_is_classed_as_its_profile(profile):
    """furrow.sim writes each profile's NavSatStatus, covariance and rate."""
    from furrow.sim import build_run, load_route

    r = load_route("train-gravel")
    r = r.model_copy(update={"settings": r.settings.with_gnss_profile(profile)})
    g = build_run(r, 5, duration_s=20.0, images=False).run.gnss
    rc = receiver_class(g)
    assert rc.name == profile, rc.reason
    rate = r.settings.gnss_rate_hz
    assert f"{rate:.1f} Hz" in rc.reason


def test_metrics_and_report_carry_the_receiver_note(tmp_path):
    """`furrow run` on a simulated consumer-receiver log (written as a bag, read back): the
    class and the bias model in metrics.json, the note in its notes and in the report."""
    from furrow.jobs.run import run_pipeline
    from furrow.jobs.simulate import simulate
    from furrow.sim import load_route

    r = load_route("train-gravel").without_realism()
    r = r.model_copy(update={"settings": r.settings.with_gnss_profile("consumer")})
    sim = simulate(r, 4, tmp_path / "sim", duration_s=20.0, images=False)
    res = run_pipeline(sim.out_dir, tmp_path / "out")
    m = json.loads(res.files["metrics"].read_text())
    rec = m["gnss_receiver"]
    assert rec["class"] == "consumer" and rec["bias_model"] == "consumer"
    assert rec["setting"] == "auto" and "status FIX on 100 %" in rec["reason"]
    note = [n for n in m["notes"] if n.startswith("GNSS receiver class consumer")]
    assert len(note) == 1 and "the consumer class's GNSS bias (1.50 m horizontal" in note[0]
    html = res.files["report"].read_text()
    assert "GNSS receiver class consumer: status FIX" in html
