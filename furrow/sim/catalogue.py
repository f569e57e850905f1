"""The terrain catalogue: what each terrain class does to the vehicle and how it looks.

A catalogue is a YAML file of classes (``classes: {name: {...}}``). furrow ships one
(``furrow/sim/catalogue.yaml``) with the paper's four classes (ploughed, unploughed, dirt road,
gravel) anchored to its slip means and vertical-acceleration standard deviations, one
high-slip class (soft ploughed soil) and a hard reference class (concrete: travel reduction
about 0, for calibration runs). A class's ``slip`` is its travel reduction against the
zero-condition radius r0 (ASABE S296); ``sinkage_m`` changes the effective rolling radius on
soft ground (:mod:`furrow.sim.vehicle`). Users load their own with :func:`load_catalogue`; every
model forbids unknown keys, so a misspelt key fails with its name.

Units are in the field names; slip and motion resistance are fractions (0.0021 = 0.21 %).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from furrow.errors import ConfigError

__all__ = [
    "Appearance",
    "Catalogue",
    "Element",
    "Profile",
    "RandomField",
    "TerrainClass",
    "default_catalogue",
    "load_catalogue",
]

DEFAULT_CATALOGUE = "catalogue.yaml"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RandomField(_Model):
    """A stationary quantity along the path: mean, standard deviation and the correlation
    length of its Ornstein-Uhlenbeck variation along the travelled distance."""

    mean: float
    std: float = Field(ge=0)
    corr_length_m: float = Field(gt=0)


class Profile(_Model):
    """Vertical ground profile of a class.

    Random roughness with a displacement PSD G_d(n) ~ n^-w (ISO 8608 style, n in cycles/m)
    between ``wavelength_min_m`` and ``wavelength_max_m``; its level is not given but
    calibrated so that the quarter-vehicle body acceleration at 0.5 m/s has the class's
    ``az_std_m_s2``. Optional furrows and ridges run parallel to the route:
    z = furrow_amplitude_m * cos(2 pi d / furrow_wavelength_m), d the lateral offset.
    """

    az_std_m_s2: float = Field(gt=0, description="target std of vertical body acceleration")
    psd_exponent: float = Field(2.0, gt=0, le=4)
    wavelength_min_m: float = Field(0.025, gt=0)
    wavelength_max_m: float = Field(3.0, gt=0)
    furrow_amplitude_m: float = Field(0.0, ge=0)
    furrow_wavelength_m: float = Field(0.5, gt=0)

    @model_validator(mode="after")
    def _band(self) -> Profile:
        if self.wavelength_max_m <= self.wavelength_min_m:
            raise ValueError("wavelength_max_m must exceed wavelength_min_m")
        return self


class Element(_Model):
    """Scattered surface elements of a texture (stones, pebbles, leaf spots, clods)."""

    kind: Literal["stones", "spots", "clods"]
    rgb: tuple[int, int, int]
    rgb_jitter: float = Field(15.0, ge=0, description="per-element colour jitter, DN std")
    cell_m: float = Field(gt=0, description="mean spacing of the elements")
    fill: float = Field(1.0, ge=0, le=1, description="fraction of cells holding an element")
    radius_m: tuple[float, float] = Field(description="min, max element radius")
    elongation: float = Field(1.0, ge=1, description="length / width of the element")
    relief: float = Field(0.5, ge=0, le=1, description="strength of the element's shading")


class Appearance(_Model):
    """Colour and texture of a class (sRGB, 0-255)."""

    base_rgb: tuple[int, int, int]
    variation: float = Field(0.08, ge=0, description="low-frequency brightness variation")
    hue_variation: float = Field(0.03, ge=0, description="low-frequency chroma variation")
    grain: float = Field(0.10, ge=0, description="fine-grain brightness contrast")
    elements: list[Element] = Field(default_factory=list)
    # issue 16, drawn when the route's settings have soil_patches on: the share of the
    # ground under moisture patches (darker, more saturated blobs 0.4-5 m across) and under
    # crop residue / straw (lighter, yellower, 0.2-2 m). Reasoned guesses per class, no
    # measurement: see the catalogue YAML.
    moisture_fraction: float = Field(0.1, ge=0, le=0.9, description="share of wet patches")
    residue_fraction: float = Field(0.05, ge=0, le=0.9, description="share of straw patches")
    # with element_patches on: the share of the ground that has the scattered elements
    # (stones, leaf spots); elsewhere they thin out to bare ground, in patches 1-10 m across
    element_cover: float = Field(1.0, ge=0.05, le=1, description="share with the elements")


class TerrainClass(_Model):
    """One terrain class: contact behaviour, profile and appearance."""

    description: str = ""
    slip: RandomField = Field(description="travel reduction against r0 (ASABE S296)")
    motion_resistance: RandomField
    sinkage_m: float = Field(
        0.0, ge=0, le=0.2, description="static sinkage of a wheel under W/4 (m): soft classes"
    )
    # Skid-steer effective track factor chi = B_eff / B (Mandow et al. 2007, "Experimental
    # kinematics for wheeled skid-steer mobile robots": the ICRs of the two sides lie outside
    # the wheels, B_eff 1.3-2x the geometric track). Default 1.875: Clearpath's Husky
    # controller (husky_control/config/control.yaml, wheel_separation_multiplier).
    track_factor: float = Field(
        1.875, ge=1, le=4, description="skid-steer effective track / geometric track"
    )
    profile: Profile
    appearance: Appearance


class Catalogue(_Model):
    """A set of terrain classes by name."""

    classes: dict[str, TerrainClass]

    @model_validator(mode="after")
    def _non_empty(self) -> Catalogue:
        if not self.classes:
            raise ValueError("a catalogue needs at least one class")
        return self

    def __getitem__(self, name: str) -> TerrainClass:
        if name not in self.classes:
            raise ConfigError(
                f"terrain class {name!r} is not in the catalogue; known: {', '.join(self.classes)}"
            )
        return self.classes[name]

    @property
    def names(self) -> list[str]:
        """Class names in catalogue order (their index is the label id in label maps)."""
        return list(self.classes)


def _validate(data: Any, source: str) -> Catalogue:
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a catalogue must be a mapping with a 'classes' key")
    try:
        return Catalogue.model_validate(data)
    except ValidationError as err:
        # a misspelt key also makes its field "missing": name the misspelling first
        errors = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")
        first = errors[0]
        loc = ".".join(str(p) for p in first["loc"]) or "<root>"
        if first["type"] == "extra_forbidden":
            raise ConfigError(f"{source}: unknown key '{loc}' (misspelt?)") from None
        raise ConfigError(f"{source}: {loc}: {first['msg']}") from None


def default_catalogue() -> Catalogue:
    """The catalogue shipped with furrow (the paper's four classes and soft_ploughed)."""
    text = resources.files("furrow.sim").joinpath(DEFAULT_CATALOGUE).read_text()
    return _validate(yaml.safe_load(text), f"furrow/sim/{DEFAULT_CATALOGUE}")


def load_catalogue(source: str | Path | dict[str, Any] | Catalogue | None = None) -> Catalogue:
    """A catalogue from a YAML file, a mapping, or (``None``) the shipped default.

    Raises:
        ConfigError: missing file, bad YAML, unknown key or invalid value (naming it).
    """
    if source is None:
        return default_catalogue()
    if isinstance(source, Catalogue):
        return source
    if isinstance(source, dict):
        return _validate(source, "catalogue")
    p = Path(source)
    if not p.is_file():
        raise ConfigError(f"{p}: catalogue file not found; give a YAML file with 'classes:'")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: not valid YAML ({str(err).splitlines()[0]})") from None
    return _validate(data, str(p))
