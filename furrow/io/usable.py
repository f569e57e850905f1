"""Which runs of a multi-run command can serve, and why the others were skipped.

``furrow train``, ``furrow eval classifier``, ``furrow study slip``, ``furrow study
localisation`` and ``furrow batch`` take many runs; one that cannot serve (unreadable, no
patch, no label, a modality missing for the requested features) is skipped with one warning
line instead of stopping the command, and the command's summary and outputs carry
:meth:`RunUsage.summary_line` (``"46 of 68 runs used; 22 skipped (no patch 20, unreadable
2)"``). With ``strict`` the first unusable run's error is raised instead. The command fails,
with one line, only when no run is left (:meth:`RunUsage.require_some`).

This module sits in io, below the jobs and the studies that both use it (it imports only
:mod:`furrow.errors`), so every layer above can use it.
"""

from __future__ import annotations

import csv
import io
import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from furrow.errors import (
    DataError,
    FurrowError,
    NoPatchError,
    ReaderError,
    UnusableRunError,
)

__all__ = ["RunUsage", "SkippedRun", "skip_reason"]

log = logging.getLogger(__name__)

T = TypeVar("T")


def skip_reason(err: FurrowError) -> str:
    """The short category of an error that makes a run unusable, for the summary's counts:
    ``unreadable`` (cannot be read, or its streams fail validation), ``no patch``, the
    ``reason`` of an :class:`UnusableRunError` (``no label``, ``no proprio features``), else
    ``failed``."""
    if isinstance(err, UnusableRunError):
        return err.reason
    if isinstance(err, NoPatchError):
        return "no patch"
    if isinstance(err, ReaderError | DataError):
        return "unreadable"
    return "failed"


@dataclass(frozen=True)
class SkippedRun:
    """A run left out: its name (or input path), the reason's category and the full
    one-line message."""

    run: str
    reason: str
    message: str


@dataclass
class RunUsage:
    """The runs a multi-run command used and the ones it skipped, in input order.

    ``strict``: :meth:`attempt` raises the first error instead of skipping.
    """

    strict: bool = False
    used: list[str] = field(default_factory=list)
    skipped: list[SkippedRun] = field(default_factory=list)

    @property
    def n_total(self) -> int:
        return len(self.used) + len(self.skipped)

    def use(self, run: str) -> None:
        """Record ``run`` as used."""
        self.used.append(run)

    def skip(self, run: str, err: FurrowError) -> None:
        """Record ``run`` as skipped for ``err`` and log one warning line naming it; with
        ``strict``, raise ``err`` instead.

        Raises:
            FurrowError: ``err``, when ``strict``.
        """
        if self.strict:
            raise err
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        self.skipped.append(SkippedRun(run, skip_reason(err), msg))
        if run in msg:
            log.warning("skipped: %s", msg)
        else:
            log.warning("skipped run %s: %s", run, msg)

    def attempt(self, run: str, fn: Callable[[], T]) -> T | None:
        """``fn()``, or None when it raises a FurrowError (the run is then skipped, see
        :meth:`skip`). The run is not recorded as used: call :meth:`use` once it served."""
        try:
            return fn()
        except FurrowError as err:
            self.skip(run, err)
            return None

    def reason_counts(self) -> dict[str, int]:
        """Skipped runs per reason, most frequent first (ties by name)."""
        c = Counter(s.reason for s in self.skipped)
        return dict(sorted(c.items(), key=lambda kv: (-kv[1], kv[0])))

    def summary_line(self) -> str:
        """``"N of M runs used; K skipped (reason count, ...)"``, or ``"; none skipped"``."""
        head = f"{len(self.used)} of {self.n_total} runs used"
        if not self.skipped:
            return f"{head}; none skipped"
        reasons = ", ".join(f"{r} {n}" for r, n in self.reason_counts().items())
        return f"{head}; {len(self.skipped)} skipped ({reasons})"

    def require_some(self, what: str) -> None:
        """Raise when no run was used.

        Raises:
            FurrowError: no usable run, naming the reasons (``what``: the command).
        """
        if not self.used:
            first = ""
            if self.skipped:
                first = f"; first: {self.skipped[0].run}: {self.skipped[0].message}"
            raise FurrowError(f"{what}: no usable run ({self.summary_line()}){first}")

    def rows(self) -> list[dict[str, str]]:
        """One dict per run: ``run``, ``status`` (used / skipped), ``reason``, ``message``."""
        out = [{"run": r, "status": "used", "reason": "", "message": ""} for r in self.used]
        out += [
            {"run": s.run, "status": "skipped", "reason": s.reason, "message": s.message}
            for s in self.skipped
        ]
        return out

    def to_csv(self) -> str:
        """CSV text: one row per run (``run, status, reason, message``; status ``used`` or
        ``skipped``) and a last row with status ``summary`` holding :meth:`summary_line`."""
        buf = io.StringIO()
        w = csv.DictWriter(buf, ["run", "status", "reason", "message"], lineterminator="\n")
        w.writeheader()
        w.writerows(self.rows())
        w.writerow({"run": "", "status": "summary", "reason": "", "message": self.summary_line()})
        return buf.getvalue()

    def to_markdown(self) -> str:
        """The summary line and one bullet per skipped run with its message."""
        lines = [f"Runs: {self.summary_line()}."]
        lines += [f"- skipped {s.run}: {s.message}" for s in self.skipped]
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict[str, object]:
        """JSON-ready: the summary line, the used runs and the skipped ones with reasons."""
        return {
            "summary": self.summary_line(),
            "used": list(self.used),
            "skipped": [
                {"run": s.run, "reason": s.reason, "message": s.message} for s in self.skipped
            ],
        }

    def merge(self, other: RunUsage) -> None:
        """Append ``other``'s runs (e.g. the test runs of a holdout) to these."""
        self.used += other.used
        self.skipped += other.skipped
