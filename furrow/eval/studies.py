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

from furrow.errors import FurrowError
from furrow.eval.slip_study import SlipStudy, slip_study
from furrow.eval.tables import to_markdown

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

    def summary(self) -> pd.DataFrame:
        """Mean and median of each figure per source across runs."""
        num = self.table.drop(columns=["run"]).groupby("source")
        return num.agg(["mean", "median"]).round(4)

    def to_markdown(self) -> str:
        s = self.summary()
        s.columns = [f"{a} {b}" for a, b in s.columns]
        return to_markdown(s.reset_index())


def localisation_study(out_dirs: Sequence[str | Path]) -> LocalisationStudy:
    """VO vs wheel vs fused on every output folder that holds ``reference_tum.txt`` (ground
    truth) and at least one estimate.

    Raises:
        FurrowError: no folder has a reference trajectory.
    """
    from furrow.io.trajectory import read_tum
    from furrow.metrics.trajectory import ape, associate, end_point_error, kitti_drift, rpe

    rows = []
    for d in map(Path, out_dirs):
        if not (d / REFERENCE).is_file():
            continue
        ref = read_tum(d / REFERENCE)
        nees = _nees(d)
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
        raise FurrowError(
            f"localisation study: none of the {len(out_dirs)} folders has {REFERENCE}; "
            "give `furrow run` outputs of runs with ground truth"
        )
    return LocalisationStudy(pd.DataFrame(rows))


def _nees(d: Path) -> float:
    try:
        truth = json.loads((d / "metrics.json").read_text()).get("truth", {})
    except (OSError, ValueError):
        return float("nan")
    return float(truth.get("nees_position_mean", float("nan")))


def write_localisation_study(
    out_dirs: Sequence[str | Path], out: str | Path | None = None
) -> tuple[LocalisationStudy, list[Path]]:
    """:func:`localisation_study`, plus ``localisation_study.csv``/``.md`` and a box plot of
    APE and drift per source in ``out`` (when given)."""
    res = localisation_study(out_dirs)
    files: list[Path] = []
    if out is not None:
        o = _folder(out)
        res.table.to_csv(o / "localisation_study.csv", index=False)
        (o / "localisation_study.md").write_text(res.to_markdown())
        files += [o / "localisation_study.csv", o / "localisation_study.md"]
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
) -> tuple[SlipStudy, list[Path]]:
    """:func:`furrow.eval.slip_study.slip_study`, plus ``slip_study.csv``/``.md`` and a box
    plot of per-patch slip by class in ``out`` (when given)."""
    res = slip_study(
        out_dirs,
        by=by,
        speed_bins_m_s=speed_bins_m_s,
        level=level,
        include_turning=include_turning,
    )
    files: list[Path] = []
    if out is not None:
        o = _folder(out)
        res.table.to_csv(o / "slip_study.csv", index=False)
        (o / "slip_study.md").write_text(res.to_markdown())
        files += [o / "slip_study.csv", o / "slip_study.md"]
        if res.differences is not None:
            res.differences.to_csv(o / "slip_study_differences.csv", index=False)
            files.append(o / "slip_study_differences.csv")
        pct = res.patches.assign(slip_pct=100 * res.patches["slip_mean"])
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
