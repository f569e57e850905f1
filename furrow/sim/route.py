"""Routes: terrain segments, turns, grades, stops and the driven path and speed profile.

A route is a YAML file (or a preset name, :data:`ROUTE_PRESETS`) listing segments of terrain
(``terrain``, ``length_m``, optional ``turn_deg`` and ``grade_deg``), the cruise speed, the
stops and the undulation of the ground. Optional ``parcels`` lay terrain classes out in 2-D
(fields, yards, headlands: polygons in world x, y, drawn in order, later on top); where no
parcel covers the ground, the segments' classes apply along the route. :func:`centreline`
turns it into the planar path the vehicle follows (horizontal arc length ``s``);
:func:`speed_profile` into ``s(t)``, ``v(t)`` with smooth starts and stops. Frames: world
ENU, x east, y north, heading anticlockwise from east (REP-103).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from furrow.errors import ConfigError
from furrow.sim.settings import SimSettings

__all__ = [
    "ROUTE_PRESETS",
    "Centreline",
    "Parcel",
    "Route",
    "Segment",
    "SpeedProfile",
    "Stop",
    "Undulation",
    "centreline",
    "load_route",
    "speed_profile",
]

log = logging.getLogger(__name__)

ROUTE_PRESETS = (
    "train-ploughed",
    "train-unploughed",
    "train-dirt-road",
    "train-gravel",
    "mixed",
    "olive-grove",
    "high-slip",
    "reference",
    "parcels",
)
"""Route presets shipped in ``furrow/sim/routes/<name>.yaml``."""

DS_M = 0.01
"""Arc-length step of the sampled centreline (m)."""
EXTEND_M = 60.0
"""The centreline is extended straight by this much before the start and after the end, so
that the ground the camera sees beyond the route has a well-defined arc length and class."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Segment(_Model):
    """A stretch of one terrain class. ``turn_deg`` (anticlockwise positive) is spread over the
    segment with a smooth curvature bump; ``grade_deg`` > 0 climbs in the direction of travel."""

    terrain: str
    length_m: float = Field(gt=0)
    turn_deg: float = Field(0.0, ge=-180, le=180)
    grade_deg: float = Field(0.0, ge=-20, le=20)
    speed_m_s: float | None = Field(None, gt=0, description="cruise speed here (default: route)")


class Stop(_Model):
    """The vehicle comes to rest at ``at_m`` along the route for ``duration_s``."""

    at_m: float = Field(gt=0)
    duration_s: float = Field(gt=0)


class Parcel(_Model):
    """A 2-D piece of ground of one terrain class: a polygon of world (x, y) vertices (m, the
    route's frame: ENU, the route starts at ``start_xy_m``), at least three, in either
    orientation, not self-intersecting. A class with furrows needs ``furrow_heading_deg``:
    the direction the furrows run (anticlockwise from east, deg; 0 and 180 are the same)."""

    terrain: str
    polygon_xy_m: list[tuple[float, float]] = Field(min_length=3)
    furrow_heading_deg: float | None = Field(None, ge=-360, le=360)
    name: str = ""


class Undulation(_Model):
    """Low-frequency ground undulation: ``waves`` plane waves with random directions and
    phases, wavelengths log-uniform in [min, max], together giving an RMS ground slope of
    ``slope_deg`` (so roll and pitch of a few degrees for a few-degree slope)."""

    slope_deg: float = Field(2.0, ge=0, le=15)
    wavelength_min_m: float = Field(12.0, gt=0)
    wavelength_max_m: float = Field(40.0, gt=0)
    waves: int = Field(4, ge=1, le=16)


class Route(_Model):
    """A simulated drive: where, on what, how fast."""

    name: str = "route"
    description: str = ""
    segments: list[Segment] = Field(min_length=1)
    speed_m_s: float = Field(0.5, gt=0, le=3, description="cruise speed (paper: 0.5 m/s)")
    accel_m_s2: float = Field(0.3, gt=0, le=3, description="start and stop acceleration")
    speed_jitter: float = Field(0.02, ge=0, le=0.2, description="operator speed wobble, std")
    wander_deg: float = Field(0.3, ge=0, le=10, description="heading wander of the driver, std")
    start_xy_m: tuple[float, float] = (0.0, 0.0)
    start_heading_deg: float = 0.0
    start_pause_s: float = Field(2.0, ge=0)
    end_pause_s: float = Field(2.0, ge=0)
    stops: list[Stop] = Field(default_factory=list)
    parcels: list[Parcel] = Field(
        default_factory=list, description="2-D terrain parcels over the segments (later on top)"
    )
    undulation: Undulation = Undulation()
    gnss: bool = True
    settings: SimSettings = SimSettings()
    catalogue: str | dict[str, Any] | None = Field(
        None, description="catalogue file (relative to the route file) or inline mapping"
    )

    @model_validator(mode="after")
    def _stops_inside(self) -> Route:
        total = self.length_m
        for stop in self.stops:
            if stop.at_m >= total:
                raise ValueError(f"stop at {stop.at_m} m is not before the route end ({total} m)")
        return self

    def without_realism(self) -> Route:
        """A copy simulated without the realism effects (``settings.realism: false``: r0 = r,
        the nominal stereo rig, no drivetrain losses, the geometric track)."""
        return self.model_copy(
            update={"settings": self.settings.model_copy(update={"realism": False})}
        )

    @property
    def length_m(self) -> float:
        """Total route length along the path (m)."""
        return float(sum(s.length_m for s in self.segments))

    def segment_starts_m(self) -> np.ndarray:
        """Arc length at which each segment starts (m)."""
        return np.concatenate([[0.0], np.cumsum([s.length_m for s in self.segments])[:-1]])


