"""report.html: one self-contained page per run, readable offline.

Images are embedded as base64 ``data:`` URIs, the CSS is inline, and the page loads nothing
from anywhere (no scripts, fonts or links). All text is HTML-escaped; tables come from pandas
with escaping on.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from furrow.errors import DataError
from furrow.io.atomic import atomic_write_text

__all__ = ["flatten_summary", "overview_rows", "render_report", "write_report"]

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
       color: #1d2327; background: #f6f7f7; }
header { background: #2c3e2d; color: #fff; padding: 1.2em 2em; }
header h1 { margin: 0; font-size: 1.5em; }
header p { margin: 0.3em 0 0; opacity: 0.85; }
main { max-width: 1200px; margin: 0 auto; padding: 1em 2em 3em; }
section { background: #fff; border-radius: 6px; padding: 1em 1.5em; margin: 1.2em 0;
          box-shadow: 0 1px 3px rgba(0,0,0,0.08); }
h2 { font-size: 1.2em; border-bottom: 1px solid #ddd; padding-bottom: 0.3em; }
figure { margin: 1.2em 0; text-align: center; }
figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.9em; color: #50575e; margin-top: 0.4em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }
th, td { border: 1px solid #dcdcde; padding: 0.25em 0.6em; text-align: right; }
th { background: #f0f0f1; }
td.key, th.key { text-align: left; }
.scroll { overflow-x: auto; }
.note { font-size: 0.85em; color: #50575e; }
ul.notes li { margin: 0.2em 0; }
table.overview td, table.overview th { text-align: left; vertical-align: top; }
table.overview td.value { white-space: nowrap; font-weight: 600; }
table.overview td.means { color: #50575e; }
"""

NEES_SENTENCE = (
    "NEES (normalised estimation error squared) is the squared position error weighted by the "
    "inverse of the estimated covariance, averaged over the keyframes; a consistent estimate "
    "gives the number of degrees of freedom (3 for a position), larger means the sigmas are "
    "too small (overconfident), smaller that they are too large."
)
NEES_BLOCKS = (
    ("position", "Position NEES", NEES_SENTENCE),
    (
        "position_h",
        "Horizontal position NEES",
        "the same for east and north alone (2 degrees of freedom): the map's plane, where the "
        "GNSS error and the VO's drift show first",
    ),
    (
        "roll_pitch",
        "Roll-pitch NEES",
        "the same for roll and pitch (2 degrees of freedom), which gravity observes whatever "
        "anchors the path: too large means the IMU attitude's sigma is too small",
    ),
)
"""metrics.json truth blocks shown in the overview: key, row name, what it means."""
COVERAGE_SENTENCE = (
    "2-sigma coverage is the share of keyframes whose true slip lies within ±2σ of the "
    "estimate; consistent Gaussian sigmas give 95 %, less means overconfident sigmas."
)


