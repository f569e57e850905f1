"""FeatureTable helpers: one pandas DataFrame per run, one row per ground patch.

A FeatureTable has the identity columns :data:`ID_COLUMNS` (``patch_id``, ``run``, and the time
span ``t_start_ns``/``t_end_ns`` when the rows are patches of a run), the feature columns of
whichever modalities were extracted (:data:`FEATURE_SETS`), one ``valid_<modality>`` flag per
modality (``colour``, ``geometric``, ``proprio``), and ``label`` (the true terrain class when
known, else None). A flagged patch keeps its row, with NaN for the features it lacks.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd

from furrow.errors import DataError
from furrow.features.sets import FEATURE_SETS, ID_COLUMNS, MODALITIES, OPTIONAL_FEATURES

__all__ = [
    "FEATURE_SETS",
    "ID_COLUMNS",
    "MODALITIES",
    "OPTIONAL_FEATURES",
    "concat_tables",
    "finalize_table",
    "set_columns",
    "set_available",
]


def set_columns(table: pd.DataFrame, name: str) -> list[str]:
    """The columns of feature set ``name`` that ``table`` provides: every column of the set,
    except :data:`OPTIONAL_FEATURES` the table lacks or holds only NaN for.

    Raises:
        DataError: unknown set name, or the table lacks a required column of the set.
    """
    if name not in FEATURE_SETS:
        raise DataError(f"unknown feature set {name!r}; known: {', '.join(FEATURE_SETS)}")
    cols = []
    for c in FEATURE_SETS[name]:
        if c in table.columns and not (c in OPTIONAL_FEATURES and table[c].isna().all()):
            cols.append(c)
        elif c not in OPTIONAL_FEATURES:
            missing = [x for x in FEATURE_SETS[name] if x not in table.columns]
            raise DataError(
                f"the feature table has no {name!r} features (missing "
                f"{', '.join(missing[:4])}{', ...' if len(missing) > 4 else ''}); extract "
                f"them or choose other feature sets"
            )
    return cols


def set_available(table: pd.DataFrame, name: str, columns: list[str] | None = None) -> np.ndarray:
    """Boolean (n_rows,): the rows that have feature set ``name``: its modality's
    ``valid_<modality>`` flag (when present) and every one of its columns finite."""
    cols = set_columns(table, name) if columns is None else columns
    if any(c not in table.columns for c in cols):
        return np.zeros(len(table), dtype=bool)
    ok = np.isfinite(table[cols].to_numpy(dtype=np.float64)).all(axis=1)
    flag = f"valid_{MODALITIES[name]}"
    if flag in table.columns:
        ok &= table[flag].to_numpy(dtype=bool)
    return ok


def finalize_table(table: pd.DataFrame) -> pd.DataFrame:
    """Put a FeatureTable in its canonical form: identity columns first, ``label`` last (added
    as None when absent), and each ``valid_<modality>`` flag ANDed with the finiteness of that
    modality's base-set features, or added when the table has them and no flag yet."""
    t = table.copy()
    if "label" not in t.columns:
        t["label"] = None
    t["label"] = t["label"].astype(object).where(t["label"].notna(), None)
    for modality, base in (
        ("colour", "colour"),
        ("geometric", "geometric"),
        ("proprio", "proprio"),
    ):
        cols = [c for c in FEATURE_SETS[base] if c in t.columns and c not in OPTIONAL_FEATURES]
        if not cols:
            continue
        finite = np.isfinite(t[cols].to_numpy(dtype=np.float64)).all(axis=1)
        flag = f"valid_{modality}"
        t[flag] = (t[flag].to_numpy(dtype=bool) & finite) if flag in t.columns else finite
    first = [c for c in ID_COLUMNS if c in t.columns]
    rest = [c for c in t.columns if c not in first and c != "label"]
    return t[first + rest + ["label"]].reset_index(drop=True)


def concat_tables(tables: Iterable[pd.DataFrame]) -> pd.DataFrame:
    """Stack FeatureTables of several runs (columns a table lacks become NaN, or False for
    ``valid_*`` flags).

    Raises:
        DataError: no table given, or two tables share a run name.
    """
    ts = list(tables)
    if not ts:
        raise DataError("no feature tables to combine; give at least one run")
    names = [n for t in ts for n in pd.unique(t["run"])]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise DataError(f"run name(s) {', '.join(sorted(dup))} appear in several tables")
    out = pd.concat(ts, ignore_index=True, sort=False)
    for c in out.columns:
        if c.startswith("valid_"):
            out[c] = out[c].fillna(False).astype(bool)
    return finalize_table(out)
