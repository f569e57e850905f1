"""Figures of a run (matplotlib, Agg, PNG): the only furrow module that imports matplotlib.

Every ``plot_*`` function builds and returns a :class:`matplotlib.figure.Figure` without pyplot
(no global state, no GUI backend); :func:`fig_to_png` renders one with the Agg canvas and
:func:`report_figures` makes the report's standard set as PNG bytes.

Classes keep one colour (tab10 by class index) and one line style across figures, so the path
and the strips still read in greyscale like the paper's Figs. 15-16.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from furrow.config import VehicleConfig
from furrow.errors import DataError
from furrow.farrange.fusion import FarRangeMap
from furrow.io.atomic import atomic_write_bytes
from furrow.mapping.layers import GroundPoints, MapLayers, label_runs, run_vertices
from furrow.metrics.trajectory import umeyama

__all__ = [
    "Track",
    "class_style",
    "confusion_counts",
    "fig_to_png",
    "plot_confusion_matrix",
    "plot_far_range_map",
    "plot_layer_strips",
    "plot_map_top_view",
    "plot_quarter_vehicle_response",
    "plot_slip_by_class",
    "plot_trajectories",
    "present_classes",
    "report_figures",
    "save_png",
]

Track = tuple[np.ndarray, np.ndarray]
"""A trajectory for plotting: (t_ns (M,) int64, position_xyz_m (M, 3)) in the world frame."""

_LINESTYLES = ("-", "--", ":", "-.")
_UNLABELLED_COLOUR = (0.55, 0.55, 0.55)


def class_style(index: int) -> dict[str, object]:
    """Colour and line style of class ``index`` (-1 = unlabelled: thin grey)."""
    if index < 0:
        return {"color": _UNLABELLED_COLOUR, "linestyle": "-", "linewidth": 1.0}
    from matplotlib import colormaps

    return {
        "color": colormaps["tab10"](index % 10),
        "linestyle": _LINESTYLES[index % len(_LINESTYLES)],
        "linewidth": 2.5,
    }


def fig_to_png(fig: Figure, dpi: int = 110) -> bytes:
    """Render ``fig`` to PNG bytes with the Agg canvas."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def save_png(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as a PNG file atomically; return the path."""
    return atomic_write_bytes(path, fig_to_png(fig, dpi))


def _t_s(layers: MapLayers) -> np.ndarray:
    return (layers.t_ns - layers.t_ns[0]).astype(np.float64) * 1e-9


def plot_map_top_view(
    layers: MapLayers,
    points: GroundPoints | None = None,
    *,
    max_points: int = 150_000,
    title: str = "Terrain map with the classified path",
    windows_xy_m: np.ndarray | None = None,
) -> Figure:
    """Top view of the terrain map: ground points faint in their own colour underneath, the
    path on top coloured (and dashed) by label, legend by class (the paper's Fig. 15b), and
    the time windows (``patches.mode``: where the vehicle stood or turned on the spot) as
    points at ``windows_xy_m`` (W, 2).

    At most ``max_points`` ground points are drawn (an even random subset, seed 0).
    """
    fig = Figure(figsize=(8.0, 6.5))
    ax = fig.add_subplot()
    if points is not None and len(points):
        idx = np.arange(len(points))
        if idx.size > max_points:
            idx = np.sort(np.random.default_rng(0).choice(idx.size, max_points, replace=False))
        ax.scatter(
            points.xyz_m[idx, 0],
            points.xyz_m[idx, 1],
            c=points.rgb_float()[idx],
            s=1.0,
            alpha=0.35,
            linewidths=0,
            rasterized=True,
        )
    xyz = layers.position_xyz_m
    codes = layers.label_index
    handles: list[Line2D] = []
    runs = label_runs(codes)
    for code in sorted({int(codes[a]) for a, _ in runs}):  # one artist per class
        style = class_style(code)
        polylines = [run_vertices(xyz, a, b)[:, :2] for a, b in runs if codes[a] == code]
        lines = [v for v in polylines if len(v) >= 2]
        if lines:
            ax.add_collection(LineCollection(lines, **_lc_style(style), zorder=3))
        for v in polylines:
            if len(v) < 2:
                ax.plot(v[:, 0], v[:, 1], "o", color=style["color"], zorder=3)
        name = layers.class_names[code] if code >= 0 else "unlabelled"
        handles.append(Line2D([], [], label=name, **style))
    ax.plot(*xyz[0, :2], marker="o", color="k", ms=6, zorder=4, label="start", ls="none")
    ax.plot(*xyz[-1, :2], marker="s", color="k", ms=6, zorder=4, label="end", ls="none")
    if windows_xy_m is not None and len(windows_xy_m):
        w = np.asarray(windows_xy_m, np.float64)
        ax.plot(w[:, 0], w[:, 1], "x", color="k", ms=7, zorder=5, label="time windows", ls="none")
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ends = ("start", "end", "time windows")
    legend = handles + [h for h in ax.get_lines() if h.get_label() in ends]
    ax.legend(handles=legend, loc="best", fontsize=8)
    return fig


