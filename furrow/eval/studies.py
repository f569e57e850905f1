"""Studies across many ``furrow run`` output folders: slip by terrain, and localisation
(VO vs wheel vs fused) where a reference trajectory exists. Each returns a result object;
the ``write_*`` functions also write CSV, Markdown and a box plot."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from furrow.errors import FurrowError, UnusableRunError
from furrow.eval.slip_study import SlipStudy, slip_study
from furrow.io.markdown import to_markdown
from furrow.io.usable import RunUsage

__all__ = [
    "LocalisationStudy",
    "localisation_study",
    "write_localisation_study",
    "write_slip_study",
]

SOURCES = {"vo": "vo_tum.txt", "wheel": "wheel_tum.txt", "fused": "trajectory_tum.txt"}
REFERENCE = "reference_tum.txt"


@dataclass
class LocalisationStudy:
    """One row per (run, source): APE (SE(3)-aligned RMSE, m), RPE over 1 m (m), KITTI-style
    drift (%, deg/m), end-point error (m), and the fused poses' mean position NEES."""

    table: pd.DataFrame
    usage: RunUsage | None = None

    def summary(self) -> pd.DataFrame:
        """Mean and median of each figure per source across runs."""
        num = self.table.drop(columns=["run"]).groupby("source")
        return num.agg(["mean", "median"]).round(4)

    def to_markdown(self) -> str:
        s = self.summary()
        s.columns = [f"{a} {b}" for a, b in s.columns]
        runs = f"\n{self.usage.to_markdown()}" if self.usage is not None else ""
        return to_markdown(s.reset_index()) + runs


def localisation_study(
    out_dirs: Sequence[str | Path], usage: RunUsage | None = None
) -> LocalisationStudy:
    """VO vs wheel vs fused on every output folder that holds ``reference_tum.txt`` (ground
    truth) and at least one estimate. A folder without them, or whose trajectories cannot be
    read, is skipped with a warning and recorded in ``usage`` (default: skipped quietly as
    before, recorded in a fresh RunUsage).

    Raises:
        FurrowError: no folder is usable (or, with a strict ``usage``, the first unusable one).
    """
    usage = usage if usage is not None else RunUsage()
    rows = []
    for d in map(Path, out_dirs):
        got = usage.attempt(d.name, lambda d=d: _localisation_rows(d))
        if got is not None:
            rows += got
            usage.use(d.name)
    if not rows:
        raise FurrowError(
            f"localisation study: none of the {len(out_dirs)} folders has {REFERENCE}; "
            "give `furrow run` outputs of runs with ground truth"
            + (f" ({usage.summary_line()})" if usage.skipped else "")
        )
    return LocalisationStudy(pd.DataFrame(rows), usage)


def _localisation_rows(d: Path) -> list[dict]:
    from furrow.io.trajectory import read_tum
    from furrow.metrics.trajectory import ape, associate, end_point_error, kitti_drift, rpe

    if not (d / REFERENCE).is_file():
        raise UnusableRunError(f"{d}: no {REFERENCE} (the run had no ground truth)", "no reference")
    ref = read_tum(d / REFERENCE)
    nees = _nees(d)
    rows = []
    for source, name in SOURCES.items():
        if not (d / name).is_file():
            continue
        est, ref_k = associate(read_tum(d / name), ref, max_diff_s=0.02)
        row = {"run": d.name, "source": source}
        row["ape_m"] = ape(est, ref_k, "se3", rotation=False).translation_m.rmse
        row["rpe_1m_m"] = rpe(est, ref_k, delta=1.0, delta_unit="m").translation_m.rmse
        try:
            dr = kitti_drift(est, ref_k)
            row["drift_pct"], row["drift_deg_per_m"] = dr.t_err_pct, dr.r_err_deg_per_m
        except FurrowError:  # too short for any segment length
            row["drift_pct"] = row["drift_deg_per_m"] = np.nan
        row["end_point_m"] = end_point_error(est, ref_k).error_m
        row["nees_position"] = nees if source == "fused" else np.nan
        rows.append(row)
    if not rows:
        raise UnusableRunError(f"{d}: no estimated trajectory beside {REFERENCE}", "no estimate")
    return rows


