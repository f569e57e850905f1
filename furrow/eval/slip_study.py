"""Travel reduction across runs: slip per terrain class (and per speed bin) from the
``patches.csv`` of many ``furrow run`` output folders, with bootstrap confidence intervals
that respect the correlation of patches within a run.

The systematic part of each patch's sigma (``travel_reduction_std_sys``: the rolling radii's
and the VO scale's uncertainty) is shared by every patch of every run calibrated the same way
(the same calibration checksum in the runs' metrics.json, or all uncalibrated runs of one
vehicle), so it does not average down over patches or runs. The study keeps it apart: per
class ``sys_std`` beside the statistical CI and a total CI that adds it; and the differences
between classes, where a shared systematic part cancels (a terrain-to-terrain comparison is
known better than either terrain's travel reduction)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from furrow.errors import FurrowError, UnusableRunError
from furrow.io.markdown import to_markdown
from furrow.io.usable import RunUsage

__all__ = ["SlipStudy", "cluster_bootstrap_ci", "load_patch_tables", "slip_study"]


@dataclass
class SlipStudy:
    """Per-class (and per speed bin) slip statistics; slip as a fraction (0.01 = 1 %)."""

    table: pd.DataFrame
    by: str
    patches: pd.DataFrame
    differences: pd.DataFrame | None = None
    usage: RunUsage | None = None

    def to_markdown(self) -> str:
        pct = (
            "mean", "std", "ci_low", "ci_high", "true_mean", "sys_std", "ci_low_total",
            "ci_high_total", "difference", "stat_std", "total_std", "true_difference",
        )  # fmt: skip
        parts = []
        for t in (self.table, self.differences):
            if t is None or not len(t):
                continue
            t = t.copy()
            for c in pct:
                if c in t:
                    t[c] = (100 * t[c]).map(lambda v: f"{v:.3f} %")
            parts.append(to_markdown(t))
        out = "\n\n".join(parts)
        return out + (f"\n{self.usage.to_markdown()}" if self.usage is not None else "")


def load_patch_tables(
    out_dirs: Sequence[str | Path], usage: RunUsage | None = None
) -> pd.DataFrame:
    """Concatenate ``patches.csv`` of each output folder, with a ``run`` column. A folder
    without a readable patch table with slip is skipped with a warning and recorded in
    ``usage`` (default: a strict one, which raises instead).

    Raises:
        FurrowError: a folder has no patches.csv or no slip column (strict ``usage``), or no
            folder is usable.
    """
    usage = usage if usage is not None else RunUsage(strict=True)
    frames = []
    for d in map(Path, out_dirs):
        df = usage.attempt(d.name, lambda d=d: _patch_table(d))
        if df is not None:
            frames.append(df)
            usage.use(d.name)
    if not out_dirs:
        raise FurrowError("slip study: no output folders given")
    usage.require_some("slip study")
    return pd.concat(frames, ignore_index=True)


def _calibration_of(out_dir: Path) -> str:
    """The run's calibration group: its calibration checksum, or "uncalibrated"."""
    import json

    f = out_dir / "metrics.json"
    if f.is_file():
        try:
            m = json.loads(f.read_text())
        except (OSError, ValueError):
            return "unknown"
        if m.get("calibrated") and m.get("calibration_sha256"):
            return str(m["calibration_sha256"])
    return "uncalibrated"


def _patch_table(d: Path) -> pd.DataFrame:
    f = d / "patches.csv"
    if not f.is_file():
        raise UnusableRunError(
            f"{d}: no patches.csv; give folders written by `furrow run`", "no patch table"
        )
    try:
        df = pd.read_csv(f)
    except (OSError, ValueError) as err:
        raise UnusableRunError(
            f"{f}: cannot read ({str(err).splitlines()[0]})", "unreadable"
        ) from None
    if "slip_mean" not in df.columns or not np.isfinite(df["slip_mean"]).any():
        raise UnusableRunError(f"{f}: no slip_mean; the run had no slip estimate", "no slip")
    # joined in one concat: read_csv gives a wide table one block per column, and inserting
    # columns into it (assign included) warns of a fragmented frame
    extra = pd.DataFrame({"run": d.name, "calibration": _calibration_of(d)}, index=df.index)
    return pd.concat([df.drop(columns=extra.columns, errors="ignore"), extra], axis=1)


