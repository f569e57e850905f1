"""furrow's error hierarchy.

Every error a user can cause (bad input file, bad config, missing topic, inconsistent data)
is a :class:`FurrowError`. Messages are one line: they name the file, topic or field at fault
and say what to do about it. The CLI prints the message and exits with code 1; ``--debug``
shows the traceback.
"""

from __future__ import annotations

__all__ = [
    "ClassifierError",
    "ConfigError",
    "DataError",
    "EstimationError",
    "FarRangeError",
    "FurrowError",
    "NoPatchError",
    "ReaderError",
    "UnusableRunError",
    "WriterError",
]


class FurrowError(Exception):
    """Root of every error furrow raises on purpose."""


class ConfigError(FurrowError):
    """A configuration file or value is invalid."""


class ReaderError(FurrowError):
    """An input log or dataset cannot be read (missing, corrupt, wrong topics or types)."""


class WriterError(FurrowError):
    """An output cannot be written."""


class DataError(FurrowError):
    """A data stream is inconsistent: NaN samples, bad shapes, time going backwards, empty."""


class NoPatchError(DataError):
    """A run gives no patch (it travels less than one patch and has no time window)."""


class UnusableRunError(DataError):
    """A run was read but cannot serve a multi-run command; ``reason`` is a short category
    (``"no label"``, ``"no proprio features"``) that summaries count."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


class FarRangeError(DataError):
    """A far-range map cannot be made from this run (no stereo, nothing to learn from)."""


class EstimationError(FurrowError):
    """An estimator cannot produce a result from the data it was given."""


class ClassifierError(FurrowError):
    """A terrain model is missing, corrupt, or does not match the data."""