def _lc_style(style: Mapping[str, object]) -> dict[str, object]:
    return {
        "colors": [style["color"]],
        "linestyles": style["linestyle"],
        "linewidths": style["linewidth"],
    }


def plot_layer_strips(layers: MapLayers) -> Figure:
    """Stacked strips along time: f_r, RMS a_z, slip with its +-2 sigma band and the label,
    with terrain transitions T1, T2, ... marked across all strips (the paper's Fig. 16).
    Strips whose layer is absent or has no finite value are left out.

    Raises:
        DataError: the layers have neither f_r, a_z RMS, slip nor labels.
    """
    t = _t_s(layers)
    rows = [name for name in ("f_r", "az_rms_m_s2", "slip") if _has_values(getattr(layers, name))]
    if layers.label is not None:
        rows.append("label")
    if not rows:
        raise DataError("layer strips: the map layers hold no f_r, a_z RMS, slip or label")
    fig = Figure(figsize=(9.0, 1.9 * len(rows) + 0.6))
    axes = fig.subplots(len(rows), 1, sharex=True, squeeze=False)[:, 0]
    codes = layers.label_index
    runs = label_runs(codes)
    transitions = [0.5 * (t[a - 1] + t[a]) for a, _ in runs[1:]]
    for ax, row in zip(axes, rows, strict=True):
        if row == "f_r":
            ax.plot(t, layers.f_r, color="k", lw=1.0)
            ax.set_ylabel("f_r (-)")
        elif row == "az_rms_m_s2":
            ax.plot(t, layers.az_rms_m_s2, color="k", lw=1.0)
            ax.set_ylabel("RMS a_z (m/s²)")
        elif row == "slip":
            s = 100.0 * layers.slip
            ax.plot(t, s, color="k", lw=1.0, label="slip")
            if layers.slip_std is not None:
                band = 200.0 * layers.slip_std
                ax.fill_between(t, s - band, s + band, color="0.6", alpha=0.4, lw=0, label="±2σ")
                ax.legend(loc="upper right", fontsize=8)
            ax.set_ylabel("slip (%)")
        else:
            ticks = list(range(len(layers.class_names)))
            lo, hi = -1.5, max(len(ticks) - 0.5, 0.5)
            for code in sorted({int(codes[a]) for a, _ in runs}):  # one artist per class
                spans = [_run_span(t, a, b) for a, b in runs if codes[a] == code]
                rects = [[(t0, lo), (t1, lo), (t1, hi), (t0, hi)] for t0, t1 in spans]
                colour = class_style(code)["color"]
                ax.add_collection(PolyCollection(rects, facecolors=[colour], alpha=0.35, lw=0))
            ax.step(t, codes, where="mid", color="k", lw=1.0)
            ax.set_yticks([-1, *ticks], ["unlabelled", *layers.class_names], fontsize=8)
            ax.set_ylim(lo, hi)
            ax.set_ylabel("label")
        ax.grid(True, alpha=0.3)
        if transitions:
            ax.vlines(
                transitions,
                0,
                1,
                transform=ax.get_xaxis_transform(),
                colors="tab:red",
                linestyles="--",
                lw=0.8,
            )
    for i, x in enumerate(transitions[:20]):
        axes[0].annotate(
            f"T{i + 1}",
            (x, 1.0),
            xycoords=("data", "axes fraction"),
            ha="center",
            va="bottom",
            fontsize=8,
            color="tab:red",
        )
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Multi-modal layers along the path")
    fig.tight_layout()
    return fig