def cluster_bootstrap_ci(
    values: np.ndarray, groups: np.ndarray, n_boot: int = 2000, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Cluster bootstrap CI of the pooled patch mean: resample runs with replacement, each
    with all its patches. With one run it is the ordinary patch bootstrap. Vectorised.

    Patches of one run are not independent draws: the graph pins a run's overall slip with
    its GNSS/VO positions, and per-patch estimates scatter around it with errors that cancel
    over the run (on the simulated training routes: 0.6 % patch std, yet run means within
    0.03 % of the truth). The spread of the run means already holds that within-run noise, so
    runs are resampled whole; resampling patches inside each drawn run as well (the earlier
    two-stage scheme) counts it twice and gave 95 % CIs of +-0.4 % on those runs.

    With few runs G the plain percentile interval is too narrow, so the bootstrap deviations
    from the point estimate are scaled by sqrt(G / (G - 1)) (the cluster bootstrap's variance
    bias) and t_{G-1} / z (few clusters); tests/test_slip_study.py checks the coverage."""
    rng = np.random.default_rng(seed)
    values = np.asarray(values, float)
    codes, inv = np.unique(groups, return_inverse=True)
    if codes.size >= 2:
        run_sums = np.bincount(inv, weights=values, minlength=codes.size)
        sizes = np.bincount(inv, minlength=codes.size).astype(float)
        draws = rng.integers(0, codes.size, size=(n_boot, codes.size))  # runs per replicate
        means = run_sums[draws].sum(axis=1) / sizes[draws].sum(axis=1)
    else:
        means = values[rng.integers(0, values.size, size=(n_boot, values.size))].mean(axis=1)
    alpha = (1 - level) / 2
    point = values.mean()
    scale = 1.0
    if codes.size >= 2:
        from scipy.stats import norm, t

        g = codes.size
        scale = np.sqrt(g / (g - 1)) * t.ppf(1 - alpha, g - 1) / norm.ppf(1 - alpha)
    lo, hi = point + scale * (np.quantile(means, [alpha, 1 - alpha]) - point)
    return float(lo), float(hi)


def slip_study(
    out_dirs: Sequence[str | Path],
    by: str = "auto",
    speed_bins_m_s: Sequence[float] | None = None,
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
    include_turning: bool = False,
    usage: RunUsage | None = None,
) -> SlipStudy:
    """Travel reduction per terrain class: mean, std, 95 % CI, number of patches and runs,
    and ``true_mean`` (the mean of ``slip_true`` over the same patches) when the patch tables
    come from simulated runs with a true slip.

    ``by`` is the label column of ``patches.csv``: ``label`` (ground truth),
    ``predicted_label`` (classifier) or ``auto`` (ground truth when every patch has it).
    ``speed_bins_m_s`` (edges) adds a speed bin. ``level``: confidence of the intervals (for
    several classes at once, e.g. 1 - 0.05 / n_classes for 95 % joint coverage).
    ``include_turning``: keep the patches flagged ``turning`` (default: left out, the paper's
    straight-motion condition; patch tables without the column keep every patch).
    ``usage``: skip folders that cannot serve and record them (see
    :func:`load_patch_tables`; default: fail on the first).
    """
    df = load_patch_tables(out_dirs, usage)
    if by == "auto":
        by = "label" if "label" in df and df["label"].notna().all() else "predicted_label"
    if by not in df.columns:
        raise FurrowError(f"slip study: the patch tables have no {by!r} column")
    df = df[np.isfinite(df["slip_mean"]) & df[by].notna()]
    if not include_turning and "turning" in df.columns:
        df = df[~df["turning"].fillna(False).astype(bool)]
    keys = [by]
    if speed_bins_m_s is not None:
        df = df.assign(speed_bin=pd.cut(df["speed_mean"], list(speed_bins_m_s)).astype(str))
        keys.append("speed_bin")
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + level / 2))
    rows = []
    sys_parts: dict[tuple, dict[str, float]] = {}
    for key, g in df.groupby(keys, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        lo, hi = cluster_bootstrap_ci(
            g["slip_mean"].to_numpy(), g["run"].to_numpy(), n_boot, level, seed
        )
        mean = g["slip_mean"].mean()
        row = {
            **dict(zip(keys, key, strict=True)),
            "mean": mean,
            "std": g["slip_mean"].std(ddof=1) if len(g) > 1 else 0.0,
            "ci_low": lo,
            "ci_high": hi,
            "n_patches": len(g),
            "n_runs": g["run"].nunique(),
            **({"true_mean": g["slip_true"].mean()} if "slip_true" in g else {}),
        }
        if "travel_reduction_std_sys" in g and g["travel_reduction_std_sys"].notna().any():
            # per calibration group, the patches' systematic sigmas are one error: the mean
            # of them weighs in with the group's share of the patches; groups are independent
            sys_parts[key] = {
                c: len(gg) / len(g) * float(gg["travel_reduction_std_sys"].mean())
                for c, gg in g.groupby("calibration")
            }
            sys = float(np.sqrt(sum(v**2 for v in sys_parts[key].values())))
            half_lo, half_hi = mean - lo, hi - mean
            row.update(
                {
                    "sys_std": sys,
                    "ci_low_total": mean - float(np.hypot(half_lo, z * sys)),
                    "ci_high_total": mean + float(np.hypot(half_hi, z * sys)),
                    "calibrated": bool((g["calibration"] != "uncalibrated").all()),
                }
            )
        rows.append(row)
    table = pd.DataFrame(rows).sort_values("mean", ignore_index=True)
    diffs = _differences(table, keys, sys_parts, z) if sys_parts else None
    return SlipStudy(table=table, by=by, patches=df, differences=diffs, usage=usage)


def _differences(
    table: pd.DataFrame, keys: list[str], sys_parts: dict[tuple, dict[str, float]], z: float
) -> pd.DataFrame:
    """Neighbouring classes (in order of mean travel reduction): their difference, its
    statistical sigma (from the two CIs), and its systematic sigma, in which the part that
    both classes share through one calibration cancels."""
    rows = []
    for i in range(len(table) - 1):
        a, b = table.iloc[i], table.iloc[i + 1]
        ka = tuple(a[k] for k in keys)
        kb = tuple(b[k] for k in keys)
        stat = float(
            np.hypot((a["ci_high"] - a["ci_low"]) / (2 * z), (b["ci_high"] - b["ci_low"]) / (2 * z))
        )
        pa, pb = sys_parts.get(ka, {}), sys_parts.get(kb, {})
        sys = float(np.sqrt(sum((pb.get(c, 0.0) - pa.get(c, 0.0)) ** 2 for c in set(pa) | set(pb))))
        d = float(b["mean"] - a["mean"])
        total = float(np.hypot(stat, sys))
        row = {
            "from": " / ".join(map(str, ka)),
            "to": " / ".join(map(str, kb)),
            "difference": d,
            "stat_std": stat,
            "sys_std": sys,
            "total_std": total,
            "z_score": d / max(total, 1e-12),
        }
        if "true_mean" in table:
            row["true_difference"] = float(b["true_mean"] - a["true_mean"])
        rows.append(row)
    return pd.DataFrame(rows)
