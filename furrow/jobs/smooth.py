"""``furrow smooth RUN --out DIR``: the factor graph of one log, smoothed, written to a folder.

The graph itself (:func:`furrow.graph.smooth_run`) does no file I/O; this job reads the log,
runs stereo VO when it has stereo, smooths and writes ``trajectory_tum.txt``, ``states.csv``,
``wheel_tum.txt``, ``vo_tum.txt`` (with VO), ``config.yaml`` and ``smooth_metrics.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from furrow.config import FurrowConfig, dump_config
from furrow.graph.api import evaluate_against_truth, smooth_run
from furrow.graph.result import SmoothedRun

__all__ = ["SmoothReport", "smooth_to_folder"]


@dataclass
class SmoothReport:
    """What ``furrow smooth`` produced: the result, the files written and the figures."""

    result: SmoothedRun
    out_dir: Path
    files: dict[str, Path]
    metrics: dict[str, Any] = field(default_factory=dict)


def smooth_to_folder(
    run_path: str | Path, out_dir: str | Path, config: FurrowConfig | None = None
) -> SmoothReport:
    """Read the log at ``run_path``, run stereo VO when it has stereo (and ``graph.use_vo``),
    smooth with VO, GNSS or both as the log allows, and write into ``out_dir``:
    ``trajectory_tum.txt``, ``states.csv``, ``wheel_tum.txt``, ``vo_tum.txt`` (with VO),
    ``config.yaml`` and ``smooth_metrics.json``.

    Raises:
        ReaderError: the log cannot be read. DataError / EstimationError: see smooth_run.
        WriterError: the folder cannot be written.
    """
    from furrow.config import with_input_preset
    from furrow.io import detect_reader, read_run
    from furrow.io.atomic import atomic_output_dir, atomic_write_text
    from furrow.io.trajectory import write_json

    cfg = config or FurrowConfig()
    if Path(run_path).exists():  # the input's own rig (the KITTI camera) where cfg sets none
        cfg = with_input_preset(cfg, detect_reader(Path(run_path)).name)[0]
    run = read_run(run_path, cfg)
    from furrow.estimation.vo import vo_of_run

    result = smooth_run(run, cfg, vo_of_run(run, cfg))
    metrics: dict[str, Any] = {
        "run": run.name,
        "keyframes": len(result),
        "smoother": result.smoother,
        "travel_reduction": result.travel_reduction,
        "travel_reduction_std": result.travel_reduction_std,
        "travel_reduction_std_stat": result.travel_reduction_std_stat,
        "travel_reduction_std_sys": result.travel_reduction_std_sys,
        "calibrated": bool(cfg.calibration.calibrated),
        "slip_mean": float(np.mean(result.slip)),
        "stats": {k: v for k, v in result.stats.items() if isinstance(v, int | float | str)},
        **evaluate_against_truth(result, run),
    }
    metrics.update(result.noted_stats())  # the receiver class, the orientation's sigma
    if not np.isfinite(result.travel_reduction):  # VO-only graph: no wheel travel, no slip
        for name in [k for k in metrics if k.startswith(("travel_reduction", "slip_mean"))]:
            del metrics[name]
    out = Path(out_dir)
    with atomic_output_dir(out) as tmp:
        files = result.write(tmp)
        atomic_write_text(tmp / "config.yaml", dump_config(cfg))
        write_json(tmp / "smooth_metrics.json", metrics)
        names = {k: out / p.name for k, p in files.items()}
        names["config"] = out / "config.yaml"
        names["metrics"] = out / "smooth_metrics.json"
    return SmoothReport(result, out, names, metrics)