def _has_values(layer: np.ndarray | None) -> bool:
    return layer is not None and bool(np.isfinite(np.asarray(layer, dtype=np.float64)).any())


def _run_span(t: np.ndarray, a: int, b: int) -> tuple[float, float]:
    """Time span of the keyframe run [a, b): from and to the midpoints with its neighbours."""
    t0 = 0.5 * (t[a - 1] + t[a]) if a > 0 else t[a]
    t1 = 0.5 * (t[b - 1] + t[b]) if b < len(t) else t[b - 1]
    return float(t0), float(t1)


def plot_slip_by_class(
    slip: np.ndarray, labels: Sequence[str] | np.ndarray, class_names: Sequence[str]
) -> Figure:
    """Box plot of slip (%) per terrain class, with n and mean +- std under each box.

    Args:
        slip: (K,) slip fraction per keyframe or patch (NaN ignored).
        labels: (K,) class name per sample ("" = unlabelled, left out).
        class_names: the order of the boxes.

    Raises:
        DataError: no labelled sample with a finite slip.
    """
    slip = np.asarray(slip, dtype=np.float64)
    labels = np.asarray(labels, dtype=object)
    data, names = [], []
    for c in class_names:
        v = slip[(labels == c) & np.isfinite(slip)] * 100.0
        if v.size:
            data.append(v)
            names.append(f"{c}\nn={v.size}\n{v.mean():.2f}±{v.std():.2f} %")
    if not data:
        raise DataError("slip by class: no labelled sample with a finite slip")
    fig = Figure(figsize=(1.8 * len(data) + 2.0, 4.5))
    ax = fig.add_subplot()
    ax.boxplot(data, showmeans=True)
    ax.set_xticks(np.arange(1, len(data) + 1), names, fontsize=8)
    ax.set_ylabel("slip (%)")
    ax.set_title("Slip by terrain class")
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def confusion_counts(
    predicted: Sequence[str] | np.ndarray,
    target: Sequence[str] | np.ndarray,
    class_names: Sequence[str],
) -> np.ndarray:
    """(C, C) int64 counts: row i = predicted class i, column j = target class j. Samples
    whose predicted or target label is not in ``class_names`` (e.g. unlabelled) are left out."""
    lookup = {c: i for i, c in enumerate(class_names)}
    p = np.array([lookup.get(str(v), -1) for v in predicted], dtype=np.int64)
    t = np.array([lookup.get(str(v), -1) for v in target], dtype=np.int64)
    ok = (p >= 0) & (t >= 0)
    n = len(class_names)
    return np.bincount(p[ok] * n + t[ok], minlength=n * n).reshape(n, n)


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}%"


def present_classes(counts: np.ndarray, class_names: Sequence[str]) -> tuple[np.ndarray, list]:
    """The confusion counts and class names cut to the classes that occur, as a target or
    as a prediction (a model's class absent from a run would be an empty row and column)."""
    counts = np.asarray(counts, dtype=np.int64)
    keep = np.flatnonzero((counts.sum(axis=0) + counts.sum(axis=1)) > 0)
    return counts[np.ix_(keep, keep)], [class_names[i] for i in keep]


