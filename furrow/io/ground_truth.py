"""Ground-truth CSV beside a log (written by ``furrow simulate``): one row per sample.

Columns: ``t_ns`` (int64), optional pose ``x,y,z,qw,qx,qy,qz`` (T_world_body, m), optional
``slip`` (fraction) and ``label`` (terrain class name); every other numeric column (speed,
roll, pitch, loads, f_r, ...) goes into ``GroundTruth.extra`` under its own name.

Slip (issue 14): ``slip`` is the travel reduction (ASABE S296, against the zero-condition
rolling radius r0), what the graph's latent slip estimates; ``extra["travel_reduction"]``
repeats it and ``extra["slip_eq22"]`` is the paper's Eq. 22 (against the undeformed radius r).
Files written before issue 14 have ``slip`` alone; they were simulated with r0 = r, where the
three coincide, so both extras are filled from ``slip`` when a file has neither.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from furrow.errors import ReaderError
from furrow.streams import GroundTruth

__all__ = ["GROUND_TRUTH_FILE", "read_ground_truth", "write_ground_truth"]

GROUND_TRUTH_FILE = "ground_truth.csv"
_POSE = ["x", "y", "z", "qw", "qx", "qy", "qz"]


def write_ground_truth(truth: GroundTruth, path: str | Path) -> Path:
    """Write ``truth`` as CSV (floats with 17 significant digits: exact round trip).

    The file is written under a temporary name and renamed, so a failure never leaves a
    half-written file in place.
    """
    p = Path(path)
    cols: dict[str, np.ndarray] = {"t_ns": truth.t_ns}
    if truth.position_xyz_m is not None:
        cols.update(zip(_POSE[:3], truth.position_xyz_m.T, strict=True))
    if truth.quat_wxyz is not None:
        cols.update(zip(_POSE[3:], truth.quat_wxyz.T, strict=True))
    if truth.slip is not None:
        cols["slip"] = truth.slip
    if truth.labels is not None:
        cols["label"] = truth.labels
    cols.update(truth.extra)
    tmp = p.with_name(p.name + ".tmp")
    pd.DataFrame(cols).to_csv(tmp, index=False, float_format="%.17g")
    os.replace(tmp, p)
    return p


def read_ground_truth(path: str | Path) -> GroundTruth:
    """Read a ground-truth CSV written by :func:`write_ground_truth`.

    Raises:
        ReaderError: missing file, no ``t_ns`` column, or a partial pose.
    """
    p = Path(path)
    try:
        df = pd.read_csv(p, dtype={"t_ns": np.int64, "label": str})
    except FileNotFoundError:
        raise ReaderError(f"{p}: ground-truth file not found") from None
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
        raise ReaderError(f"{p}: not a ground-truth CSV ({str(err).splitlines()[0]})") from None
    if "t_ns" not in df.columns:
        raise ReaderError(f"{p}: ground-truth CSV needs a t_ns column")
    has_pos = all(c in df.columns for c in _POSE[:3])
    has_rot = all(c in df.columns for c in _POSE[3:])
    known = {
        "t_ns",
        "slip",
        "label",
        *(_POSE[:3] if has_pos else []),
        *(_POSE[3:] if has_rot else []),
    }
    extra = {c: df[c].to_numpy() for c in df.columns if c not in known}
    if "slip" in df.columns and not ({"travel_reduction", "slip_eq22"} & set(extra)):
        # an older file (r0 = r): travel reduction and Eq. 22 are both its slip
        extra["travel_reduction"] = df["slip"].to_numpy()
        extra["slip_eq22"] = df["slip"].to_numpy()
    return GroundTruth(
        t_ns=df["t_ns"].to_numpy(np.int64),
        position_xyz_m=df[_POSE[:3]].to_numpy() if has_pos else None,
        quat_wxyz=df[_POSE[3:]].to_numpy() if has_rot else None,
        slip=df["slip"].to_numpy() if "slip" in df.columns else None,
        labels=df["label"].to_numpy(dtype=object) if "label" in df.columns else None,
        extra=extra,
    )
