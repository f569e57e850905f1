"""Figures (matplotlib Agg) and the self-contained report page."""

from __future__ import annotations

import base64
import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import LineCollection

from furrow.config import VehicleConfig
from furrow.errors import DataError
from furrow.mapping import (
    GroundPoints,
    MapLayers,
    overview_rows,
    plots,
    render_report,
    write_report,
)

CLASSES = ("dirt_road", "gravel", "unploughed")


def make_layers(with_truth: bool = True) -> MapLayers:
    k = 40
    labels = np.array(["dirt_road"] * 15 + ["gravel"] * 10 + ["unploughed"] * 10 + ["gravel"] * 5)
    truth = labels.copy()
    truth[[2, 3, 30]] = ["gravel", "unploughed", "gravel"]
    s = np.linspace(0, 20, k)
    slip = np.select(
        [labels == "dirt_road", labels == "gravel"], [0.002, 0.004], 0.003
    ) + 1e-4 * np.sin(s)
    return MapLayers(
        t_ns=np.arange(k, dtype=np.int64) * 500_000_000,
        position_xyz_m=np.column_stack([s, np.sin(s / 5), np.zeros(k)]),
        label=labels,
        class_names=CLASSES,
        slip=slip,
        slip_std=np.full(k, 3e-4),
        f_r=np.where(labels == "gravel", 0.09, 0.06),
        az_rms_m_s2=np.where(labels == "gravel", 0.063, 0.03),
        label_truth=truth if with_truth else None,
    )


def _png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")


def test_matplotlib_is_imported_only_by_plots():
    code = (
        "import sys, furrow.mapping, furrow.mapping.report, furrow.mapping.export; "
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported'; "
        "assert 'open3d' not in sys.modules, 'open3d imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_confusion_counts_rows_predicted_columns_target():
    pred = ["a", "a", "b", "b", "b", "", "c"]
    target = ["a", "b", "b", "b", "a", "a", "c"]
    counts = plots.confusion_counts(pred, target, ["a", "b", "c"])
    np.testing.assert_array_equal(counts, [[1, 1, 0], [1, 2, 0], [0, 0, 1]])


def test_confusion_matrix_figure_shows_counts_precision_recall_accuracy():
    counts = np.array([[8, 2], [0, 10]])  # rows predicted, columns target
    fig = plots.plot_confusion_matrix(counts, ["dirt", "gravel"])
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "8" in texts and "40.0%" in texts  # a cell: count and % of all
    assert "80.0%" in texts  # precision of "dirt": 8 / (8 + 2)
    assert "100.0%" in texts  # recall of "dirt": 8 / 8, precision of nothing else
    assert "83.3%" in texts  # recall of "gravel": 10 / 12
    assert "90.0%" in texts  # accuracy: 18 / 20
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()][-1] == "precision"
    with pytest.raises(DataError, match=r"expected \(2, 2\)"):
        plots.plot_confusion_matrix(np.zeros((3, 3)), ["a", "b"])


def test_map_top_view_colours_the_path_by_label():
    layers = make_layers()
    rng = np.random.default_rng(0)
    pts = GroundPoints(
        xyz_m=layers.position_xyz_m[rng.integers(0, 40, 500)] + rng.normal(0, 0.3, (500, 3)),
        rgb=rng.integers(0, 256, (500, 3)).astype(np.uint8),
    )
    fig = plots.plot_map_top_view(layers, pts, max_points=200)
    ax = fig.axes[0]
    per_class = ax.collections[1:]  # [0] is the ground points
    assert len(ax.collections[0].get_offsets()) == 200
    assert len(per_class) == 3  # one artist per class, in class order
    assert [len(c.get_segments()) for c in per_class] == [1, 2, 1]  # gravel twice
    colours = [tuple(np.round(c.get_colors()[0], 3)) for c in per_class]
    assert len(set(colours)) == 3
    # the gravel runs are keyframes 15-24 and 35-39, extended to the midpoints
    first, second = per_class[1].get_segments()
    xy = layers.position_xyz_m[:, :2]
    np.testing.assert_allclose(first[0], 0.5 * (xy[14] + xy[15]))
    np.testing.assert_allclose(first[-1], 0.5 * (xy[24] + xy[25]))
    np.testing.assert_allclose(second[-1], xy[39])
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == [*CLASSES, "start", "end"]


