"""Readers and writers: rosbag (ROS1 .bag, ROS2 sqlite3 / mcap), KITTI, proprio CSV, trajectories.

Readers sit behind :class:`furrow.io.base.Reader` and an explicit registry; each is imported
only when used so that ``furrow --help`` stays instant.
"""

from __future__ import annotations

import hashlib
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from furrow.config import FurrowConfig
from furrow.errors import ReaderError
from furrow.io.base import Reader
from furrow.streams import Run

__all__ = [
    "READERS",
    "Reader",
    "RunSource",
    "get_reader",
    "input_checksum",
    "read_run",
    "read_runs",
    "run_sources",
]

READERS: dict[str, str] = {
    "rosbag": "furrow.io.rosbag:RosbagReader",
    "kitti": "furrow.io.kitti:KittiReader",
    "proprio_csv": "furrow.io.proprio_csv:ProprioCsvReader",
}
"""Reader name -> "module:class". The order is the order of auto-detection."""


SPLITTERS: dict[str, str] = {"proprio_csv": "furrow.io.proprio_csv:run_sources"}
"""Reader name -> "module:function" listing the runs of an input one by one (an input whose
reader is not here is one source: the whole input)."""


@dataclass(frozen=True)
class RunSource:
    """One separately readable run of an input: its name (as the Run will be named, or the
    input path), where it is, and ``load()`` -> the Runs it holds (raises as the reader does).
    Multi-run commands read sources one at a time so that one bad run can be skipped."""

    name: str
    path: Path
    load: Callable[[], list[Run]]


def get_reader(name: str) -> Reader:
    """The reader registered under ``name``."""
    if name not in READERS:
        raise ReaderError(f"unknown reader {name!r}; known: {', '.join(READERS)}")
    module, cls = READERS[name].split(":")
    return getattr(importlib.import_module(module), cls)()


def detect_reader(path: Path) -> Reader:
    """The first registered reader that recognises ``path``."""
    for name in READERS:
        reader = get_reader(name)
        if reader.can_read(path):
            return reader
    raise ReaderError(
        f"{path}: not a recognised input (ROS1 .bag, ROS2 bag folder or .mcap, KITTI folder with "
        "calib.txt, or a proprio CSV folder with imu_N.csv/pro_N.csv)"
    )


def read_runs(
    path: str | Path, config: FurrowConfig | None = None, kind: str | None = None
) -> list[Run]:
    """Read every run at ``path`` with the reader ``kind`` (auto-detected when None).

    Raises:
        ReaderError: the path is missing or unreadable.
    """
    p = Path(path)
    if not p.exists():
        raise ReaderError(f"{p}: no such file or folder; check the path")
    reader = get_reader(kind) if kind else detect_reader(p)
    return reader.read(p, config or FurrowConfig())


def run_sources(
    path: str | Path, config: FurrowConfig | None = None, kind: str | None = None
) -> list[RunSource]:
    """The runs at ``path``, each readable on its own: every imu_N/pro_N pair of a proprio CSV
    tree, else the whole input (a bag, a KITTI folder) as one source named by its path.

    Raises:
        ReaderError: the path is missing, not a recognised input, or holds no run.
    """
    p = Path(path)
    if not p.exists():
        raise ReaderError(f"{p}: no such file or folder; check the path")
    reader = get_reader(kind) if kind else detect_reader(p)
    cfg = config or FurrowConfig()
    if reader.name in SPLITTERS:
        module, fn = SPLITTERS[reader.name].split(":")
        return getattr(importlib.import_module(module), fn)(p, cfg)
    return [RunSource(str(p), p, lambda: reader.read(p, cfg))]


def read_run(path: str | Path, config: FurrowConfig | None = None, kind: str | None = None) -> Run:
    """Read exactly one run at ``path``.

    Raises:
        ReaderError: the path holds no run or several (name one of them instead).
    """
    runs = read_runs(path, config, kind)
    if len(runs) != 1:
        raise ReaderError(f"{path}: holds {len(runs)} runs; give the path of a single run")
    return runs[0]


def input_checksum(path: Path) -> str:
    """SHA-256 (16 hex digits) over the bytes of a file, or of every file under a folder
    (relative names included, sorted), so a changed or renamed input is processed again."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        h.update(str(f.relative_to(path.parent if path.is_file() else path)).encode())
        with f.open("rb") as fh:
            for chunk in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]
