"""``furrow simulate``: a synthetic field run written as a ROS2 bag plus its ground truth.

:func:`simulate` writes the run that :func:`furrow.sim.simulate.build_run` makes in memory:

    DIR/run.mcap          IMU, wheel joint states (omega, current), GNSS fix, stereo images
                          (CompressedImage PNG or JPEG) and camera info
    DIR/ground_truth.csv  per IMU sample: t_ns, pose x y z qw qx qy qz (T_world_body), slip
                          (= travel_reduction), label, speed (m/s), roll pitch yaw (rad),
                          F1..F4 (N), f_r, T1..T4 (N m), a_z (m/s^2, quarter-vehicle body
                          acceleration), distance (m), omega1..omega4 (true wheel rates,
                          rad/s), travel_reduction (ASABE S296: 1 - V /
                          (mean_i omega_i r0_side(i))), slip_eq22 (paper Eq. 22: 1 - V /
                          (mean_i omega_i r)); at standstill both are the model's limit
                          (undefined physically)
    DIR/sim_truth.json    what the simulator did that the estimator's config does not know
                          (:class:`~furrow.sim.simulate.SimTruth`): rolling radii r0 per
                          side, the stereo rig's true baseline and disparity offset, the
                          drivetrain loss parameters
    DIR/ground_truth_tum.txt  the same poses as a TUM trajectory (t x y z qx qy qz qw)
    DIR/label_map.npz     the truth raster of the ground the camera can see (the route's
                          bounding box + 25 m, 5 cm cells), all indexed [ix, iy] (x east
                          first): labels (uint8 class index, parcels included), height_m
                          (float32 rendered ground height z, m, at each cell centre: check a
                          DEM against it), class_names, cell_size_m, origin_xy_m = world x, y
                          of the centre of cell [0, 0]
    DIR/route.yaml        the resolved route (catalogue inline), loadable by load_route

The ground truth is byte-identical for the same seed whatever the image settings (see
:mod:`furrow.sim.simulate`).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from furrow.config import FurrowConfig
from furrow.errors import ConfigError
from furrow.sim.catalogue import Catalogue
from furrow.sim.route import Route
from furrow.sim.simulate import SimulatedRun, build_run

__all__ = ["SIM_TRUTH_FILE", "SimResult", "parse_resolution", "simulate"]

log = logging.getLogger(__name__)

TUM_FILE = "ground_truth_tum.txt"
SIM_TRUTH_FILE = "sim_truth.json"


def parse_resolution(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480).

    Raises:
        ConfigError: not WIDTHxHEIGHT with positive integers.
    """
    parts = str(text).lower().replace(" ", "").split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise ConfigError(f"resolution {text!r}: give WIDTHxHEIGHT, e.g. 640x480") from None
    if w <= 0 or h <= 0:
        raise ConfigError(f"resolution {text!r}: width and height must be positive")
    return w, h


@dataclass(frozen=True)
class SimResult:
    """What :func:`simulate` wrote."""

    out_dir: Path
    bag: Path
    ground_truth: Path
    ground_truth_tum: Path
    sim_truth: Path
    label_map: Path
    route_file: Path
    route: str
    seed: int
    duration_s: float
    distance_m: float
    n_frames: int
    classes: list[str]

    def summary(self) -> str:
        """One line for the CLI."""
        return (
            f"{self.route} (seed {self.seed}): {self.duration_s:.1f} s, {self.distance_m:.1f} m "
            f"on {', '.join(self.classes)}; {self.n_frames} stereo pairs -> {self.out_dir}"
        )


def _route_yaml(sim: SimulatedRun, seed: int, duration_s: float | None) -> str:
    data = sim.route.model_dump(mode="json")
    if not data["parcels"]:
        del data["parcels"]  # a route without parcels writes the route.yaml of before
    data["catalogue"] = sim.catalogue.model_dump(mode="json")
    dur = f" --duration {duration_s:g}" if duration_s is not None else ""
    what = f"route {sim.route.name}, seed {seed}{dur.replace(' --', ', ')}"
    head = (
        f"# written by furrow simulate ({what})\n"
        f"# reproduce: furrow simulate route.yaml --seed {seed}{dur} --out DIR\n"
    )
    return head + yaml.safe_dump(data, sort_keys=False)


def simulate(
    route: str | Path | dict[str, Any] | Route,
    seed: int,
    out_dir: str | Path,
    duration_s: float | None = None,
    resolution: tuple[int, int] = (640, 480),
    images: bool = True,
    image_format: Literal["png", "jpeg"] = "png",
    config: FurrowConfig | None = None,
    catalogue: str | Path | dict[str, Any] | Catalogue | None = None,
) -> SimResult:
    """Simulate ``route`` with ``seed`` and write ``out_dir`` (see the module docstring).

    The folder is built beside its target and moved into place when complete, so a failure
    never leaves a half-written run (an existing folder is replaced). Arguments as
    :func:`build_run`; ``image_format`` is the CompressedImage encoding.

    Raises:
        ConfigError: bad route, catalogue or options.
        WriterError: the bag cannot be written.
    """
    from furrow.io.atomic import atomic_output_dir
    from furrow.io.bagwriter import write_run
    from furrow.io.ground_truth import GROUND_TRUTH_FILE
    from furrow.io.trajectory import Trajectory, write_tum

    if image_format not in ("png", "jpeg"):
        raise ConfigError(f"image format {image_format!r}: use png or jpeg")
    sim = build_run(route, seed, duration_s, resolution, images, config, catalogue)
    out = Path(out_dir)
    with atomic_output_dir(out) as tmp:
        lm = sim.label_map()
        np.savez_compressed(tmp / "label_map.npz", **lm)
        (tmp / "route.yaml").write_text(_route_yaml(sim, seed, duration_s))
        gt = sim.run.ground_truth
        write_tum(tmp / TUM_FILE, Trajectory(gt.t_ns, gt.position_xyz_m, gt.quat_wxyz))
        # inside the atomic output folder: a plain write, as route.yaml's
        (tmp / SIM_TRUTH_FILE).write_text(json.dumps(sim.truth.to_dict(), indent=1) + "\n")
        write_run(
            sim.run, tmp / "run.mcap", fmt="mcap", config=sim.config, image_format=image_format
        )
    m = sim.motion
    dist = float(sim.run.ground_truth.extra["distance"][-1])
    n_frames = len(sim.run.stereo) if sim.run.stereo is not None else 0
    log.info(
        "simulated %s seed %d: %.1f s, %d stereo pairs", sim.route.name, seed, m.t_s[-1], n_frames
    )
    return SimResult(
        out_dir=out,
        bag=out / "run.mcap",
        ground_truth=out / GROUND_TRUTH_FILE,
        ground_truth_tum=out / TUM_FILE,
        sim_truth=out / SIM_TRUTH_FILE,
        label_map=out / "label_map.npz",
        route_file=out / "route.yaml",
        route=sim.route.name,
        seed=int(seed),
        duration_s=float(m.t_s[-1]),
        distance_m=dist,
        n_frames=n_frames,
        classes=list(sim.run.metadata["classes"]),
    )