def _nees(d: Path) -> float:
    try:
        truth = json.loads((d / "metrics.json").read_text()).get("truth", {})
    except (OSError, ValueError):
        return float("nan")
    return float(truth.get("nees_position_mean", float("nan")))


def write_localisation_study(
    out_dirs: Sequence[str | Path], out: str | Path | None = None, strict: bool = False
) -> tuple[LocalisationStudy, list[Path]]:
    """:func:`localisation_study`, plus ``localisation_study.csv``/``.md``,
    ``localisation_study_runs.csv`` (runs used and skipped) and a box plot of APE and drift
    per source in ``out`` (when given). ``strict``: fail on the first unusable folder."""
    res = localisation_study(out_dirs, RunUsage(strict=strict))
    files: list[Path] = []
    if out is not None:
        o = _folder(out)
        res.table.to_csv(o / "localisation_study.csv", index=False)
        (o / "localisation_study.md").write_text(res.to_markdown())
        (o / "localisation_study_runs.csv").write_text(res.usage.to_csv())
        files += [
            o / "localisation_study.csv",
            o / "localisation_study.md",
            o / "localisation_study_runs.csv",
        ]
        files.append(
            _boxplot(res.table, ["ape_m", "drift_pct"], "source", o / "localisation_study.png")
        )
    return res, files


def write_slip_study(
    out_dirs: Sequence[str | Path],
    out: str | Path | None = None,
    by: str = "auto",
    speed_bins_m_s: Sequence[float] | None = None,
    level: float = 0.95,
    include_turning: bool = False,
    strict: bool = False,
) -> tuple[SlipStudy, list[Path]]:
    """:func:`furrow.eval.slip_study.slip_study`, plus ``slip_study.csv``/``.md``,
    ``slip_study_differences.csv`` (when the patches carry systematic sigmas),
    ``slip_study_runs.csv`` (runs used and skipped) and a box plot of per-patch slip by
    class in ``out`` (when given). A folder that cannot serve is skipped with a warning;
    ``strict``: fail on the first instead."""
    usage = RunUsage(strict=strict)
    res = slip_study(
        out_dirs,
        by=by,
        speed_bins_m_s=speed_bins_m_s,
        level=level,
        include_turning=include_turning,
        usage=usage,
    )
    files: list[Path] = []
    if out is not None:
        o = _folder(out)
        res.table.to_csv(o / "slip_study.csv", index=False)
        (o / "slip_study.md").write_text(res.to_markdown())
        (o / "slip_study_runs.csv").write_text(usage.to_csv())
        files += [o / "slip_study.csv", o / "slip_study.md", o / "slip_study_runs.csv"]
        if res.differences is not None:
            res.differences.to_csv(o / "slip_study_differences.csv", index=False)
            files.append(o / "slip_study_differences.csv")
        pct = res.patches[[res.by]].assign(slip_pct=100 * res.patches["slip_mean"])
        files.append(_boxplot(pct, ["slip_pct"], res.by, o / "slip_study.png"))
    return res, files


def _folder(out: str | Path) -> Path:
    o = Path(out)
    try:
        o.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FurrowError(f"{o}: cannot create the study folder ({err.strerror})") from None
    return o


def _boxplot(df: pd.DataFrame, columns: list[str], by: str, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(columns), figsize=(4.5 * len(columns), 3.6), squeeze=False)
    groups = sorted(df[by].dropna().unique(), key=str)
    for ax, col in zip(axes[0], columns, strict=True):
        data = [df.loc[df[by] == g, col].dropna().to_numpy() for g in groups]
        ax.boxplot(data, tick_labels=[str(g) for g in groups])
        ax.set_ylabel(col)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
