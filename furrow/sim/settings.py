"""Sensor rates, noise models and contact extras of the simulator.

Every value is a field of :class:`SimSettings` with its source or reasoning; a route may
override any of them under ``settings:``.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["GNSS_PROFILES", "SimSettings"]


GNSS_PROFILES: dict[str, dict[str, Any]] = {
    # Today's simulator: an RTK fixed solution (cm level), white + slow drift, no jumps, the
    # covariance reported as it is.
    "rtk": {
        "gnss_status": "gbas_fix",
        "gnss_rate_hz": 5.0,
        "gnss_noise_h_m": 0.01,
        "gnss_noise_v_m": 0.02,
        "gnss_drift_m": 0.01,
        "gnss_drift_v_m": 0.01,
        "gnss_drift_corr_s": 30.0,
        "gnss_jump_rate_per_h": 0.0,
        "gnss_reported_scale": 1.0,
        "gnss_jump_reported_factor": 1.0,
    },
    # SBAS-corrected single frequency (WAAS/EGNOS, e.g. a u-blox M8 with SBAS on). The FAA's
    # WAAS performance analysis reports give about 1 m horizontal and 1.5-2 m vertical at
    # 95 %, i.e. 0.5 m per horizontal axis and about 1 m vertical (1-sigma, 2x). The residual
    # (ionosphere after the SBAS grid, orbit/clock corrections, slow multipath) decorrelates
    # over minutes: 120 s, in the 60-300 s that first-order GM fits of SPP errors give.
    # Code noise after carrier smoothing: 0.1 m. Multipath jumps rarer than for a bare
    # consumer fix (SBAS flags outliers): 6 per hour, 3-8 m, 3 s. 5 Hz (u-blox M8 up to
    # 10 Hz). Reported: 0.7x (receivers' hAcc/vAcc cover the white part better than the
    # correlated part).
    "sbas": {
        "gnss_status": "sbas_fix",
        "gnss_rate_hz": 5.0,
        "gnss_noise_h_m": 0.1,
        "gnss_noise_v_m": 0.2,
        "gnss_drift_m": 0.5,
        "gnss_drift_v_m": 1.1,
        "gnss_drift_corr_s": 120.0,
        "gnss_jump_rate_per_h": 6.0,
        "gnss_jump_min_m": 3.0,
        "gnss_jump_max_m": 8.0,
        "gnss_jump_v_ratio": 1.0,
        "gnss_jump_duration_s": 3.0,
        "gnss_reported_scale": 0.7,
        "gnss_jump_reported_factor": 2.0,
    },
    # Consumer single-point fix (u-blox NEO-M8 class, or what a robot's stock receiver
    # gives): datasheet CEP 2.5 m, which is 2.1 m per axis for a circular 2-D Gaussian
    # (CEP = 1.1774 sigma); 1.5 m per axis is what a good sky view gives; vertical 2.5x
    # (geometry: VDOP about 1.5-2x HDOP, plus the troposphere). Time constant 180 s (the
    # ionosphere and multipath residuals of SPP, inside the 60-300 s of GM fits). 2.5 Hz as
    # the real Husky bag's /fix (../shared/data/rosbags). Multipath jumps near trees and
    # buildings: 20 per hour, 3-20 m (the span), 4 s. Reported 0.5x: consumer
    # receivers' hAcc is often optimistic by 2x in multipath.
    "consumer": {
        "gnss_status": "fix",
        "gnss_rate_hz": 2.5,
        "gnss_noise_h_m": 0.3,
        "gnss_noise_v_m": 0.6,
        "gnss_drift_m": 1.5,
        "gnss_drift_v_m": 3.75,
        "gnss_drift_corr_s": 180.0,
        "gnss_jump_rate_per_h": 20.0,
        "gnss_jump_min_m": 3.0,
        "gnss_jump_max_m": 20.0,
        "gnss_jump_v_ratio": 1.0,
        "gnss_jump_duration_s": 4.0,
        "gnss_reported_scale": 0.5,
        "gnss_jump_reported_factor": 2.0,
    },
}
"""Each GNSS profile's values (SimSettings fields); a route's own gnss_* settings win."""


class SimSettings(BaseModel):
    """Sensor rates and noise models, the vehicle's contact extras and the realism effects
    (issue 14) that the estimator's config does not assume (SI units)."""

    model_config = ConfigDict(extra="forbid")

    imu_rate_hz: float = Field(100.0, gt=0, description="IMU rate (Xsens MTi-10 at 100 Hz)")
    wheel_rate_hz: float = Field(
        20.0, gt=0, description="joint states; Husky logs of the paper's group run at 15 Hz"
    )
    camera_rate_hz: float = Field(8.5, gt=0, description="Bumblebee XB3 rate (paper Sect. 6.1)")
    # IMU, of the order of the Xsens MTi 10-series datasheet
    gyro_noise_density_dps_rthz: float = Field(0.03, ge=0, description="deg/s/sqrt(Hz)")
    gyro_bias_std_dps: float = Field(0.1, ge=0, description="turn-on bias, deg/s")
    accel_noise_density_ug_rthz: float = Field(80.0, ge=0, description="micro-g/sqrt(Hz)")
    accel_bias_std_m_s2: float = Field(0.02, ge=0, description="turn-on bias (~2 mg)")
    # the MTi's filter output: 0.2 deg roll/pitch (its static spec), 1 deg heading
    orientation_roll_pitch_std_deg: float = Field(0.2, ge=0)
    orientation_yaw_std_deg: float = Field(1.0, ge=0)
    orientation_corr_s: float = Field(10.0, gt=0, description="correlation time of its errors")
    # Husky A200 quadrature encoders: 78,000 pulses per metre of travel (Clearpath datasheet)
    encoder_pulses_per_m: float = Field(78000.0, gt=0)
    encoder_jitter_s: float = Field(
        0.001, ge=0, description="when the controller latches the counts vs the stamp"
    )
    encoder_noise_rad_s: float = Field(0.001, ge=0, description="white noise on the rate")
    # motor current: a Hall sensor on a +-10 A range through a 12-bit ADC (5 mA steps) and
    # PWM ripple after the controller's averaging
    current_noise_a: float = Field(0.02, ge=0)
    current_step_a: float = Field(0.005, ge=0)
    # --- GNSS (issue 15). ``gnss_profile`` picks the receiver; every gnss_* field below that
    # the route does not set takes the profile's value (GNSS_PROFILES). The defaults written
    # here are the ``rtk`` profile's, the simulator of before issue 15 exactly. The error of a
    # fix is white noise + a Gauss-Markov (first-order, exponentially correlated) process,
    # horizontal and vertical, + multipath jumps (a constant offset for a few seconds).
    gnss_profile: Literal["rtk", "sbas", "consumer"] = Field(
        "rtk", description="receiver: rtk (cm, fixed), sbas (WAAS/EGNOS), consumer (single point)"
    )
    gnss_status: Literal["fix", "sbas_fix", "gbas_fix"] = Field(
        "gbas_fix",
        description=(
            "the NavSatStatus the receiver writes on every fix: gbas_fix (RTK), sbas_fix, "
            "fix (unaugmented)"
        ),
    )
    gnss_rate_hz: float = Field(5.0, gt=0, description="RTK receivers commonly log at 5 Hz")
    # RTK fixed solution: 1 cm + slow multipath drift horizontally, 2 cm vertically
    gnss_noise_h_m: float = Field(0.01, ge=0, description="white noise std per axis, m")
    gnss_noise_v_m: float = Field(0.02, ge=0, description="white noise std, vertical, m")
    gnss_drift_m: float = Field(0.01, ge=0, description="Gauss-Markov std per horizontal axis")
    gnss_drift_v_m: float = Field(0.01, ge=0, description="Gauss-Markov std, vertical, m")
    gnss_drift_corr_s: float = Field(30.0, gt=0, description="Gauss-Markov time constant, s")
    gnss_jump_rate_per_h: float = Field(0.0, ge=0, description="multipath jumps per hour")
    gnss_jump_min_m: float = Field(3.0, ge=0, description="horizontal size of a jump, from")
    gnss_jump_max_m: float = Field(20.0, ge=0, description="horizontal size of a jump, to")
    gnss_jump_v_ratio: float = Field(
        1.0, ge=0, description="vertical std of a jump per metre of its horizontal size"
    )
    gnss_jump_duration_s: float = Field(
        4.0, gt=0, description="mean duration of a jump (uniform in 0.5-1.5x), s"
    )
    # The covariance the receiver writes into NavSatFix: its own estimate of its error (the
    # std of white + Gauss-Markov parts) times this factor; < 1 is optimistic. During a jump
    # the reported std grows by gnss_jump_reported_factor (the receiver sees fewer or
    # worse satellites, but far less than the error).
    gnss_reported_scale: float = Field(1.0, gt=0, description="reported / true std")
    gnss_jump_reported_factor: float = Field(1.0, gt=0, description="reported std x in a jump")
    gnss_origin_lla: tuple[float, float, float] = Field(
        (40.059833, 18.347494, 80.0),
        description="the paper's farm, San Cassiano (LE), 40 03'35.40\"N 18 20'50.98\"E",
    )
    image_noise_dn: float = Field(1.5, ge=0, description="camera read + shot noise, DN std")
    lateral_friction: float = Field(
        0.3, ge=0, description="skid-steer lateral friction coefficient mu_lat of the tyres"
    )
    # --- realism: what a real vehicle does that the estimator's config does not assume ------
    # (issue 14). Each effect is on by default and turned off by its own switch; ``realism:
    # false`` turns all of them off at once, which gives the simulator of before issue 14
    # exactly (r0 = r, nominal stereo rig, currents of Eq. 13 alone).
    realism: bool = Field(True, description="False: every realism effect below off")
    # Effective rolling radius. The tyre (13x5-6, undeformed r = vehicle.wheel_radius_m =
    # 0.165 m) deflects under its static load W/4 = 78.4 N by delta = W/4 / k_w = 7.8 mm with
    # the paper's vertical wheel stiffness k_w = 10 kN/m (4.8 % of r). A free-rolling tyre's
    # effective radius lies between the loaded and the undeformed radius: about r - delta/3
    # for a bias-ply tyre (Jazar, Vehicle Dynamics, Sect. 3.3), less where a stiff tread band
    # keeps the travel per revolution (radial ply, lugs on hard ground). 1 % (1.65 mm, 0.21
    # delta) sits in that span and inside the 0.5-3 % the issue cites. The drop is linear in
    # the wheel's load (the deflection is, with k_w): r_eff,i = r_side (1 - drop F_z,i / (W/4))
    # + sinkage_radius_ratio z_i; on hard level ground at rest r_eff = r0_side.
    rolling_radius: bool = Field(True, description="False: every wheel rolls on r exactly")
    rolling_radius_drop_frac: float = Field(
        0.01, ge=0, lt=0.2, description="r0 below r under the static load W/4 (fraction)"
    )
    # Left and right tyres differ by inflation pressure and tread wear: 0.1 bar on a low-
    # pressure tyre, or 0.5 mm of tread, changes the rolling radius by about 0.3 %. The left
    # side is the larger: r0_left = r0 (1 + d/2), r0_right = r0 (1 - d/2).
    rolling_radius_side_diff_frac: float = Field(
        0.003, gt=-0.1, lt=0.1, description="(r0_left - r0_right) / r0"
    )
    # On soft ground the tyre deflects less: the soil takes part of the deformation (Wong,
    # Theory of Ground Vehicles, Sect. 2.1: on soft terrain a tyre tends to the rigid-wheel
    # mode), so its effective radius rises by a fraction of its sinkage z_i (the class's
    # sinkage_m in the catalogue, linear in the wheel's load). 0.02 is a reasoned guess, no
    # measurement: +0.12 % on ploughed soil (10 mm). The class's travel reduction (against
    # r0) is kept on average: the soil's shear makes up for the static rise, and what shows
    # is its variation with the load (it offsets part of the tyre's).
    sinkage_radius_ratio: float = Field(
        0.02, ge=0, le=1, description="rise of r_eff per metre of sinkage (m/m)"
    )
    # Stereo rig error: the rig's true baseline and a disparity offset (a residual of the
    # rectification: the principal points' horizontal difference), while the calibration
    # written into the bag (CameraInfo) stays nominal. VO scale errors of 0.02-0.7 % per run
    # were measured on the simulated runs of the graph issue; +0.2 % is a typical residual of
    # a checkerboard calibration of a 0.24 m rig. 0.2 px is near what the VO finds on KITTI
    # (1241 px wide); it is a property of the rig, so it is given at the simulated XB3's full
    # width (1280 px) and scales with the rendered width (0.05 px at 320x240, where the VO
    # works): sim_truth.json gives it at the rendered resolution.
    stereo_rig_error: bool = Field(True, description="False: the renderer uses the nominal rig")
    baseline_error_frac: float = Field(
        0.002, gt=-0.1, lt=0.1, description="(B_true - B_nominal) / B_nominal"
    )
    disparity_offset_px: float = Field(
        0.2,
        ge=-5,
        le=5,
        description="disparity minus f B_true / Z (px at 1280 px width; scaled to the images)",
    )
    # Drivetrain losses in the motor current (one motor per side drives both wheels of the
    # side; each wheel's joint reports half of the side's loss current):
    # I_loss,side = tanh(omega / omega_s) (I_0 + c_v |omega|), against the rotation.
    # Fitted to the six real Vulpi CONCRETE runs (../shared/data/vulpi_husky, pro_N.csv at
    # 15 Hz; bench/drivetrain_sim.py redoes the fit): steady straight samples (|velL - velR|
    # < 3 cm/s, |dv/dt| < 0.2 m/s^2, v > 5 cm/s; 715 left, 717 right), a straight line of
    # the side current against omega = v / r at the runs' two speeds (0.30 and 0.57 m/s):
    # left 2.71 A + 0.088 A/(rad/s), right 3.26 A + 0.022 A/(rad/s); minus the rolling
    # resistance the simulator already draws on concrete (f_r 0.015: 0.11 A per side), so
    # I_0 = 2.60 A left and 3.15 A right.
    drivetrain_losses: bool = Field(True, description="False: currents are Eq. 13 alone")
    drivetrain_noload_current_a: tuple[float, float] = Field(
        (2.60, 3.15), description="I_0 per side (left, right), A"
    )
    drivetrain_viscous_a_per_rad_s: tuple[float, float] = Field(
        (0.088, 0.022), description="c_v per side (left, right), A per rad/s of wheel rate"
    )
    # tanh width: the loss current reaches 76 % of I_0 at 0.2 rad/s (3 cm/s), zero at rest
    drivetrain_smoothing_rad_s: float = Field(0.2, gt=0)
    # Skid-steer kinematics (issue 15): in a turn each side's wheels run at V -+ omega
    # chi B / 2 (the ICR model of Mandow et al. 2007, chi the terrain class's track_factor in
    # the catalogue) instead of the ground speed of their contact line V -+ omega B / 2, so
    # the inner side skids (negative slip) and the outer side slips more. Off: chi = 1 (the
    # wheels roll on the geometric track, the simulator of before issue 15).
    skid_steer: bool = Field(True, description="False: wheels on the geometric track (chi = 1)")
    # --- appearance (issue 16): the rendered ground no easier to classify than real
    # photographs. ``appearance: false`` (or ``realism: false``) renders the images of
    # before issue 16 exactly; each effect has its own switch. bench/appearance_sim.py
    # measures colour_ext on simulated near-range patches against the real photographs.
    appearance: bool = Field(True, description="False: every appearance effect below off")
    # Sun elevation per run, uniform in this span (before: 35-65 deg). 15 deg is an early
    # morning or late afternoon sun in the Italian spring the paper drove in (at 40 N the
    # sun's noon elevation is 50 deg at the equinox, 73 deg at midsummer).
    sun_spread: bool = Field(True, description="False: sun elevation 35-65 deg")
    sun_elevation_deg: tuple[float, float] = Field((15.0, 70.0))
    # Cloud cover per run, uniform in [0, cloud_cover_max]: the diffuse share of the light
    # rises from 0.45 (clear sky, AMBIENT) towards 1 (overcast: no sun shading, the relief of
    # clods and stones flattens). 0.45 clear-sky diffuse share, 0.8-1 overcast: the usual
    # diffuse fractions of global irradiance (e.g. Erbs et al. 1982's correlation).
    cloud_cover: bool = Field(True, description="False: clear sky, diffuse share 0.45")
    cloud_cover_max: float = Field(0.9, ge=0, le=1)
    # The colour of the light and the camera's white balance per run: daylight runs from
    # about 4500 K (low sun) to 7500 K (overcast, shade) and a camera's automatic white
    # balance leaves part of it: red and blue gains 1 +- a, a uniform in +-white_balance_rb
    # (0.08: about +-1000 K around 5500 K), green 1 + uniform +-white_balance_g.
    white_balance: bool = Field(True, description="False: neutral light and camera")
    white_balance_rb: float = Field(0.08, ge=0, le=0.5)
    white_balance_g: float = Field(0.03, ge=0, le=0.5)
    # Soft cloud shadows moving with the wind: a world-fixed field (wavelengths 15-80 m)
    # thresholded to the run's cloud cover, edges a few metres soft, which takes
    # cloud_shadow_depth of the direct sun away; it drifts at cloud_wind_m_s.
    cloud_shadows: bool = Field(True, description="False: no cloud shadows")
    cloud_shadow_depth: float = Field(0.85, ge=0, le=1, description="direct sun blocked")
    cloud_wind_m_s: float = Field(3.0, ge=0, description="speed of the shadows over ground")
    # Moisture and crop-residue patches (per class: the catalogue's moisture_fraction and
    # residue_fraction). Wet soil reflects about 0.6x as much as dry soil of the same kind
    # (Lobell and Asner 2002, "Moisture effects on soil reflectance": reflectance falls
    # exponentially with moisture, 30-50 % across the visible band; a patch is partly
    # wet): darken by moisture_darkening and saturate by 30 %; straw mixes towards (205, 182, 128).
    soil_patches: bool = Field(True, description="False: no moisture or straw patches")
    moisture_darkening: float = Field(0.3, ge=0, lt=1)
    # Scattered elements (pebbles on a road, fallen leaves on a headland) are not spread
    # evenly: they thin out to bare ground over patches 1-10 m across, the share of the
    # ground that keeps them the catalogue's element_cover per class (reasoned, not measured).
    element_patches: bool = Field(True, description="False: elements spread evenly")
    # Colour drift within a parcel: a world-fixed low-frequency field (wavelengths 4-60 m)
    # of brightness (relative std) and c1c2c3-chroma (std of the red-blue and green gains).
    # From the real photographs (../shared/data/terrain_images, the soil-like classes
    # gravel, ground, compacted; ``bench/appearance_sim.py --real-stats`` prints them): the
    # per-image mean luma spreads by 19-25 % (relative std) within a class and the mean c1
    # by 0.04-0.07 rad, c2 by 0.02-0.07, c3 by 0.07-0.11 rad. The simulator's lighting
    # (exposure 0.9-1.1, white balance) gives part of it, the drift the rest: 0.15
    # brightness; chroma set so that the simulated near-range patches' spread of mean
    # c1c2c3 per class comes to the real one (the bench prints both).
    colour_drift: bool = Field(True, description="False: the large-scale field of before")
    colour_drift_brightness: float = Field(0.15, ge=0, le=0.5)
    colour_drift_chroma: float = Field(0.06, ge=0, le=0.5)

    @model_validator(mode="before")
    @classmethod
    def _gnss_profile_defaults(cls, data: Any) -> Any:
        """Fill every gnss_* field the route does not set from its profile's values."""
        if isinstance(data, dict):
            values = GNSS_PROFILES.get(data.get("gnss_profile", "rtk"), {})
            data = {**values, **data}
        return data

    def with_gnss_profile(self, profile: str) -> SimSettings:
        """These settings with the GNSS profile ``profile``: every gnss_* field that holds
        the current profile's value takes the new profile's; the others (a route's own
        choices) are kept."""
        data = self.model_dump()
        for name, value in GNSS_PROFILES[self.gnss_profile].items():
            if data[name] == value:
                del data[name]
        data["gnss_profile"] = profile
        return SimSettings.model_validate(data)

    @model_validator(mode="after")
    def _gnss_jump_span(self) -> SimSettings:
        if self.gnss_jump_max_m < self.gnss_jump_min_m:
            raise ValueError(
                f"gnss_jump_max_m {self.gnss_jump_max_m} < gnss_jump_min_m "
                f"{self.gnss_jump_min_m}: give max >= min"
            )
        return self

    @property
    def rolling_radius_on(self) -> bool:
        """Whether the wheels roll on their effective radii (realism and rolling_radius)."""
        return self.realism and self.rolling_radius

    @property
    def skid_steer_on(self) -> bool:
        """Whether the wheels turn by the skid-steer ICR model (realism and skid_steer)."""
        return self.realism and self.skid_steer

    @property
    def stereo_rig_error_on(self) -> bool:
        """Whether the renderer uses the erroneous rig (realism and stereo_rig_error)."""
        return self.realism and self.stereo_rig_error

    @property
    def drivetrain_losses_on(self) -> bool:
        """Whether the currents carry the drivetrain losses (realism and drivetrain_losses)."""
        return self.realism and self.drivetrain_losses

    def appearance_on(self, effect: str) -> bool:
        """Whether the appearance effect ``effect`` (``sun_spread``, ``cloud_cover``,
        ``white_balance``, ``cloud_shadows``, ``soil_patches``, ``element_patches``,
        ``colour_drift``) is on: realism, appearance
        and its own switch."""
        return self.realism and self.appearance and bool(getattr(self, effect))

    @property
    def accel_noise_std_m_s2(self) -> float:
        """White accelerometer noise std per sample at the IMU rate (m/s^2)."""
        return self.accel_noise_density_ug_rthz * 1e-6 * 9.80665 * math.sqrt(self.imu_rate_hz / 2)
