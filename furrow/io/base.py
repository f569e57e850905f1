"""The reader protocol and helpers shared by furrow's readers."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from furrow.config import FurrowConfig
from furrow.streams import Run

__all__ = ["Reader"]


class Reader(Protocol):
    """A reader turns one input path into one or more Runs."""

    name: str

    def can_read(self, path: Path) -> bool:
        """True when ``path`` looks like this reader's layout (cheap: names, not contents)."""
        ...

    def read(self, path: Path, config: FurrowConfig) -> list[Run]:
        """Read every run under ``path``.

        Raises:
            ReaderError: missing, corrupt or incomplete input, naming the file and the fix.
            DataError: a stream that fails validation.
        """
        ...
