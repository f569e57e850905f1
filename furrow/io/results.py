"""A ``furrow run`` output folder read back: :func:`load` gives :class:`Results` (the notebook
API's ``furrow.load``; ``furrow.run`` in :mod:`furrow.jobs.results` returns the same), and the
MCAP export reads the folder through it (furrow.mapping.mcap).

    import furrow
    res = furrow.load("out/mixed")
    res.states[["t_ns", "travel_reduction", "travel_reduction_std"]]
    res.metrics["truth"]["ate_fused_m"]
    with res.raster("class") as src: ...      # rasterio, opened on demand

Names follow the CLI's (``furrow run RUN --out OUT --model M --config C``); there is no second
way to do the same thing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import pandas as pd

from furrow.config import FurrowConfig, load_config
from furrow.errors import ReaderError
from furrow.io.trajectory import Trajectory, read_tum

__all__ = ["PATHS", "Results", "load"]

_NEEDED = ("metrics.json", "states.csv", "trajectory_tum.txt")
PATHS = {"fused": "trajectory_tum.txt", "vo": "vo_tum.txt", "wheel": "wheel_tum.txt"}
PATHS["reference"] = "reference_tum.txt"


@dataclass(frozen=True)
class Results:
    """A ``furrow run`` output folder, read lazily: each table is read on first use.

    ``trajectory`` the fused path (t_ns, x_m, y_m, z_m, qw, qx, qy, qz; world frame, m);
    ``paths`` every path the folder has by name (fused, vo, wheel, reference), same columns;
    ``states`` states.csv (one row per keyframe); ``patches`` patches.csv (one row per patch);
    ``metrics`` metrics.json as a dict; ``config`` the resolved config; ``rasters`` the
    GeoTIFF layer files by name (class, confidence, rgb, dem, slip, fr), opened with
    :meth:`raster`.
    """

    out_dir: Path
    files: dict[str, Path] = field(default_factory=dict, compare=False)

    @cached_property
    def metrics(self) -> dict[str, Any]:
        p = self.out_dir / "metrics.json"
        try:
            return json.loads(p.read_text())
        except ValueError as err:
            raise ReaderError(f"{p}: not valid JSON ({err}); run `furrow run` again") from None

    @cached_property
    def config(self) -> FurrowConfig:
        p = self.out_dir / "config.yaml"
        return load_config(p) if p.is_file() else FurrowConfig()

    @cached_property
    def states(self) -> pd.DataFrame:
        return pd.read_csv(self.out_dir / "states.csv")

    @cached_property
    def patches(self) -> pd.DataFrame:
        p = self.out_dir / "patches.csv"
        return pd.read_csv(p) if p.is_file() else pd.DataFrame()

    @cached_property
    def tracks(self) -> dict[str, Trajectory]:
        """Every path the folder has (:data:`PATHS`) as a Trajectory, by name."""
        return {
            name: read_tum(self.out_dir / file)
            for name, file in PATHS.items()
            if (self.out_dir / file).is_file()
        }

    @cached_property
    def paths(self) -> dict[str, pd.DataFrame]:
        out = {}
        for name, tr in self.tracks.items():
            df = pd.DataFrame(tr.position_xyz_m, columns=["x_m", "y_m", "z_m"])
            df[["qw", "qx", "qy", "qz"]] = tr.quat_wxyz
            df.insert(0, "t_ns", tr.t_ns)
            out[name] = df
        return out

    @property
    def trajectory(self) -> pd.DataFrame:
        return self.paths["fused"]

    @cached_property
    def rasters(self) -> dict[str, Path]:
        return {p.stem[len("map_") :]: p for p in sorted(self.out_dir.glob("map_*.tif"))}

    def raster(self, name: str):
        """The layer ``name`` (``class``, ``confidence``, ...) opened with rasterio (use it in
        a ``with`` block).

        Raises:
            ReaderError: the folder has no such layer.
        """
        import rasterio

        if name not in self.rasters:
            have = ", ".join(self.rasters) or "none (the far-range map was off or had no stereo)"
            raise ReaderError(f"{self.out_dir}: no raster layer {name!r}; it has {have}")
        return rasterio.open(self.rasters[name])


def load(out_dir: str | Path) -> Results:
    """The output folder of ``furrow run`` as :class:`Results`.

    Raises:
        ReaderError: ``out_dir`` is not a ``furrow run`` output folder.
    """
    d = Path(out_dir)
    missing = [f for f in _NEEDED if not (d / f).is_file()]
    if not d.is_dir() or missing:
        raise ReaderError(
            f"{d}: not a furrow run output (no {', '.join(missing) or 'folder'}); give the "
            "folder that `furrow run --out` wrote"
        )
    return Results(d, {p.name: p for p in sorted(d.iterdir()) if p.is_file()})
