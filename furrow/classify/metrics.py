"""Moved to :mod:`furrow.metrics.classifier`; this name stays importable."""

from furrow.metrics.classifier import *  # noqa: F403
from furrow.metrics.classifier import __all__  # noqa: F401
