"""Moved to :mod:`furrow.metrics.trajectory` (the metrics sit below the graph); this name stays
importable for code above the pipeline layer. Code in graph, features or classify imports
:mod:`furrow.metrics.trajectory` itself."""

from furrow.metrics.trajectory import *  # noqa: F403
from furrow.metrics.trajectory import __all__  # noqa: F401
