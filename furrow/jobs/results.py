"""The notebook API: ``furrow.run(...)`` runs the main job and ``furrow.load(out_dir)`` reads
an output folder back (:mod:`furrow.io.results`), both giving :class:`Results`.

    import furrow
    res = furrow.load("out/mixed")
    res.states[["t_ns", "travel_reduction", "travel_reduction_std"]]
    res.metrics["truth"]["ate_fused_m"]
    with res.raster("class") as src: ...      # rasterio, opened on demand

Names follow the CLI's (``furrow run RUN --out OUT --model M --config C``); ``run`` is the main
job itself and returns what ``load`` reads.
"""

from __future__ import annotations

from pathlib import Path

from furrow.config import FurrowConfig, load_config
from furrow.io.results import Results, load

__all__ = ["Results", "load", "run"]


def run(
    run: str | Path,
    out: str | Path,
    model: str | Path | None = None,
    config: FurrowConfig | str | Path | list[str | Path] | None = None,
) -> Results:
    """The main job (``furrow run RUN --out OUT [--model M] [--config C ...]``) on the log at
    ``run``; returns the output folder as :class:`Results` (what :func:`load` gives).

    ``config`` is a FurrowConfig, or YAML files merged in order over the defaults."""
    from furrow.jobs.run import run_pipeline

    cfg = config if isinstance(config, FurrowConfig) else load_config(config)
    res = run_pipeline(run, out, cfg, model)
    return Results(res.out_dir, dict(res.files))