def flatten_summary(summary: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings flattened to dotted keys: ``{"ate": {"fused_m": 1}}`` gives
    ``{"ate.fused_m": 1}``."""
    out: dict[str, Any] = {}
    for k, v in summary.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_summary(v, key + "."))
        else:
            out[key] = v
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–" if math.isnan(v) else str(v)
        return f"{v:.4g}"
    if isinstance(v, list | tuple | np.ndarray):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _pct(v: float, digits: int = 2) -> str:
    return f"{100.0 * v:.{digits}f} %"


def overview_rows(metrics: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """The report's first screen from a run's metrics.json: (figure, value with its unit,
    what it means) for what the run is (duration, distance, sensors used and missing, whether
    the slip scale is calibrated) and its key figures in %, m and deg with their sigmas. A
    figure the metrics do not hold is left out; nothing is shown as NaN.

    Reads ``key_figures.travel_reduction`` with ``_std``, ``_std_stat``, ``_std_sys`` (fractions)
    and ``calibrated`` / ``calibration_sha256`` when present (without them the slip scale is
    reported as not calibrated), ``key_figures.duration_s``, ``distance_m``, ``ate_*_m``,
    ``slip_rmse``, ``accuracy``, ``sensors.used`` / ``sensors.missing`` and
    ``truth.nees_position_mean`` / ``truth.slip_within_2sigma``.
    """
    key = metrics.get("key_figures", {}) or {}
    truth = metrics.get("truth", {}) or {}
    rows: list[tuple[str, str, str]] = []
    dur = _num(key.get("duration_s"))
    if dur is not None:
        shown = f"{dur / 60:.1f} min ({dur:.0f} s)" if dur >= 120 else f"{dur:.1f} s"
        rows.append(("Duration", shown, "from the first to the last sample of the log"))
    dist = _num(key.get("distance_m"))
    if dist is not None:
        rows.append(("Distance travelled", f"{dist:.1f} m", "along the fused trajectory"))
    sensors = metrics.get("sensors") or {}
    if sensors:
        rows.append(
            ("Sensors used", ", ".join(sensors.get("used", [])) or "none", "streams in the log")
        )
        rows.append(
            (
                "Sensors missing",
                ", ".join(sensors.get("missing", [])) or "none",
                "what the run cannot give without them is listed under Notes and Figures",
            )
        )
    calibrated = bool(metrics.get("calibrated", key.get("calibrated", False)))
    sha = metrics.get("calibration_sha256", key.get("calibration_sha256"))
    used = set(sensors.get("used", [])) if sensors else None
    wheels = used is None or bool(used & {"wheel encoders", "controller odometry"})
    if wheels or "travel_reduction" in key:
        # without wheel data there is no slip, hence no slip scale to calibrate
        rows.append(
            (
                "Slip scale calibrated",
                "yes" if calibrated else "no",
                f"rolling radius r0 from the calibration {str(sha)[:12]}"
                if calibrated and sha
                else "rolling radius r0 from a calibration (furrow calibrate)"
                if calibrated
                else "r0 = the undeformed wheel radius with a wide prior (no `furrow calibrate`); "
                "the travel reduction's sigma includes that",
            )
        )
    tr = _num(key.get("travel_reduction"))
    if tr is not None:
        std = _num(key.get("travel_reduction_std"))
        shown = _pct(tr) + (f" ± {100.0 * std:.2f} %" if std is not None else "")
        parts = [
            f"{name} {100.0 * v:.2f} %"
            for name, v in (
                ("statistical", _num(key.get("travel_reduction_std_stat"))),
                ("calibration", _num(key.get("travel_reduction_std_sys"))),
            )
            if v is not None
        ]
        means = "ASABE S296: 1 − V / (ω r0) over the run, ± 1σ"
        if parts:
            means += f" (of which {', '.join(parts)})"
        rows.append(("Travel reduction", shown, means))
    for name, what in (("fused", "fused"), ("vo", "VO only"), ("wheel", "wheel only")):
        v = _num(key.get(f"ate_{name}_m", truth.get(f"ate_{name}_m")))
        if v is not None:
            rows.append(
                (
                    f"ATE, {what}",
                    f"{v:.3f} m",
                    "RMS position error against the reference after an SE(3) alignment "
                    "(Umeyama, no scale)",
                )
            )
    v = _num(key.get("slip_rmse", truth.get("slip_rmse")))
    if v is not None:
        rows.append(("Slip RMSE", _pct(v), "per keyframe, against the true slip"))
    v = _num(truth.get("slip_within_2sigma"))
    if v is not None:
        rows.append(("Slip within ±2σ", f"{_pct(v, 1)} (95 % expected)", COVERAGE_SENTENCE))
    for block, name, means in NEES_BLOCKS:
        v = _num(truth.get(f"nees_{block}_mean"))
        if v is not None:
            dof = int(truth.get(f"nees_{block}_dof", 0))
            rows.append((name, f"{v:.3g} ({dof} expected)", means))
    r, p = _num(truth.get("roll_error_mean_deg")), _num(truth.get("pitch_error_mean_deg"))
    if r is not None and p is not None:
        rows.append(
            (
                "Mean roll / pitch error",
                f"{r:+.2f}° / {p:+.2f}°",
                "estimate minus truth, averaged over the keyframes: a bias here tilts the load "
                "model, the slope features and the DEM",
            )
        )
    cv = metrics.get("model_cv_accuracy") or {}
    g, k = _num(cv.get("grouped")), _num(cv.get("kfold"))
    if g is not None or k is not None:
        shown = " / ".join(
            f"{name} {_pct(x, 1) if x is not None else 'n/a'}"
            for name, x in (("by run", g), ("5-fold", k))
        )
        rows.append(
            (
                "Terrain model, cross-validated",
                shown,
                "accuracy of the model's settings on its own training runs, grouped by run (a "
                "new run is what this is) and 5-fold over patches beside it (flattering)",
            )
        )
    v = _num(key.get("accuracy"))
    if v is not None:
        n = (metrics.get("classification") or {}).get("patches")
        rows.append(
            (
                "Terrain classification accuracy",
                _pct(v, 1),
                f"over {n} patches with a true label" if n else "patches with a true label",
            )
        )
    for name, what, means in (
        ("patches", "Patches", "ground patches along the path (patches.csv)"),
        ("keyframes", "Keyframes", "states of the factor graph (states.csv)"),
    ):
        if key.get(name) is not None:
            rows.append((what, str(key[name]), means))
    return rows


def _overview_html(rows: Sequence[tuple[str, str, str]]) -> str:
    body = "\n".join(
        f'<tr><td class="key">{html.escape(a)}</td><td class="value">{html.escape(b)}</td>'
        f'<td class="means">{html.escape(c) if c else "–"}</td></tr>'
        for a, b, c in rows
    )
    return (
        '<table class="overview"><tr><th class="key">figure</th><th>value</th>'
        f"<th>what it means</th></tr>\n{body}\n</table>"
    )


def _summary_html(summary: Mapping[str, Any]) -> str:
    rows = "\n".join(
        f'<tr><td class="key">{html.escape(str(k))}</td><td>{html.escape(_fmt(v))}</td></tr>'
        for k, v in flatten_summary(summary).items()
    )
    return f'<table><tr><th class="key">figure</th><th>value</th></tr>\n{rows}\n</table>'


def _figure_html(caption: str, png: bytes) -> str:
    if not png.startswith(b"\x89PNG\r\n\x1a\n"):
        raise DataError(f"report: figure {caption!r} is not PNG bytes (use plots.fig_to_png)")
    data = base64.b64encode(png).decode("ascii")
    cap = html.escape(caption)
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{cap}">'
        f"<figcaption>{cap}</figcaption></figure>"
    )


def _table_html(name: str, df: pd.DataFrame, max_rows: int) -> str:
    if not isinstance(df.index, pd.RangeIndex):  # the index names the rows: keep it, named
        df = df.rename_axis(df.index.name or "row").reset_index()
    df = df.loc[:, df.notna().any(axis=0) | (len(df) == 0)].copy()  # empty columns: left out
    for c in df.columns:  # text columns (object, or pandas 3's str dtype)
        if df[c].dtype == object or isinstance(df[c].dtype, pd.StringDtype):
            df[c] = df[c].where(df[c].notna(), "–")
    shown = df if len(df) <= max_rows else df.head(max_rows)
    body = shown.to_html(
        escape=True, index=False, border=0, na_rep="–", float_format=lambda x: f"{x:.4g}"
    )
    note = ""
    if len(df) > max_rows:
        note = (
            f'<p class="note">First {max_rows} of {len(df)} rows; the full table is in the '
            "CSV files of this folder.</p>"
        )
    return f'<h3>{html.escape(name)}</h3>{note}<div class="scroll">{body}</div>'


def render_report(
    *,
    title: str,
    summary: Mapping[str, Any],
    figures: Mapping[str, bytes] | None = None,
    tables: Mapping[str, pd.DataFrame] | None = None,
    notes: Sequence[str] = (),
    subtitle: str = "",
    max_table_rows: int = 200,
    overview: Sequence[tuple[str, str, str]] = (),
    left_out: Sequence[str] = (),
) -> str:
    """The report page as one HTML string.

    Args:
        title: page title (e.g. the run name).
        summary: named figures of the run (nested mappings become dotted names).
        figures: {caption: PNG bytes}, in display order (see ``plots.report_figures``).
        tables: {heading: DataFrame}, each cut to ``max_table_rows`` rows with a note.
        notes: warnings and remarks shown as a list (e.g. "no GNSS: GeoJSON in local metres").
        subtitle: one line under the title (e.g. input path, config hash, furrow version).
        overview: the first screen, (figure, value with unit, what it means) rows
            (:func:`overview_rows`); the ``summary`` table then follows as "All figures".
        left_out: one line per figure left out for want of data, and why.

    Raises:
        DataError: a figure is not PNG bytes.
    """
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<header><h1>{html.escape(title)}</h1>",
        f"<p>{html.escape(subtitle)}</p>" if subtitle else "",
        "</header><main>",
    ]
    if overview:
        parts.append(f"<section><h2>The run at a glance</h2>{_overview_html(overview)}</section>")
    if notes:
        items = "".join(f"<li>{html.escape(str(n))}</li>" for n in notes)
        parts.append(f'<section><h2>Notes</h2><ul class="notes">{items}</ul></section>')
    if not overview:
        parts.append(f"<section><h2>Summary</h2>{_summary_html(summary)}</section>")
    if figures or left_out:
        figs = "\n".join(_figure_html(c, png) for c, png in (figures or {}).items())
        if left_out:
            items = "".join(f"<li>{html.escape(str(n))}</li>" for n in left_out)
            figs += f'<p class="note">Left out:</p><ul class="notes">{items}</ul>'
        parts.append(f"<section><h2>Figures</h2>{figs}</section>")
    if tables:
        tabs = "\n".join(_table_html(n, df, max_table_rows) for n, df in tables.items())
        parts.append(f"<section><h2>Tables</h2>{tabs}</section>")
    if overview:
        parts.append(
            "<section><h2>All figures</h2>"
            '<p class="note">Every figure of metrics.json, in SI units: fractions (0.05 = 5 %), '
            "m, s, rad unless the name says otherwise (see its <code>units</code> map).</p>"
            f"{_summary_html(summary)}</section>"
        )
    parts.append("</main></body></html>\n")
    return "\n".join(p for p in parts if p)


def write_report(path: str | Path, **kwargs: Any) -> Path:
    """Write :func:`render_report` (same keyword arguments) to ``path`` atomically.

    Raises:
        DataError: a figure is not PNG bytes.
        WriterError: the folder does not exist.
    """
    return atomic_write_text(path, render_report(**kwargs))