def _validate(data: Any, source: str) -> Route:
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a route must be a mapping with a 'segments' list")
    try:
        return Route.model_validate(data)
    except ValidationError as err:
        # a misspelt key also makes its field "missing": name the misspelling first
        errors = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")
        first = errors[0]
        loc = ".".join(str(p) for p in first["loc"]) or "<root>"
        if first["type"] == "extra_forbidden":
            raise ConfigError(f"{source}: unknown key '{loc}' (misspelt?)") from None
        raise ConfigError(f"{source}: {loc}: {first['msg']}") from None


def load_route(source: str | Path | dict[str, Any] | Route) -> Route:
    """A route from a preset name (:data:`ROUTE_PRESETS`), a YAML file or a mapping.

    A relative ``catalogue:`` path in a route file is resolved against the file's folder.

    Raises:
        ConfigError: unknown preset, missing file, bad YAML, unknown key or invalid value.
    """
    if isinstance(source, Route):
        return source
    if isinstance(source, dict):
        return _validate(source, "route")
    text = str(source)
    if text in ROUTE_PRESETS:
        data = yaml.safe_load(
            resources.files("furrow.sim").joinpath("routes", f"{text}.yaml").read_text()
        )
        return _validate(data, f"route preset {text}")
    p = Path(source)
    if not p.is_file():
        raise ConfigError(
            f"{p}: no such route file and not a preset; presets: {', '.join(ROUTE_PRESETS)}"
        )
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: not valid YAML ({str(err).splitlines()[0]})") from None
    route = _validate(data, str(p))
    if isinstance(route.catalogue, str) and not Path(route.catalogue).is_absolute():
        route = route.model_copy(update={"catalogue": str(p.parent / route.catalogue)})
    return route


@dataclass(frozen=True)
class Centreline:
    """The planar path sampled every :data:`DS_M` in arc length ``s_m`` (m, 0 at the route
    start, negative before it and beyond ``length_m`` after it): position ``xy_m`` (N, 2),
    heading ``heading_rad`` (anticlockwise from east), curvature ``curvature_1_m``, and the
    along-route ground grade (``grade_z_m``: height offset from the segments' grades)."""

    s_m: np.ndarray
    xy_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1_m: np.ndarray
    grade_z_m: np.ndarray
    length_m: float

    def at(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy (N, 2), heading (N,), curvature (N,)) at arc lengths ``s_m`` (linear interp.)."""
        s = np.asarray(s_m, float)
        x = np.interp(s, self.s_m, self.xy_m[:, 0])
        y = np.interp(s, self.s_m, self.xy_m[:, 1])
        return (
            np.column_stack([x, y]),
            np.interp(s, self.s_m, self.heading_rad),
            np.interp(s, self.s_m, self.curvature_1_m),
        )

    def grade_at(self, s_m: np.ndarray) -> np.ndarray:
        """Height offset (m) from the segments' grades at arc lengths ``s_m``."""
        return np.interp(s_m, self.s_m, self.grade_z_m)


def _smooth_noise(rng: np.random.Generator, n: int, sigma_samples: float) -> np.ndarray:
    """Unit-std Gaussian-smoothed white noise of length n."""
    from scipy.ndimage import gaussian_filter1d

    w = gaussian_filter1d(rng.standard_normal(n + int(8 * sigma_samples)), sigma_samples)
    w = w[int(4 * sigma_samples) : int(4 * sigma_samples) + n]
    return w / max(float(w.std()), 1e-12)


