"""furrow: offline state estimation and terrain mapping for agricultural ground vehicles.

The method follows Reina, Milella and Galati, *Terrain assessment for precision agriculture
using vehicle dynamic modelling*, rebuilt around a GTSAM factor graph with wheel slip as a
latent variable.
"""

from furrow.errors import FurrowError

__version__ = "0.1.0"
__all__ = ["FurrowError", "Results", "__version__", "load", "run"]


def __getattr__(name: str):
    """The notebook API, ``furrow.run(...)`` and ``furrow.load(out_dir)``
    (:mod:`furrow.jobs.results`), imported on first use so that ``import furrow`` stays light
    and nothing below the jobs pulls them in (tests/test_layers.py: FACADE)."""
    if name in ("run", "load", "Results"):
        from furrow.jobs import results

        return getattr(results, name)
    raise AttributeError(f"module 'furrow' has no attribute {name!r}")