def test_layer_strips_mark_every_terrain_transition():
    layers = make_layers()
    fig = plots.plot_layer_strips(layers)
    axes = fig.axes
    assert [a.get_ylabel() for a in axes] == ["f_r (-)", "RMS a_z (m/s²)", "slip (%)", "label"]
    t = (layers.t_ns - layers.t_ns[0]) * 1e-9
    expected = [0.5 * (t[14] + t[15]), 0.5 * (t[24] + t[25]), 0.5 * (t[34] + t[35])]
    for ax in axes:
        (vlines,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        np.testing.assert_allclose([seg[0][0] for seg in vlines.get_segments()], expected)
    assert [tx.get_text() for tx in axes[0].texts] == ["T1", "T2", "T3"]
    # the slip strip is in percent with a +-2 sigma band
    slip_line = axes[2].get_lines()[0]
    np.testing.assert_allclose(slip_line.get_ydata(), 100 * layers.slip)
    band = axes[2].collections[0].get_paths()[0].vertices[:, 1]
    assert band.max() == pytest.approx((100 * layers.slip + 200 * 3e-4).max())


def test_slip_by_class_boxes_hold_each_class():
    layers = make_layers()
    fig = plots.plot_slip_by_class(layers.slip, layers.label, layers.class_names)
    ax = fig.axes[0]
    medians = [ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_color() == "C1"]
    want = [np.median(100 * layers.slip[layers.label == c]) for c in CLASSES]
    np.testing.assert_allclose(medians, want)
    assert ax.get_xticklabels()[1].get_text().startswith("gravel\nn=15\n")
    with pytest.raises(DataError, match="no labelled sample"):
        plots.plot_slip_by_class([np.nan], ["gravel"], CLASSES)


def test_trajectory_plot_errors_against_the_reference():
    t = np.arange(50, dtype=np.int64) * 100_000_000
    ref = np.column_stack([np.linspace(0, 10, 50), np.zeros(50), np.zeros(50)])
    fused = ref + [0.0, 0.1, 0.0]
    vo = ref * [1.05, 1, 1]
    fig = plots.plot_trajectories({"fused": (t, fused), "vo": (t, vo)}, reference=(t, ref))
    err_ax = fig.axes[1]
    fused_err, vo_err = (ln.get_ydata() for ln in err_ax.get_lines())
    np.testing.assert_allclose(fused_err, 0.1)
    np.testing.assert_allclose(vo_err, 0.05 * ref[:, 0])
    np.testing.assert_allclose(err_ax.get_lines()[1].get_xdata(), ref[:, 0])
    with pytest.raises(DataError, match="needs t_ns"):
        plots.plot_trajectories({"bad": (t, ref[:, :2])})


def test_quarter_vehicle_response_is_eq24():
    from furrow.estimation.quarter_vehicle import acceleration_gain

    vehicle = VehicleConfig()
    fig = plots.plot_quarter_vehicle_response(vehicle)
    f, gain = fig.axes[0].get_lines()[0].get_data()
    np.testing.assert_allclose(gain, acceleration_gain(2 * np.pi * f, vehicle))
    assert f[0] == pytest.approx(0.1) and f[-1] == pytest.approx(100.0)


def test_report_figures_make_the_standard_set():
    layers = make_layers()
    t = layers.t_ns
    figs = plots.report_figures(
        layers,
        trajectories={"fused": (t, layers.position_xyz_m)},
        reference=(t, layers.position_xyz_m),
        vehicle=VehicleConfig(),
        dpi=40,
    )
    assert len(figs) == 6
    assert any("Confusion matrix over keyframes" in k for k in figs)
    for png in figs.values():
        w, h = _png_size(png)
        assert w > 100 and h > 100
    # a patch table with predictions and truth gives the confusion matrix over patches
    patches = pd.DataFrame(
        {"predicted_label": ["gravel", "gravel", None], "label": ["gravel", "dirt_road", "gravel"]}
    )
    with_patches = plots.report_figures(layers, patches=patches, dpi=40)
    assert any("Confusion matrix over patches" in k for k in with_patches)
    # without a model: no label strip content, no slip-by-class, no confusion matrix
    bare = MapLayers(t_ns=t, position_xyz_m=layers.position_xyz_m, slip=layers.slip)
    assert len(plots.report_figures(bare, dpi=40)) == 2


def test_report_is_self_contained_and_escaped(tmp_path):
    png = plots.fig_to_png(plots.plot_quarter_vehicle_response(VehicleConfig()), dpi=30)
    table = pd.DataFrame({"class": ["<script>alert(1)</script>", "gravel"], "slip": [0.1, np.nan]})
    path = write_report(
        tmp_path / "report.html",
        title="run <A&B>",
        subtitle="input: /data/run.bag",
        summary={"ate": {"fused_m": 0.123456, "vo_m": float("nan")}, "n_patches": 12},
        figures={"Figure <1>": png},
        tables={"Patches": table},
        notes=["no GNSS & no origin"],
    )
    page = path.read_text()
    assert page.startswith("<!DOCTYPE html>")
    assert "<title>run &lt;A&amp;B&gt;</title>" in page
    assert "<script" not in page and "&lt;script&gt;" in page
    assert "no GNSS &amp; no origin" in page
    assert ">ate.fused_m<" in page and ">0.1235<" in page
    # nothing is loaded from elsewhere
    assert not re.search(r"""(src|href)\s*=\s*["'](?!data:)""", page)
    assert "<link" not in page and "@import" not in page and "url(" not in page
    # the embedded image decodes to the very PNG we passed
    (b64,) = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert base64.b64decode(b64) == png
    with pytest.raises(DataError, match="is not PNG bytes"):
        render_report(title="x", summary={}, figures={"bad": b"GIF89a"})


def test_report_cuts_long_tables():
    df = pd.DataFrame({"i": np.arange(1000)})
    page = render_report(title="t", summary={}, tables={"big": df}, max_table_rows=10)
    assert "First 10 of 1000 rows" in page
    table = page[page.index("<h3>big</h3>") :]
    assert table.count("<td>") == 10  # one column, 10 rows


def _texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def test_confusion_matrix_leaves_out_absent_classes_and_shows_no_nan():
    # "unploughed" never occurs; "gravel" is never predicted
    counts = plots.confusion_counts(
        ["dirt_road", "dirt_road", "dirt_road"], ["dirt_road", "gravel", "dirt_road"], CLASSES
    )
    kept, names = plots.present_classes(counts, CLASSES)
    assert names == ["dirt_road", "gravel"]
    np.testing.assert_array_equal(kept, [[2, 1], [0, 0]])
    texts = _texts(plots.plot_confusion_matrix(kept, names))
    assert not any("nan" in t.lower() for t in texts)
    assert "–" in texts  # the precision of the never-predicted class
    figs = plots.report_figures(
        make_layers(),
        patches=pd.DataFrame(
            {"predicted_label": ["dirt_road"] * 3, "label": ["dirt_road", "gravel", "dirt_road"]}
        ),
        dpi=30,
    )
    assert any(k.startswith("Confusion matrix over patches") for k in figs)


def test_trajectory_error_uses_the_ate_alignment():
    t = np.arange(60, dtype=np.int64) * 100_000_000
    s = np.linspace(0, 12, 60)
    ref = np.column_stack([s, np.sin(s / 3), np.zeros(60)])
    # a rigid offset (frame) plus a drift: the SE(3)-aligned error is the drift's residual
    yaw = np.deg2rad(20)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    est = (ref + np.column_stack([np.zeros(60), 0.01 * s, np.zeros(60)])) @ R.T + [5, -3, 0.4]
    fig = plots.plot_trajectories({"VO": (t, est)}, reference=(t, ref), align="se3")
    err = fig.axes[1].get_lines()[0].get_ydata()
    from furrow.io.trajectory import Trajectory
    from furrow.metrics.trajectory import ape

    q = np.tile([1.0, 0, 0, 0], (60, 1))
    ate = ape(Trajectory(t, est, q), Trajectory(t, ref, q), "se3", rotation=False)
    assert np.sqrt(np.mean(err**2)) == pytest.approx(ate.translation_m.rmse, rel=1e-9)
    assert err[0] < 0.1  # no 5 m frame offset left
    assert "ATE" in fig.axes[1].get_legend().get_texts()[0].get_text()


def test_report_figures_say_why_a_strip_is_left_out():
    layers = make_layers()
    no_fr = MapLayers(
        t_ns=layers.t_ns,
        position_xyz_m=layers.position_xyz_m,
        slip=layers.slip,
        f_r=np.full(len(layers.t_ns), np.nan),  # no motor currents
    )
    why: list[str] = []
    figs = plots.report_figures(no_fr, dpi=30, left_out=why)
    strips = [k for k in figs if k.startswith("Layers along time")]
    assert strips == ["Layers along time: slip (Fig. 16)"]
    assert any("motor currents" in w for w in why)
    assert any("no terrain model" in w for w in why)


def _metrics(**extra):
    m = {
        "key_figures": {
            "duration_s": 754.2,
            "distance_m": 321.04,
            "travel_reduction": 0.003815,
            "travel_reduction_std": 0.0005058,
            "ate_fused_m": 0.0123,
            "keyframes": 100,
        },
        "truth": {"nees_position_mean": 142.0, "nees_position_dof": 3, "slip_within_2sigma": 0.93},
        "sensors": {"used": ["stereo camera", "IMU"], "missing": ["motor currents"]},
    }
    m["key_figures"].update(extra)
    return m


def test_overview_in_units_with_sigmas_and_fallbacks():
    rows = {a: (b, c) for a, b, c in overview_rows(_metrics())}
    assert rows["Travel reduction"][0] == "0.38 % ± 0.05 %"
    assert rows["Slip scale calibrated"][0] == "no"
    assert rows["Duration"][0] == "12.6 min (754 s)"
    assert rows["Distance travelled"][0] == "321.0 m"
    assert rows["ATE, fused"][0] == "0.012 m"
    assert rows["Sensors missing"][0] == "motor currents"
    assert (
        rows["Position NEES"][0] == "142 (3 expected)"
        and "degrees of freedom" in rows["Position NEES"][1]
    )
    assert rows["Slip within ±2σ"][0] == "93.0 % (95 % expected)"
    # the calibrated run's keys
    m = _metrics(travel_reduction_std_stat=0.0003, travel_reduction_std_sys=0.0004)
    m.update(calibrated=True, calibration_sha256="abcdef0123456789")
    rows = {a: (b, c) for a, b, c in overview_rows(m)}
    assert rows["Slip scale calibrated"] == (
        "yes",
        "rolling radius r0 from the calibration abcdef012345",
    )
    assert "statistical 0.03 %, calibration 0.04 %" in rows["Travel reduction"][1]
    # NaN figures are left out, never printed
    rows = {a: b for a, b, _ in overview_rows(_metrics(ate_fused_m=float("nan")))}
    assert "ATE, fused" not in rows


def test_report_page_overview_named_rows_and_no_nan():
    df = pd.DataFrame(
        {"mean": [0.1, np.nan], "label": [None, "x"], "fr": [np.nan, np.nan]},
        index=pd.Index(["gravel", "dirt"], name="terrain"),
    )
    page = render_report(
        title="t",
        summary={"x": float("nan")},
        overview=overview_rows(_metrics()),
        tables={"by terrain": df},
        left_out=["No f_r strip: no motor currents."],
    )
    assert page.index("The run at a glance") < page.index("All figures")
    assert ">terrain<" in page and ">gravel<" in page
    assert ">None<" not in page and ">fr<" not in page  # empty cell "–", empty column left out
    assert "No f_r strip" in page
    assert not re.search(r"\bnan\b", page, re.IGNORECASE)


def test_run_report_tables_in_percent_with_named_rows():
    from furrow.jobs.run import _report_tables

    patches = pd.DataFrame(
        {
            "patch_id": [0, 1],
            "label": ["gravel", None],
            "slip_mean": [0.004, 0.005],
            "travel_reduction": [0.0041, np.nan],
            "travel_reduction_std": [0.0005, np.nan],
            "fr": [np.nan, np.nan],
        }
    )
    by = {"gravel": {"mean": 0.004, "std": 0.001, "true_mean": 0.0042, "patches": 1}}
    tables = _report_tables(patches, {"slip_by_true_terrain": by})
    p = tables["Patches (one row per patch of travel)"]
    assert list(p.columns[:5]) == [
        "patch",
        "true terrain",
        "mean slip (%)",
        "travel reduction (%)",
        "travel reduction 1σ (%)",
    ]
    assert p["travel reduction (%)"].iloc[0] == pytest.approx(0.41)
    t = tables["Slip by terrain (ground truth), one row per terrain class"]
    assert t.iloc[0]["terrain (ground truth)"] == "gravel"
    assert t.iloc[0]["true slip, mean (%)"] == pytest.approx(0.42)
    page = render_report(title="t", summary={}, tables=tables)
    assert not re.search(r"\bnan\b|>None<", page, re.IGNORECASE)
    assert "f_r" not in page  # a column with no value is left out


def test_overview_of_a_run_without_wheel_data_has_no_slip_rows():
    m = _metrics()
    for k in ("travel_reduction", "travel_reduction_std"):
        del m["key_figures"][k]
    m["sensors"] = {"used": ["stereo camera"], "missing": ["wheel encoders", "IMU"]}
    rows = {a: b for a, b, _ in overview_rows(m)}
    assert "Slip scale calibrated" not in rows and "Travel reduction" not in rows
    assert rows["ATE, fused"] == "0.012 m"
