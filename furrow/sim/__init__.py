"""Synthetic field runs: terrain catalogue, routes, vehicle and sensor models, stereo renderer.

Public API:

- :func:`build_run` makes a run in memory (its hidden parameters in :class:`SimTruth`,
  ``SimulatedRun.truth``); the job :func:`furrow.jobs.simulate.simulate` (route, seed,
  out_dir, ...) writes the same run as ``run.mcap``, ``ground_truth.csv``,
  ``sim_truth.json``, ``label_map.npz`` and ``route.yaml`` (``furrow simulate``).
- :func:`load_route` / :data:`ROUTE_PRESETS`; :func:`load_catalogue` / :func:`default_catalogue`.
- :class:`SimSettings`: sensor rates and noise, and the realism effects (a route's
  ``settings:``; ``realism: false`` turns them all off).
"""

from furrow.sim.catalogue import Catalogue, TerrainClass, default_catalogue, load_catalogue
from furrow.sim.route import ROUTE_PRESETS, Parcel, Route, Segment, Stop, Undulation, load_route
from furrow.sim.settings import SimSettings
from furrow.sim.simulate import SimTruth, SimulatedRun, build_run

__all__ = [
    "ROUTE_PRESETS",
    "Catalogue",
    "Parcel",
    "Route",
    "Segment",
    "SimSettings",
    "SimTruth",
    "SimulatedRun",
    "Stop",
    "TerrainClass",
    "Undulation",
    "build_run",
    "default_catalogue",
    "load_catalogue",
    "load_route",
]
