"""What is in an input, and what furrow will use it for (``furrow inspect RUN``).

For a bag: one row per topic, every topic included (``/tf`` and the like show as not used),
with the message count, duration, mean rate and the gaps longer than three nominal periods
(the median interval), all on the bag's receive clock. For KITTI folders and proprioceptive
CSVs: one row per stream of each Run, on the stream's own timestamps.

The input is also read as furrow reads it, so every error a run would meet (a missing topic,
NaN samples, time going backwards, nothing usable) is found here. An input that cannot be
listed at all (missing, corrupt) raises; an input that can be listed but not read comes back
with the error in :attr:`InspectReport.error`, so that the table can still be shown.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from furrow.config import FurrowConfig
from furrow.errors import FurrowError, ReaderError
from furrow.streams import Run

__all__ = ["InspectReport", "InspectRow", "inspect_input", "render_table", "stream_stats"]

GAP_FACTOR = 3.0
"""A gap is an interval longer than GAP_FACTOR times the nominal (median) period."""

_RUN_STREAM_USES = {
    "wheels": "omega*r for slip, current for f_r",
    "imu": "roll/pitch, yaw rate, vibration a_z",
    "stereo": "stereo VO, patch colour/geometry",
    "gnss": "position factors (local ENU)",
    "wheel_odom": "speed, yaw rate (no encoders)",
    "ground_truth": "evaluation only",
}


@dataclass(frozen=True)
class InspectRow:
    """One topic (bag) or stream (other inputs). Times in s, rates in Hz."""

    stream: str  # the furrow stream read from it, "" when unused
    topic: str  # topic name, or the stream's file/folder for non-bag inputs
    msgtype: str
    count: int
    duration_s: float
    rate_hz: float  # mean rate (count - 1) / duration; NaN with fewer than two samples
    period_s: float  # nominal period: the median interval; NaN with fewer than two samples
    gaps: int  # intervals longer than GAP_FACTOR * period_s
    max_gap_s: float  # the longest interval; NaN with fewer than two samples
    use: str


@dataclass(frozen=True)
class InspectReport:
    """The rows of ``furrow inspect`` for one input, and what stops furrow reading it."""

    path: Path
    kind: str  # "ros1", "ros2-mcap", "ros2-sqlite3", "kitti", "proprio_csv"
    rows: list[InspectRow]
    notes: list[str] = field(default_factory=list)
    error: FurrowError | None = None
    runs: int = 1

    def row(self, key: str) -> InspectRow:
        """The row of topic or stream ``key``.

        Raises:
            KeyError: no row has that topic or stream.
        """
        for r in self.rows:
            if key in (r.topic, r.stream):
                return r
        raise KeyError(key)


def stream_stats(t_ns: Sequence[int] | np.ndarray) -> dict[str, float | int]:
    """Count, duration (s), mean rate (Hz), nominal period (s), gaps and longest gap of a
    timestamp series (ns, in recording order)."""
    t = np.asarray(t_ns, dtype=np.int64)
    n = int(t.size)
    if n < 2:
        nan = math.nan
        return {"count": n, "duration_s": 0.0, "rate_hz": nan, "period_s": nan, "gaps": 0,
                "max_gap_s": nan}  # fmt: skip
    dt = np.diff(t) / 1e9
    duration = float(t.max() - t.min()) / 1e9
    period = float(np.median(dt))
    return {
        "count": n,
        "duration_s": duration,
        "rate_hz": (n - 1) / duration if duration > 0 else math.inf,
        "period_s": period,
        "gaps": int(np.sum(dt > GAP_FACTOR * period)) if period > 0 else 0,
        "max_gap_s": float(dt.max()),
    }


def inspect_input(path: str | Path, config: FurrowConfig | None = None) -> InspectReport:
    """Inspect any input furrow reads: a ROS bag (every topic), a KITTI folder or a
    proprioceptive CSV tree (every stream of every run).

    Raises:
        ReaderError: the path is missing, not a recognised input, or a bag that cannot be
            listed (truncated, corrupt). Errors that only stop the read (missing or mistyped
            configured topic, bad samples, no usable stream) are in ``report.error``.
    """
    from furrow.io import detect_reader
    from furrow.io.rosbag import RosbagReader

    cfg = config or FurrowConfig()
    p = Path(path)
    if not p.exists():
        raise ReaderError(f"{p}: no such file or folder; check the path")
    reader = detect_reader(p)
    if isinstance(reader, RosbagReader):
        return _inspect_bag(p, cfg)
    runs = reader.read(p, cfg)
    rows = [row for run in runs for row in _run_rows(run, p, prefix=len(runs) > 1)]
    return InspectReport(path=p, kind=reader.name, rows=rows, runs=len(runs))


def _run_rows(run: Run, root: Path, prefix: bool) -> list[InspectRow]:
    rows = []
    source = run.name
    if run.source is not None:
        src = Path(run.source)
        source = str(src.relative_to(root)) if src.is_relative_to(root) else str(src)
    for name, stream in run.streams().items():
        stats = stream_stats(stream.t_ns)
        rows.append(
            InspectRow(
                stream=f"{run.name}: {name}" if prefix else name,
                topic=source,
                msgtype=type(stream).__name__,
                use=_RUN_STREAM_USES.get(name, ""),
                **stats,  # type: ignore[arg-type]
            )
        )
    return rows


def _inspect_bag(path: Path, cfg: FurrowConfig) -> InspectReport:
    from furrow.io.rosbag import (
        STREAM_USES,
        RosbagReader,
        bag_topics,
        guarded_messages,
        locate_bag,
        open_bag,
        resolve_topics,
    )

    src = locate_bag(path)
    reader = open_bag(src)
    times: dict[str, list[int]] = {}
    try:
        topics = bag_topics(reader)
        for t in topics:
            times[t] = []
        for conn, bag_t, _ in guarded_messages(reader.messages(), src.bag):
            times[conn.topic].append(bag_t)
    finally:
        reader.close()

    res = resolve_topics(src.bag, topics, cfg.sensors.topics)
    error: FurrowError | None = None
    run: Run | None = None
    try:
        run = RosbagReader().read(path, cfg)[0]
    except FurrowError as err:
        error = err
    used = {t: s for s, t in res.topics.items()}
    rows: list[InspectRow] = []
    for topic in sorted(topics):
        stream = used.get(topic, "")
        rows.append(
            InspectRow(
                stream=stream,
                topic=topic,
                msgtype=topics[topic] or "(mixed types)",
                use=STREAM_USES.get(stream, "not used") if stream else "not used",
                **stream_stats(times[topic]),  # type: ignore[arg-type]
            )
        )
    notes = list(res.notes)
    if run is not None:
        if run.stereo is not None:
            notes.append(f"stereo: {len(run.stereo)} pairs matched by header stamp")
        if run.ground_truth is not None and src.ground_truth is not None:
            gt_stats = stream_stats(run.ground_truth.t_ns)
            rows.append(
                InspectRow(
                    stream="ground_truth",
                    topic=src.ground_truth.name,
                    msgtype="CSV",
                    use=_RUN_STREAM_USES["ground_truth"],
                    **gt_stats,  # type: ignore[arg-type]
                )
            )
        for topic, n in run.metadata.get("duplicates_dropped", {}).items():
            notes.append(f"{topic}: {n} duplicated messages dropped")
    return InspectReport(path=path, kind=src.kind, rows=rows, notes=notes, error=error)


def render_table(report: InspectReport) -> Any:
    """The report as a rich Table (rich is imported here, only when a table is drawn).

    Each topic cell holds the topic and, below it, the message type without ``/msg/``
    (``sensor_msgs/Imu``); names fold rather than being cut when the terminal is narrow.
    """
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    def num(x: float, fmt: str) -> str:
        return "-" if not math.isfinite(x) else format(x, fmt)

    title = f"{report.path} ({report.kind}" + (f", {report.runs} runs)" if report.runs > 1 else ")")
    table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    for name, justify, wrap in (
        ("stream", "left", True),
        ("topic / source  [type]", "left", True),
        ("count", "right", False),
        ("span\ns", "right", False),
        ("rate\nHz", "right", False),
        (f"gaps\n>{GAP_FACTOR:g}T", "right", False),
        ("max\ngap s", "right", False),
        ("furrow uses it for", "left", True),
    ):
        table.add_column(name, justify=justify, no_wrap=not wrap, overflow="fold")  # type: ignore[arg-type]
    for r in report.rows:
        table.add_row(
            r.stream or "-",
            f"{r.topic}\n[dim]{escape(r.msgtype.replace('/msg/', '/'))}[/dim]",
            str(r.count),
            num(r.duration_s, ".1f"),
            num(r.rate_hz, ".2f"),
            str(r.gaps),
            num(r.max_gap_s, ".3f"),
            r.use,
            style=None if r.stream else "dim",
        )
    if report.notes:
        table.caption = "; ".join(report.notes)
        table.caption_justify = "left"
    return table