def plot_confusion_matrix(counts: np.ndarray, class_names: Sequence[str]) -> Figure:
    """Confusion matrix in the paper's layout: rows predicted, columns target; each cell the
    count and its % of all samples; the last column the precision (% correct / % wrong) of each
    predicted class, the last row the recall of each target class, the corner the overall
    accuracy; a ratio with nothing to count (a class never predicted or not in the targets)
    shows "–". :func:`present_classes` leaves out the classes that do not occur at all.

    Raises:
        DataError: ``counts`` is not (C, C) for the C class names.
    """
    counts = np.asarray(counts, dtype=np.int64)
    n = len(class_names)
    if counts.shape != (n, n):
        raise DataError(f"confusion matrix: counts has shape {counts.shape}, expected ({n}, {n})")
    total = max(int(counts.sum()), 1)
    fig = Figure(figsize=(1.45 * (n + 1) + 1.5, 1.2 * (n + 1) + 1.3))
    ax = fig.add_subplot()
    green, red, grey = (0.74, 0.90, 0.74), (0.98, 0.80, 0.78), (0.86, 0.86, 0.86)

    def cell(i: int, j: int, colour: tuple[float, ...], top: str, bottom: str, bottom_c: str):
        ax.add_patch(Rectangle((j, i), 1, 1, facecolor=colour, edgecolor="white", lw=2))
        ax.text(j + 0.5, i + 0.4, top, ha="center", va="center", fontsize=10, weight="bold")
        ax.text(j + 0.5, i + 0.68, bottom, ha="center", va="center", fontsize=8, color=bottom_c)

    for i in range(n):
        for j in range(n):
            c = int(counts[i, j])
            colour = green if i == j else (red if c else (0.97, 0.97, 0.97))
            cell(i, j, colour, str(c), f"{100.0 * c / total:.1f}%", "0.2")
    for i in range(n):  # precision of predicted class i ("–": never predicted)
        row = int(counts[i].sum())
        p = 100.0 * counts[i, i] / row if row else None
        cell(i, n, grey, _pct(p), _pct(None if p is None else 100.0 - p), "darkred")
    for j in range(n):  # recall of target class j ("–": not in the targets)
        col = int(counts[:, j].sum())
        r = 100.0 * counts[j, j] / col if col else None
        cell(n, j, grey, _pct(r), _pct(None if r is None else 100.0 - r), "darkred")
    acc = 100.0 * np.trace(counts) / total
    cell(n, n, (0.75, 0.82, 0.95), f"{acc:.1f}%", f"{100.0 - acc:.1f}%", "darkred")
    ax.set_xlim(0, n + 1)
    ax.set_ylim(n + 1, 0)
    ax.set_xticks(np.arange(n + 1) + 0.5, [*class_names, "precision"], rotation=30, ha="right")
    ax.set_yticks(np.arange(n + 1) + 0.5, [*class_names, "recall"])
    ax.set_xlabel("target class")
    ax.set_ylabel("predicted class")
    ax.set_title(f"Confusion matrix (n = {int(counts.sum())})")
    ax.tick_params(length=0)
    for spine in ax.spines.values():
        spine.set_visible(False)
    fig.tight_layout()
    return fig


def _distance(xyz: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])


