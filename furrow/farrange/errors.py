"""Errors of the far-range map (defined with the others in :mod:`furrow.errors`)."""

from __future__ import annotations

from furrow.errors import FarRangeError

__all__ = ["FarRangeError"]