def centreline(route: Route, rng: np.random.Generator) -> Centreline:
    """Sample the route's planar path and grade profile.

    Each segment's turn is a raised-cosine curvature bump (continuous curvature, so a
    continuous yaw rate); the driver's heading wander is Gaussian-smoothed noise with a
    correlation length of about 4 m. Grades ramp in and out over 2 m.
    """
    from scipy.ndimage import gaussian_filter1d

    total = route.length_m
    s = np.arange(-EXTEND_M, total + EXTEND_M + DS_M / 2, DS_M)
    kappa = np.zeros_like(s)
    slope = np.zeros_like(s)
    for s0, seg in zip(route.segment_starts_m(), route.segments, strict=True):
        u = (s - s0) / seg.length_m
        inside = (u >= 0) & (u < 1)
        kappa[inside] += (
            math.radians(seg.turn_deg) / seg.length_m * (1 - np.cos(2 * np.pi * u[inside]))
        )
        slope[inside] = math.tan(math.radians(seg.grade_deg))
    if np.any(slope):
        slope = gaussian_filter1d(slope, 1.0 / DS_M)  # 1 m sigma: grades ramp over ~2-3 m
    wander = math.radians(route.wander_deg) * _smooth_noise(rng, s.size, 2.0 / DS_M)
    wander[s < 0] = wander[np.searchsorted(s, 0.0)]
    wander[s > total] = wander[np.searchsorted(s, total) - 1]
    heading0 = math.radians(route.start_heading_deg)
    heading = heading0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * DS_M)])
    heading = heading - heading[np.searchsorted(s, 0.0)] + heading0 + wander
    kappa = np.gradient(heading, DS_M)
    dx, dy = np.cos(heading), np.sin(heading)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]) * DS_M)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (dy[1:] + dy[:-1]) * DS_M)])
    i0 = np.searchsorted(s, 0.0)
    xy = np.column_stack([x - x[i0], y - y[i0]]) + np.asarray(route.start_xy_m)
    z = np.concatenate([[0.0], np.cumsum(0.5 * (slope[1:] + slope[:-1]) * DS_M)])
    return Centreline(s, xy, heading, kappa, z - z[i0], total)


@dataclass(frozen=True)
class SpeedProfile:
    """Arc length ``s_m``, horizontal speed ``v_m_s`` and its rate ``a_m_s2`` on the uniform
    time grid ``t_s`` (from 0)."""

    t_s: np.ndarray
    s_m: np.ndarray
    v_m_s: np.ndarray
    a_m_s2: np.ndarray


def speed_profile(
    route: Route, rng: np.random.Generator, dt_s: float, duration_s: float | None = None
) -> SpeedProfile:
    """Drive the route like an operator with a joypad: pause, accelerate smoothly to the cruise
    speed (with a slow wobble of ``speed_jitter``), brake to each stop, pause, go on, and
    stop at the end. ``duration_s`` cuts the run short.

    A Python loop over time steps: it is a small state machine (about 10^4 steps per run),
    not a hot path.
    """
    total = route.length_m
    targets = [*sorted(st.at_m for st in route.stops), total]
    pauses = [*(st.duration_s for st in sorted(route.stops, key=lambda st: st.at_m))]
    pauses.append(route.end_pause_s)
    starts = route.segment_starts_m()
    seg_speed = [seg.speed_m_s or route.speed_m_s for seg in route.segments]
    a_max = route.accel_m_s2
    tau_v, tau_a = 0.6, 0.25  # s: speed loop and actuator lag (a smooth, C1 speed)
    jitter_tau = 3.0
    est_time = route.start_pause_s + sum(pauses) + total / min(seg_speed) * 1.3 + 30
    max_steps = int(min(duration_s or math.inf, est_time) / dt_s) + 1
    phi = math.exp(-dt_s / jitter_tau)
    jit_noise = rng.standard_normal(max_steps) * math.sqrt(1 - phi**2)
    s = v = a = 0.0
    jit = 0.0
    pause_left = route.start_pause_s
    target = 0
    out_s, out_v, out_a = [], [], []
    for k in range(max_steps):
        out_s.append(s)
        out_v.append(v)
        out_a.append(a)
        jit = phi * jit + jit_noise[k]
        if pause_left > 0 or target >= len(targets):
            pause_left -= dt_s
            if target >= len(targets) and pause_left <= 0:
                break
            s, v, a = s, 0.0, 0.0
            continue
        remaining = targets[target] - s
        i_seg = min(int(np.searchsorted(starts, s, side="right")) - 1, len(seg_speed) - 1)
        v_cruise = seg_speed[i_seg] * (1.0 + route.speed_jitter * jit)
        # brake curve at 70 % of a_max, aimed short by the distance the lags need
        lead = v * (tau_v + tau_a)
        v_brake = math.sqrt(2.0 * 0.7 * a_max * max(remaining - lead - 0.005, 0.0))
        v_des = min(v_cruise, v_brake)
        a_cmd = min(max((v_des - v) / tau_v, -a_max), a_max)
        a += (a_cmd - a) * dt_s / tau_a
        v_new = max(v + a * dt_s, 0.0)
        s += 0.5 * (v + v_new) * dt_s
        v = v_new
        if remaining < 0.05 and v < 0.002:
            v, a = 0.0, 0.0
            pause_left = pauses[target]
            target += 1
    n = len(out_s)
    t = np.arange(n) * dt_s
    sp = SpeedProfile(t, np.asarray(out_s), np.asarray(out_v), np.gradient(np.asarray(out_v), dt_s))
    if duration_s is not None and t[-1] < duration_s - dt_s:
        log.info(
            "route %s ends after %.1f s, before the %.1f s asked", route.name, t[-1], duration_s
        )
    return sp