def plot_trajectories(
    trajectories: Mapping[str, Track],
    reference: Track | None = None,
    align: Literal["none", "se3"] = "none",
) -> Figure:
    """Top view of named trajectories (e.g. VO, wheel, fused), the reference dashed; with a
    reference, a second panel of position error vs distance along the reference (the
    reference interpolated at each trajectory's times). ``align="se3"`` first moves each
    trajectory by its own least-squares rigid fit to the reference (Umeyama on the positions,
    no scale: the alignment of the ATE figures, so the RMS of each error curve is that
    trajectory's ATE, shown in the legend); ``"none"`` plots them as given, in their common
    world frame.

    Raises:
        DataError: no trajectory, or a trajectory with a bad shape.
    """
    if not trajectories:
        raise DataError("trajectory plot: no trajectory given")
    fig = Figure(figsize=(13.0 if reference is not None else 7.5, 6.0))
    axes = fig.subplots(1, 2 if reference is not None else 1, squeeze=False)[0]
    ax = axes[0]
    tracks = {k: _track(k, v) for k, v in trajectories.items()}
    ref = _track("reference", reference) if reference is not None else None
    errors: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if ref is not None:
        t_ref = ref[0].astype(np.float64)
        d_ref = _distance(ref[1])
        for name, (t, xyz) in list(tracks.items()):
            tf = t.astype(np.float64)
            inside = (tf >= t_ref[0]) & (tf <= t_ref[-1])
            if inside.sum() < (3 if align == "se3" else 1):
                continue
            r = np.column_stack([np.interp(tf[inside], t_ref, ref[1][:, j]) for j in range(3)])
            if align == "se3":
                R, tr, _ = umeyama(xyz[inside], r)
                xyz = xyz @ R.T + tr
                tracks[name] = (t, xyz)
            err = np.linalg.norm(xyz[inside] - r, axis=1)
            errors[name] = (np.interp(tf[inside], t_ref, d_ref), err)
        ax.plot(ref[1][:, 0], ref[1][:, 1], "k--", lw=1.5, label="reference")
    for name, (_, xyz) in tracks.items():
        ax.plot(xyz[:, 0], xyz[:, 1], lw=1.3, label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    aligned = align == "se3" and ref is not None
    ax.set_title("Trajectories (top view)" + (", SE(3)-aligned" if aligned else ""))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if ref is not None:
        ax2 = axes[1]
        for name, (d, err) in errors.items():
            rms = float(np.sqrt(np.mean(err**2)))
            label = f"{name} (ATE {rms:.3f} m)" if align == "se3" else name
            ax2.plot(d, err, lw=1.3, label=label)
        ax2.set_xlabel("distance along the reference (m)")
        ax2.set_ylabel("position error (m)")
        ax2.set_title(
            "Error vs distance travelled" + (" (each SE(3)-aligned)" if align == "se3" else "")
        )
        ax2.grid(True, alpha=0.3)
        if errors:
            ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _track(name: str, track: Track) -> Track:
    t, xyz = np.asarray(track[0]), np.asarray(track[1], dtype=np.float64)
    if t.ndim != 1 or xyz.shape != (t.size, 3) or t.size == 0:
        raise DataError(
            f"trajectory {name!r}: needs t_ns (M,) and position_xyz_m (M, 3), got "
            f"{t.shape} and {xyz.shape}"
        )
    return t.astype(np.int64), xyz


def plot_quarter_vehicle_response(
    vehicle: VehicleConfig, *, speed_m_s: float = 0.5, f_hz: tuple[float, float] = (0.1, 100.0)
) -> Figure:
    """|H_a(f)| = |z_b''| / |z_d| of the quarter-vehicle model (paper Eq. 24, Fig. 11) over
    excitation frequency, with the undamped natural frequency marked and the terrain wavelength
    lambda = V / f at ``speed_m_s`` on the top axis (Eq. 25)."""
    from furrow.estimation.quarter_vehicle import acceleration_gain

    f = np.logspace(np.log10(f_hz[0]), np.log10(f_hz[1]), 400)
    gain = acceleration_gain(2.0 * np.pi * f, vehicle)
    f_n = np.sqrt(vehicle.qv_stiffness_n_m / vehicle.qv_sprung_mass_kg) / (2.0 * np.pi)
    fig = Figure(figsize=(7.5, 4.5))
    ax = fig.add_subplot()
    ax.loglog(f, gain, color="k", lw=1.5)
    ax.axvline(f_n, color="tab:red", ls="--", lw=1.0, label=f"f_n = {f_n:.2f} Hz")
    ax.set_xlabel("excitation frequency f (Hz)")
    ax.set_ylabel("|H_a| (1/s²)")
    ax.set_title(
        f"Quarter-vehicle acceleration gain (k_w={vehicle.qv_stiffness_n_m:g} N/m, "
        f"c_w={vehicle.qv_damping_n_s_m:g} Ns/m, m_b={vehicle.qv_sprung_mass_kg:g} kg)",
        fontsize=9,
    )
    v = float(speed_m_s)

    def reciprocal(x: np.ndarray) -> np.ndarray:  # f <-> lambda = V / f, both ways
        x = np.asarray(x, dtype=np.float64)
        with np.errstate(divide="ignore"):
            return np.where(x > 0, v / np.where(x > 0, x, 1.0), np.inf)

    top = ax.secondary_xaxis("top", functions=(reciprocal, reciprocal))
    top.set_xlabel(f"wavelength λ at V = {v:g} m/s (m)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def report_figures(
    layers: MapLayers,
    *,
    points: GroundPoints | None = None,
    patches: pd.DataFrame | None = None,
    trajectories: Mapping[str, Track] | None = None,
    reference: Track | None = None,
    vehicle: VehicleConfig | None = None,
    dpi: int = 110,
    align: Literal["none", "se3"] = "se3",
    left_out: list[str] | None = None,
    far_range: FarRangeMap | None = None,
) -> dict[str, bytes]:
    """The report's standard figures as {caption: PNG bytes}, each only when its data exists:
    map top view, layer strips, slip by class, confusion matrix (the patch table's
    ``predicted_label`` vs its true ``label``, as furrow.classify names them; else the layers'
    ``label`` vs ``label_truth``; classes that occur in neither are left out), trajectories
    (``align`` as in :func:`plot_trajectories`), quarter-vehicle response; with ``far_range``
    the far-range class map with the path on top, second. For each figure or
    strip left out for want of data, one line saying why is appended to ``left_out``."""
    why = left_out if left_out is not None else []
    out: dict[str, bytes] = {}
    windows = None
    if patches is not None and {"patch_kind", "centre_x_m", "centre_y_m"} <= set(patches.columns):
        win = patches[patches["patch_kind"] == "time"]
        windows = win[["centre_x_m", "centre_y_m"]].to_numpy(np.float64) if len(win) else None
    out["Terrain map: top view with the path coloured by label (Fig. 15b)"] = fig_to_png(
        plot_map_top_view(layers, points, windows_xy_m=windows), dpi
    )
    if far_range is not None and far_range.classified:
        caption = (
            f"Far-range terrain map: class per {far_range.cell_m:g} m cell from its appearance "
            "(faded where the fused posterior is uncertain), the path and its strip on top"
        )
        out[caption] = fig_to_png(plot_far_range_map(far_range, layers.position_xyz_m[:, :2]), dpi)
    else:
        why.append(
            "No far-range class map: the run has no stereo, map.far_range is off, or no tile "
            "could be labelled (see the notes)."
        )
    strips = {"f_r": "f_r", "az_rms_m_s2": "RMS a_z", "slip": "slip"}
    shown = [shown_as for key, shown_as in strips.items() if _has_values(getattr(layers, key))]
    if layers.label is not None:
        shown.append("label")
    if shown:
        out[f"Layers along time: {', '.join(shown)} (Fig. 16)"] = fig_to_png(
            plot_layer_strips(layers), dpi
        )
    if not _has_values(layers.f_r):
        why.append(
            "No motion-resistance (f_r) strip: the run has no motor currents (or no wheel "
            "encoders and IMU) to compute it from."
        )
    if not _has_values(layers.az_rms_m_s2):
        why.append("No RMS a_z strip: the run has no IMU vertical acceleration per patch.")
    if layers.slip is not None and layers.label is not None:
        labelled = np.isin(layers.label, list(layers.class_names)) & np.isfinite(layers.slip)
        if labelled.any():
            out["Slip by terrain class"] = fig_to_png(
                plot_slip_by_class(layers.slip, layers.label, layers.class_names), dpi
            )
    pred = truth = None
    if patches is not None and {"predicted_label", "label"} <= set(patches.columns):
        pred = patches["predicted_label"].to_numpy(object)
        truth = patches["label"].to_numpy(object)
        what = "patches"
    elif layers.label is not None and layers.label_truth is not None:
        pred, truth, what = layers.label, layers.label_truth, "keyframes"
    if pred is not None:
        counts, names = present_classes(
            confusion_counts(pred, truth, layers.class_names), layers.class_names
        )
        if counts.sum():
            out[f"Confusion matrix over {what} (rows predicted, columns target)"] = fig_to_png(
                plot_confusion_matrix(counts, names), dpi
            )
        else:
            why.append("No confusion matrix: no patch has both a true and a predicted label.")
    elif layers.label is None:
        why.append("No confusion matrix: no terrain model was given, so nothing was classified.")
    else:
        why.append("No confusion matrix: the run has no ground-truth terrain labels.")
    if trajectories:
        aligned = align == "se3" and reference is not None
        names = " vs ".join(trajectories)
        caption = f"Trajectories: {names}, in the run's world frame"
        if aligned:
            caption = (
                f"Trajectories: {names} against the reference; each SE(3)-aligned "
                "to it (Umeyama, no scale) as for its ATE, so the RMS of each error curve is "
                "the ATE in the legend"
            )
        out[caption] = fig_to_png(plot_trajectories(trajectories, reference, align), dpi)
        if reference is None:
            why.append("No error-vs-distance plot: the run has no reference trajectory.")
    if vehicle is not None:
        out["Quarter-vehicle frequency response |H_a| (Eq. 24, Fig. 11)"] = fig_to_png(
            plot_quarter_vehicle_response(vehicle), dpi
        )
    return out


def plot_far_range_map(
    fmap: FarRangeMap,
    path_xy_m: np.ndarray | None = None,
    *,
    title: str = "Far-range terrain map",
) -> Figure:
    """Top view of a far-range map's class grid (colour by class, faded by confidence;
    unseen cells white) in the world frame (m), the path strip outlined and the path on top
    (black), a legend by class."""
    from matplotlib.patches import Patch

    nx, ny = fmap.shape
    rgba = np.ones((ny, nx, 4))
    lab = fmap.label.T  # (ny, nx): rows are y
    conf = np.nan_to_num(fmap.confidence.T, nan=0.0)
    for k in range(len(fmap.class_names)):
        m = lab == k
        rgba[m, :3] = class_style(k)["color"][:3]
        rgba[m, 3] = 0.35 + 0.65 * conf[m]
    c = fmap.cell_m
    x0, y0 = fmap.origin_xy_m - c / 2
    extent = (x0, x0 + nx * c, y0, y0 + ny * c)
    fig = Figure(figsize=(8, 6))
    ax = fig.add_subplot()
    ax.imshow(rgba, origin="lower", extent=extent, interpolation="nearest")
    if fmap.on_path.any():
        X = fmap.origin_xy_m[0] + c * np.arange(nx)
        Y = fmap.origin_xy_m[1] + c * np.arange(ny)
        ax.contour(X, Y, fmap.on_path.T.astype(float), levels=[0.5], colors="k", linewidths=0.6)
    if path_xy_m is not None and len(path_xy_m):
        p = np.asarray(path_xy_m, float)
        ax.plot(p[:, 0], p[:, 1], "k-", lw=1.5, label="path")
    handles = [
        Patch(color=class_style(k)["color"], label=n) for k, n in enumerate(fmap.class_names)
    ]
    ax.legend(handles=handles, loc="best", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(title)
    return fig
