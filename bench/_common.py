"""What the benches share (not a bench itself: tests/test_benches.py runs every other script
here): the ``--quick`` flag, the real-data folder, the cache folder and ``--set`` for VO
settings.

``--quick`` is each bench at its smallest (one seed, the smallest size, inputs cached on disk):
the same code and the same kind of figures, in seconds, so that tests/test_benches.py can run
every bench and a README figure can always be reproduced with the command beside it.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any


def parse_args(ap: argparse.ArgumentParser, quick: dict[str, Any], argv=None) -> argparse.Namespace:
    """Parse the command line with a ``--quick`` flag that sets the defaults in ``quick``
    (argument dest -> value); options given on the command line still win over them."""
    shown = " ".join(f"--{k.replace('_', '-')} {_text(v)}" for k, v in quick.items())
    ap.add_argument(
        "--quick",
        action="store_true",
        help=f"the smallest run, for the test suite: {shown or 'the defaults (already small)'}",
    )
    known, _ = ap.parse_known_args(argv)
    if known.quick:
        ap.set_defaults(**quick)
    return ap.parse_args(argv)


def add_vo_set_option(ap: argparse.ArgumentParser) -> None:
    """``--set FIELD=VALUE`` (repeatable): a VO setting for every run of the bench."""
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a VO setting for every run (vo.FIELD, e.g. track_affine=false); repeatable",
    )


def vo_overrides(items: list[str]) -> dict[str, Any]:
    """``--set`` items as VOConfig field -> value (the value read as YAML: false, 0.5, [1, 2])."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        key, eq, val = item.partition("=")
        if not eq:
            raise SystemExit(f"--set {item!r}: give FIELD=VALUE, e.g. track_affine=false")
        out[key.removeprefix("vo.")] = yaml.safe_load(val)
    return out


def _text(v: Any) -> str:
    if isinstance(v, list | tuple):
        return " ".join(str(x) for x in v)
    return str(v)


def real_data(*parts: str, root: str | Path | None = None) -> Path:
    """The real-data path ``FURROW_DATA/parts...`` (``root`` instead of FURROW_DATA when given,
    e.g. a bench's ``--data``); leaves with a message that says what to set when it is absent."""
    bench = Path(sys.argv[0]).name
    base = root if root is not None else os.environ.get("FURROW_DATA")
    if not base:
        raise SystemExit(
            f"{bench}: this bench reads the real data: set FURROW_DATA to the shared data "
            "folder (../shared/data beside the clone; its README.md lists the sets)"
        )
    path = Path(base, *parts)
    if not path.exists():
        given = "FURROW_DATA" if root is None else "--data (default: FURROW_DATA)"
        raise SystemExit(
            f"{bench}: {path} not found: {given} must be the shared data folder holding "
            f"{'/'.join(parts) or 'the sets'} (../shared/data beside the clone)"
        )
    return path


def data_default() -> Path | None:
    """FURROW_DATA as a Path, or None when it is not set (for a bench's ``--data`` default)."""
    env = os.environ.get("FURROW_DATA")
    return Path(env) if env else None


def cache_dir(name: str) -> Path:
    """A bench's cache folder ``name`` in the temporary folder (TMPDIR, /tmp by default;
    tests/test_benches.py points TMPDIR at one folder per test session, so that the benches
    share their cached simulations there)."""
    return Path(tempfile.gettempdir()) / name
