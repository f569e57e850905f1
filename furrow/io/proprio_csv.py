"""Proprioceptive CSV layout (as ../shared/data/vulpi_husky): one folder per terrain class
holding ``imu_N.csv`` (time,wx,wy,wz,ax,ay,az; s, rad/s, m/s^2) and ``pro_N.csv``
(time,velL,velR,curL,curR; s, m/s as omega*r, A) for run N, on the same clock."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from furrow.config import FurrowConfig
from furrow.errors import ReaderError
from furrow.streams import ImuData, Run, WheelData

__all__ = ["ProprioCsvReader", "read_proprio_pair", "run_sources"]

IMU_COLUMNS = ["time", "wx", "wy", "wz", "ax", "ay", "az"]
PRO_COLUMNS = ["time", "velL", "velR", "curL", "curR"]
_IMU_RE = re.compile(r"imu_(\d+)\.csv$")


def _csv(path: Path, columns: list[str]) -> pd.DataFrame:
    try:
        df = pd.read_csv(path)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise ReaderError(f"{path}: cannot read CSV ({str(err).splitlines()[0]})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ReaderError(
            f"{path}: missing column(s) {', '.join(missing)}; expected {','.join(columns)}"
        )
    for c in columns:
        values = pd.to_numeric(df[c], errors="coerce")
        bad = np.flatnonzero(values.isna().to_numpy() & df[c].notna().to_numpy())
        if bad.size:
            raise ReaderError(
                f"{path}: column {c}, line {int(bad[0]) + 2}: {str(df[c].iloc[bad[0]])[:20]!r} "
                "is not a number; every value must be numeric"
            )
        df[c] = values.astype(np.float64)
    return df


def _t_ns(seconds: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(seconds, dtype=np.float64) * 1e9).astype(np.int64)


def read_proprio_pair(
    imu_csv: Path, pro_csv: Path, wheel_radius_m: float, name: str, label: str | None
) -> Run:
    """One Run from an IMU CSV and a wheel CSV; wheel speeds (m/s) become omega = v / r."""
    imu = _csv(imu_csv, IMU_COLUMNS)
    pro = _csv(pro_csv, PRO_COLUMNS)
    return Run(
        name=name,
        source=imu_csv.parent,
        imu=ImuData(
            t_ns=_t_ns(imu["time"].to_numpy()),
            gyro_rad_s=imu[["wx", "wy", "wz"]].to_numpy(),
            accel_m_s2=imu[["ax", "ay", "az"]].to_numpy(),
        ),
        wheels=WheelData(
            t_ns=_t_ns(pro["time"].to_numpy()),
            omega_rad_s=pro[["velL", "velR"]].to_numpy() / wheel_radius_m,
            current_a=pro[["curL", "curR"]].to_numpy(),
        ),
        label=label,
        metadata={"dataset": "proprio_csv"},
    )


class ProprioCsvReader:
    """Reads a class-folder tree (or one class folder) of imu_N/pro_N CSV pairs: one labelled
    Run per pair, named ``CLASS/N``, labelled with the folder name."""

    name = "proprio_csv"

    def can_read(self, path: Path) -> bool:
        return path.is_dir() and (any(path.glob("imu_*.csv")) or any(path.glob("*/imu_*.csv")))

    def read(self, path: Path, config: FurrowConfig) -> list[Run]:
        return [run for src in run_sources(path, config) for run in src.load()]


def run_sources(path: Path, config: FurrowConfig) -> list:
    """One :class:`furrow.io.RunSource` per imu_N/pro_N pair of a class-folder tree (or of one
    class folder), named ``CLASS/N``, in folder and run-number order; a pair whose
    ``pro_N.csv`` is missing is a source that fails when loaded.

    Raises:
        ReaderError: no pair at all.
    """
    from furrow.io import RunSource

    folders = (
        [path] if any(path.glob("imu_*.csv")) else sorted(p for p in path.iterdir() if p.is_dir())
    )
    r = config.vehicle.wheel_radius_m
    sources = []
    for folder in folders:
        imus = sorted(folder.glob("imu_*.csv"), key=lambda p: int(_IMU_RE.search(p.name).group(1)))
        for imu_csv in imus:
            n = _IMU_RE.search(imu_csv.name).group(1)
            pro_csv = folder / f"pro_{n}.csv"
            name = f"{folder.name}/{n}"

            def load(imu_csv=imu_csv, pro_csv=pro_csv, name=name, label=folder.name):
                if not pro_csv.is_file():
                    raise ReaderError(
                        f"{imu_csv}: no matching {pro_csv.name}; each imu_N.csv needs a pro_N.csv"
                    )
                return [read_proprio_pair(imu_csv, pro_csv, r, name, label)]

            sources.append(RunSource(name, imu_csv, load))
    if not sources:
        raise ReaderError(f"{path}: no imu_N.csv / pro_N.csv pairs found")
    return sources
