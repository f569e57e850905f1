"""report.html as a user sees it: headless Chromium (Debian's ``chromium``) loads the demo's
report and the Husky bag's, over the DevTools protocol (tests/browser.py). The test fails on a
console error or a broken image, saves a full-page screenshot into its tmp_path and checks it
and the rendered page: no "nan", the key figures in units.

Skipped only where neither chromium nor the real data is there (a developer's machine); in CI
(FURROW_DATA set) a missing chromium fails the test: ``make syslibs`` installs it as root.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest
import simruns
from browser import Browser, find_chromium
from matplotlib.image import imread

pytestmark = [pytest.mark.browser, pytest.mark.slow]

WIDTH = 1280
NAN = re.compile(r"\bnan\b", re.IGNORECASE)
DATA_URI = re.compile(r"data:image/png;base64,[A-Za-z0-9+/=]+")


@pytest.fixture(scope="module")
def chromium() -> str:
    path = find_chromium()
    if path is None:
        if os.environ.get("FURROW_DATA"):
            pytest.fail("chromium is not installed; CI installs it with `make syslibs` as root")
        pytest.skip("chromium is not installed (apt-get install chromium) and FURROW_DATA is unset")
    return path


@pytest.fixture(scope="module")
def husky_report(data_root, tmp_path_factory) -> Path:
    """``furrow run`` on the real Husky bag with the README's configuration."""
    from furrow.config import FurrowConfig
    from furrow.jobs.run import run_pipeline

    cfg = FurrowConfig.model_validate(
        {"sensors": {"imu_rpy_deg": [90, 0, -90]}, "graph": {"gnss_vertical_sigma_min_m": 50}}
    )
    out = tmp_path_factory.mktemp("husky") / "run"
    run_pipeline(data_root / "rosbags" / "husky_outdoor_ros1.bag", out, cfg)
    return out / "report.html"


def _report(request, which: str) -> Path:
    if which == "demo":
        return simruns.demo(request.getfixturevalue("tmp_path_factory")).report
    return request.getfixturevalue("husky_report")


@pytest.mark.parametrize("which", ["demo", "husky"])
def test_report_in_chromium(which, request, chromium, tmp_path):
    report = _report(request, which)
    shot = tmp_path / f"report_{which}.png"
    with Browser(chromium, tmp_path / "profile") as page:
        page.load(report.resolve().as_uri())
        broken = page.evaluate(
            "Array.from(document.images)"
            ".filter(i => !i.complete || i.naturalWidth === 0).map(i => i.alt)"
        )
        n_images = page.evaluate("document.images.length")
        text = page.evaluate("document.body.innerText")
        dom = page.evaluate("document.documentElement.outerHTML")
        size = page.screenshot_full_page(shot, WIDTH)
        errors = page.console_errors()
    assert not errors, f"console errors: {errors}"
    assert not broken, f"broken images: {broken}"
    assert n_images == dom.count("<figure>") >= 3
    # the screenshot: a PNG of the size asked for, not blank
    img = imread(shot)
    assert (img.shape[1], img.shape[0]) == size and size[0] == WIDTH and size[1] > 1500
    top = img[:900, :, :3]
    assert top.std() > 0.05 and len(np.unique(top.reshape(-1, 3), axis=0)) > 20
    # the page: no NaN anywhere, the first screen in units
    assert not NAN.search(text) and not NAN.search(DATA_URI.sub("", dom))
    start = text.index("The run at a glance")
    glance = text[start : text.index("\nFigures\n", start)]
    for needle in ("Duration", "Distance travelled", " m\t", "Sensors used", "Sensors missing"):
        assert needle in glance, needle
    assert re.search(r"Travel reduction\t-?\d+\.\d\d % ± \d+\.\d\d %", glance)
    assert re.search(r"Slip scale calibrated\t(yes|no)", glance)
    if which == "demo":  # ground truth: ATEs in m, NEES and coverage explained
        assert re.search(r"ATE, fused\t\d+\.\d{3} m", glance)
        assert "Position NEES" in glance and "3 expected" in glance and "overconfident" in glance
        assert "95 % expected" in glance
        assert "SE(3)-aligned" in text
    else:  # no motor currents, no stereo, no truth: said, not drawn empty
        assert "No motion-resistance (f_r) strip" in text
        assert "motor currents" in glance


def test_calibration_page_fits_a_1024_px_window(request, chromium, tmp_path):
    """The demo's calibration.html in a 1024 CSS px window: nothing runs off the right edge,
    the legs table included (its scrolling box does not need to scroll)."""
    demo = simruns.demo(request.getfixturevalue("tmp_path_factory"))
    with Browser(chromium, tmp_path / "profile") as page:
        page.send(
            "Emulation.setDeviceMetricsOverride",
            width=1024,
            height=800,
            deviceScaleFactor=1,
            mobile=False,
        )
        page.load((demo.out_dir / "calibration.html").resolve().as_uri())
        doc = page.evaluate(
            "[document.documentElement.scrollWidth, document.documentElement.clientWidth]"
        )
        boxes = page.evaluate(
            "Array.from(document.querySelectorAll('div.scroll'))"
            ".map(d => [d.scrollWidth, d.clientWidth])"
        )
        errors = page.console_errors()
    assert not errors, f"console errors: {errors}"
    assert doc[0] <= doc[1], doc  # the client width is 1024 less a vertical scroll bar
    assert boxes and all(inner <= box for inner, box in boxes), boxes
