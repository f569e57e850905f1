"""Errors of the far-range map."""

from __future__ import annotations

from furrow.errors import DataError

__all__ = ["FarRangeError"]


class FarRangeError(DataError):
    """A far-range map cannot be made from this run (no stereo, nothing to learn from)."""
