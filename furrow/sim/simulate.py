"""A synthetic field run in memory, the core of ``furrow simulate``.

:func:`build_run` makes the run: a :class:`~furrow.streams.Run` whose stereo pairs are rendered
on demand (so memory stays flat), the simulator's hidden parameters (:class:`SimTruth`) and the
truth raster of the ground the camera can see (:meth:`SimulatedRun.label_map`). The job that
writes it as a ROS2 bag plus its ground truth is :func:`furrow.jobs.simulate.simulate`.

Everything is deterministic per seed (:mod:`furrow.sim.seeding`: one random stream per
component and class), so the ground truth is byte-identical for the same seed whatever the
image settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from furrow.config import FurrowConfig, StereoCalibrationConfig
from furrow.errors import ConfigError
from furrow.sim.catalogue import Catalogue, load_catalogue
from furrow.sim.route import Route, centreline, load_route, speed_profile
from furrow.sim.seeding import stream
from furrow.sim.sensors import gnss_fixes, imu_samples, stereo_calibration, wheel_samples
from furrow.sim.settings import SimSettings
from furrow.sim.terrain import Terrain
from furrow.sim.vehicle import RollingRadius, VehicleMotion, drive, rotation_rpy
from furrow.streams import GroundTruth, Run, StereoSequence

__all__ = [
    "SimTruth",
    "SimulatedRun",
    "build_run",
]


T0_NS = 1_600_000_000_000_000_000
"""Epoch of simulated logs (2020-09-13T12:26:40Z), as a real log would have one."""
CAMERA_OFFSET_S = 0.005
LABEL_MAP_CELL_M = 0.05
XB3_WIDTH_PX = 1280
"""Full width of the simulated Bumblebee XB3 (the disparity offset's setting is at it)."""


@dataclass(frozen=True)
class SimTruth:
    """The simulator's hidden parameters of one run (issue 14), as in ``sim_truth.json``.

    Radii in m: ``r_undeformed_m`` (the config's ``vehicle.wheel_radius_m``), ``r0_left_m``,
    ``r0_right_m`` (zero-condition rolling radius per side: static load, hard level ground);
    each wheel's r_eff = r0_side / (1 - drop) (1 - drop F_z / static_load_n) + ratio z (F_z /
    static_load_n), with ``rolling_radius_drop_frac``, ``sinkage_radius_ratio`` and the
    class's sinkage z (:class:`furrow.sim.vehicle.RollingRadius`);
    stereo rig: ``baseline_nominal_m`` (in the bag's CameraInfo), ``baseline_true_m`` (what
    the renderer used), ``baseline_error_frac``, ``disparity_offset_px`` (rendered disparity
    minus fx B_true / Z, px of the bag's images, ``image_width_px`` wide: the setting scaled
    from the XB3's 1280 px); ``track_m`` (the wheels' track, as the config's); drivetrain loss
    current per side (left, right): ``drivetrain_noload_current_a`` (I_0, A) and
    ``drivetrain_viscous_a_per_rad_s`` (c_v), smoothed by tanh(omega /
    ``drivetrain_smoothing_rad_s``), zero when off; ``realism``: which effects were on.
    """

    r_undeformed_m: float
    r0_left_m: float
    r0_right_m: float
    rolling_radius_drop_frac: float
    sinkage_radius_ratio: float
    static_load_n: float
    baseline_nominal_m: float
    baseline_true_m: float
    baseline_error_frac: float
    disparity_offset_px: float
    image_width_px: int
    track_m: float
    drivetrain_noload_current_a: tuple[float, float]
    drivetrain_viscous_a_per_rad_s: tuple[float, float]
    drivetrain_smoothing_rad_s: float
    realism: dict[str, bool]

    @classmethod
    def of(
        cls,
        settings: SimSettings,
        radius: RollingRadius,
        baseline_nominal_m: float,
        image_width_px: int,
        track_m: float,
    ) -> SimTruth:
        """The truth of a run simulated with ``settings`` and the rolling-radius model
        ``radius``, the rig's nominal baseline (m), the images' width (px) and the vehicle's
        track (m)."""
        rig = settings.stereo_rig_error_on
        frac = settings.baseline_error_frac if rig else 0.0
        losses = settings.drivetrain_losses_on
        zero = (0.0, 0.0)
        return cls(
            r_undeformed_m=float(radius.r_undeformed_m),
            r0_left_m=float(radius.r0_left_m),
            r0_right_m=float(radius.r0_right_m),
            rolling_radius_drop_frac=float(radius.drop_frac),
            sinkage_radius_ratio=float(radius.sinkage_ratio),
            static_load_n=float(radius.static_load_n),
            baseline_nominal_m=float(baseline_nominal_m),
            baseline_true_m=float(baseline_nominal_m * (1.0 + frac)),
            baseline_error_frac=float(frac),
            disparity_offset_px=float(
                settings.disparity_offset_px * image_width_px / XB3_WIDTH_PX if rig else 0.0
            ),
            image_width_px=int(image_width_px),
            track_m=float(track_m),
            drivetrain_noload_current_a=tuple(
                map(float, settings.drivetrain_noload_current_a if losses else zero)
            ),
            drivetrain_viscous_a_per_rad_s=tuple(
                map(float, settings.drivetrain_viscous_a_per_rad_s if losses else zero)
            ),
            drivetrain_smoothing_rad_s=float(settings.drivetrain_smoothing_rad_s),
            realism={
                "rolling_radius": settings.rolling_radius_on,
                "stereo_rig_error": rig,
                "drivetrain_losses": losses,
                "skid_steer": settings.skid_steer_on,
            },
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready mapping (json writes the tuples as lists)."""
        from dataclasses import asdict

        return asdict(self)


def rolling_radius_model(settings: SimSettings, r_m: float, weight_n: float) -> RollingRadius:
    """The tyres' rolling-radius model of ``settings`` for the undeformed radius ``r_m`` and
    the vehicle's weight ``weight_n`` (N; the static load of r0 is a quarter of it)."""
    if not settings.rolling_radius_on:
        return RollingRadius.off(r_m, weight_n / 4.0)
    return RollingRadius.from_fractions(
        r_m,
        settings.rolling_radius_drop_frac,
        settings.rolling_radius_side_diff_frac,
        settings.sinkage_radius_ratio,
        weight_n / 4.0,
    )


@dataclass
class SimulatedRun:
    """A simulated run in memory: the Run, and the models behind it (for tests and tools)."""

    run: Run
    route: Route
    catalogue: Catalogue
    terrain: Terrain
    motion: VehicleMotion
    config: FurrowConfig
    renderer: Any = None  # furrow.sim.render.StereoRenderer when images are on
    camera_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    truth: SimTruth | None = None  # the hidden parameters (sim_truth.json)

    def label_map(self) -> dict[str, np.ndarray]:
        """The ground's class per cell (see :meth:`furrow.sim.terrain.Terrain.label_map`)."""
        return self.terrain.label_map(LABEL_MAP_CELL_M)

    def T_world_body(self, t_s: float) -> np.ndarray:  # noqa: N802
        """4x4 true body pose at time ``t_s`` (s from the run start; linear interpolation)."""
        m = self.motion
        pos = [np.interp(t_s, m.t_s, m.position_m[:, i]) for i in range(3)]
        rpy = np.array([[np.interp(t_s, m.t_s, m.rpy_rad[:, i]) for i in range(3)]])
        T = np.eye(4)
        T[:3, :3] = rotation_rpy(rpy)[0]
        T[:3, 3] = pos
        return T


class _Prefetching:
    """``load(i)`` for a StereoSequence that, having rendered pair i, starts rendering pair
    i + 1 in a background thread: a consumer that encodes and writes pair i (the bag writer)
    overlaps with the rendering of the next. Each pair is a pure function of its index, so
    the order of rendering never changes a pixel."""

    def __init__(self, render: Any, n: int) -> None:
        self._render, self._n = render, n
        self._pool: Any = None
        self._next: tuple[int, Any] | None = None

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        from concurrent.futures import ThreadPoolExecutor

        ahead, self._next = self._next, None
        if ahead is not None and ahead[0] == i:
            pair = ahead[1].result()
        else:
            if ahead is not None:
                ahead[1].cancel()
            pair = self._render(i)
        if i + 1 < self._n:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="furrow-prefetch")
            self._next = (i + 1, self._pool.submit(self._render, i + 1))
        return pair


def _resolve_catalogue(route: Route, catalogue: Any) -> Catalogue:
    if catalogue is not None:
        return load_catalogue(catalogue)
    return load_catalogue(route.catalogue)


def _ground_truth(motion: VehicleMotion, names: list[str]) -> GroundTruth:
    from furrow.sim.sensors import matrix_to_quat_wxyz

    t_ns = T0_NS + np.rint(motion.t_s * 1e9).astype(np.int64)
    dist = np.concatenate(
        [
            [0.0],
            np.cumsum(0.5 * (motion.speed_m_s[1:] + motion.speed_m_s[:-1]) * np.diff(motion.t_s)),
        ]
    )
    extra: dict[str, np.ndarray] = {
        "speed": motion.speed_m_s,
        "roll": motion.rpy_rad[:, 0],
        "pitch": motion.rpy_rad[:, 1],
        "yaw": motion.rpy_rad[:, 2],
    }
    for i in range(4):
        extra[f"F{i + 1}"] = motion.loads_n[:, i]
    extra["f_r"] = motion.f_r_vehicle
    for i in range(4):
        extra[f"T{i + 1}"] = motion.torque_nm[:, i]
    extra["a_z"] = motion.az_body_m_s2
    extra["distance"] = dist
    for i in range(4):
        extra[f"omega{i + 1}"] = motion.omega_wheel_rad_s[:, i]
    extra["travel_reduction"] = motion.travel_reduction
    extra["slip_eq22"] = motion.slip_eq22
    return GroundTruth(
        t_ns=t_ns,
        position_xyz_m=motion.position_m,
        quat_wxyz=matrix_to_quat_wxyz(motion.R_world_body),
        slip=motion.travel_reduction,
        labels=np.asarray(names, dtype=object)[motion.label],
        extra=extra,
    )


def build_run(
    route: str | Path | dict[str, Any] | Route,
    seed: int = 0,
    duration_s: float | None = None,
    resolution: tuple[int, int] = (640, 480),
    images: bool = True,
    config: FurrowConfig | None = None,
    catalogue: str | Path | dict[str, Any] | Catalogue | None = None,
) -> SimulatedRun:
    """Simulate ``route`` (preset name, YAML file, mapping or Route) with ``seed``.

    ``duration_s`` cuts the drive short; ``resolution`` is the images' (width, height);
    ``images=False`` leaves the stereo stream out (proprioception, GNSS and truth only).
    ``config`` gives the vehicle and sensor extrinsics (default: Husky A200, camera at
    (0.30, 0, 0.80) m pitched 20 deg down); ``catalogue`` overrides the route's.

    Raises:
        ConfigError: unknown preset or class, bad route or catalogue, bad resolution.
    """
    r = load_route(route)
    cat = _resolve_catalogue(r, catalogue)
    width, height = (int(v) for v in resolution)
    if width < 16 or height < 16:
        raise ConfigError(f"resolution {width}x{height}: images need at least 16x16 pixels")
    if duration_s is not None and duration_s <= 0:
        raise ConfigError(f"duration {duration_s} s: give a positive duration")
    cfg = (config or FurrowConfig()).model_copy(deep=True)
    calib = stereo_calibration(width, height)
    cfg.sensors.stereo = StereoCalibrationConfig(
        fx=calib.fx,
        fy=calib.fy,
        cx=calib.cx,
        cy=calib.cy,
        baseline_m=calib.baseline_m,
        width=width,
        height=height,
    )
    settings = r.settings
    dt = 1.0 / settings.imu_rate_hz
    line = centreline(r, stream(seed, "route"))
    profile = speed_profile(r, stream(seed, "speed"), dt, duration_s)
    terrain = Terrain(r, line, cat, cfg.vehicle, seed, settings.accel_noise_std_m_s2)
    radius = rolling_radius_model(settings, cfg.vehicle.wheel_radius_m, cfg.vehicle.weight_n)
    motion = drive(
        terrain,
        line,
        profile,
        cfg.vehicle,
        seed,
        settings.lateral_friction,
        radius,
        skid_steer=settings.skid_steer_on,
    )
    sim_truth = SimTruth.of(settings, radius, calib.baseline_m, width, cfg.vehicle.track_m)
    imu = imu_samples(motion, T0_NS, cfg.sensors.R_body_imu(), settings, stream(seed, "imu"))
    wheels, _ = wheel_samples(motion, T0_NS, cfg.vehicle, settings, stream(seed, "wheels"))
    gnss = None
    if r.gnss:
        lever = np.asarray(cfg.sensors.gnss_lever_arm_m, float)
        gnss = gnss_fixes(motion, T0_NS, lever, settings, stream(seed, "gnss"))
    truth = _ground_truth(motion, terrain.class_names)
    used = [terrain.class_names[c] for c in terrain.classes_used]
    sim = SimulatedRun(
        run=Run(name="placeholder", imu=imu),  # replaced below
        route=r,
        catalogue=cat,
        terrain=terrain,
        motion=motion,
        config=cfg,
        truth=sim_truth,
    )
    stereo = None
    if images:
        from furrow.sim.render import Lighting, StereoRenderer

        lighting = Lighting.random(stream(seed, "light"), settings)
        renderer = StereoRenderer(
            terrain,
            calib,
            cfg.sensors.T_body_cam(),
            lighting,
            seed,
            settings.image_noise_dn,
            baseline_m=sim_truth.baseline_true_m,
            disparity_offset_px=sim_truth.disparity_offset_px,
            settings=settings,
            frame_period_s=1.0 / settings.camera_rate_hz,
        )
        t_end = float(motion.t_s[-1])
        cam_t = np.arange(CAMERA_OFFSET_S, t_end, 1.0 / settings.camera_rate_hz)
        sim.renderer, sim.camera_t_s = renderer, cam_t

        def render(i: int) -> tuple[np.ndarray, np.ndarray]:
            return renderer.render(sim.T_world_body(float(cam_t[i])), i)

        load = _Prefetching(render, cam_t.size)
        stereo = StereoSequence(T0_NS + np.rint(cam_t * 1e9).astype(np.int64), calib, load)
    sim.run = Run(
        name=r.name,
        wheels=wheels,
        imu=imu,
        stereo=stereo,
        gnss=gnss,
        ground_truth=truth,
        label=used[0] if len(used) == 1 else None,
        metadata={
            "simulated": True,
            "route": r.name,
            "seed": int(seed),
            "classes": used,
            "duration_s": float(motion.t_s[-1]),
        },
    )
    return sim
