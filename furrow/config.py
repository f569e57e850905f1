"""furrow's typed configuration: one pydantic tree, YAML in and out.

Every model forbids unknown keys (``extra="forbid"``) so a misspelt key fails with its name.
Units are in the field names. The resolved configuration is written into every output folder.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from furrow.errors import ConfigError

__all__ = [
    "CalibrationConfig",
    "ClassifierConfig",
    "FeatureConfig",
    "FurrowConfig",
    "GraphConfig",
    "MapConfig",
    "PatchConfig",
    "SensorConfig",
    "StereoCalibrationConfig",
    "TopicConfig",
    "VOConfig",
    "VehicleConfig",
    "INPUT_PRESETS",
    "VEHICLE_PRESETS",
    "config_hash",
    "dump_config",
    "load_config",
    "with_input_preset",
]

WHEEL_ORDER = ("front_left", "rear_left", "front_right", "rear_right")
"""Wheel order everywhere in furrow: 1 FL, 2 RL, 3 FR, 4 RR (the paper's Eqs. 18-21)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def _yaml_off(value: Any) -> Any:
    """YAML 1.1 reads an unquoted ``off`` as the boolean False (``gnss_bias: off`` arrives as
    False): give a setting with ``off`` among its values its word back. No setting has an
    ``on``, ``yes`` or ``no`` value (tests/test_config.py finds any that is added)."""
    return "off" if value is False else value


YAML_OFF = BeforeValidator(_yaml_off)


class VehicleConfig(_Model):
    """Vehicle geometry, drive train and quarter-vehicle parameters (SI units)."""

    name: str = "husky_a200"
    track_m: float = Field(0.54, gt=0, description="B, vehicle width (paper Table 1)")
    wheelbase_m: float = Field(0.70, gt=0, description="L, vehicle length (paper Table 1)")
    weight_n: float = Field(313.6, gt=0, description="W, total weight with payload (Table 1)")
    wheel_radius_m: float = Field(0.165, gt=0, description="r, undeformed 13x5-6 tyre radius")
    torque_constant_nm_a: float = Field(0.044, gt=0, description="k_t, motor torque constant")
    gear_ratio: float = Field(78.71, gt=0, description="tau, motor gearhead ratio")
    cog_height_m: float = Field(
        0.20,
        gt=0,
        description=(
            "h, height of the centre of gravity above the ground. Not in the paper: the Husky "
            "A200 is 0.39 m tall with 0.13 m ground clearance (Clearpath datasheet) and carries "
            "its battery and motors low in the chassis, so the CoG sits about half-way up: 0.20 m."
        ),
    )
    undercarriage_height_m: float = Field(
        0.13, gt=0, description="ground clearance; stereo points below it count as ground"
    )
    qv_stiffness_n_m: float = Field(10_000.0, gt=0, description="k_w, vertical wheel stiffness")
    qv_damping_n_s_m: float = Field(200.0, ge=0, description="c_w, vertical wheel damping")
    qv_sprung_mass_kg: float = Field(8.0, gt=0, description="m_b, quarter-vehicle sprung mass")
    wheel_order: tuple[str, str, str, str] = WHEEL_ORDER
    rolling_radius_sigma_frac: float = Field(
        0.02,
        gt=0,
        description=(
            "prior sigma of the zero-condition rolling radius r0 relative to wheel_radius_m, "
            "common to both sides, when no calibration is loaded: a loaded pneumatic tyre rolls "
            "0.5-3 %% below its undeformed radius (Wong, Theory of Ground Vehicles, Ch. 1), so "
            "an uncalibrated travel reduction is known to about 2 %%"
        ).replace("%%", "%"),
    )
    rolling_radius_side_sigma_frac: float = Field(
        0.005,
        gt=0,
        description=(
            "uncalibrated prior sigma of each side's own departure from the common rolling "
            "radius (tyre pressure and wear differ left to right by fractions of a percent)"
        ),
    )

    @property
    def mass_kg(self) -> float:
        """Vehicle mass W / g in kg (g = 9.80665 m/s^2)."""
        return self.weight_n / 9.80665


VEHICLE_PRESETS: dict[str, dict[str, Any]] = {
    "husky_a200": {},  # the defaults above are the paper's Husky A200 (Table 1)
    # KITTI's recording car (Geiger et al., IJRR 2013: a VW Passat B6 station wagon); only its
    # geometry is set: without wheel data the drive-train and quarter-vehicle fields are unused
    "vw_passat_kitti": {
        "track_m": 1.55,
        "wheelbase_m": 2.71,
        "weight_n": 17_650.0,
        "wheel_radius_m": 0.32,
        "cog_height_m": 0.55,
        "undercarriage_height_m": 0.13,
    },
}


class StereoCalibrationConfig(_Model):
    """Pinhole calibration of a rectified stereo pair, for logs without CameraInfo."""

    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    baseline_m: float = Field(gt=0)
    width: int = Field(gt=0)
    height: int = Field(gt=0)


class TopicConfig(_Model):
    """Topic name per stream; None means auto-detect by message type."""

    imu: str | None = None
    wheels: str | None = None  # sensor_msgs/JointState: velocity = omega, effort = current
    wheel_odom: str | None = None  # nav_msgs/Odometry
    gnss: str | None = None  # sensor_msgs/NavSatFix
    left_image: str | None = None  # sensor_msgs/Image or CompressedImage
    right_image: str | None = None
    left_info: str | None = None  # sensor_msgs/CameraInfo
    right_info: str | None = None


_FIELD_PATH = r"^[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?)*$"


class FieldSource(_Model):
    """Numbers read from any message type (vendor messages such as husky_msgs/HuskyStatus or
    clearpath_platform_msgs/Power): a topic and one field path per column, attribute names
    joined by dots with an optional array index (``measured_currents[1]``,
    ``status.left.current``), 2 columns (left, right) or 4 (FL, RL, FR, RR). Each value is
    multiplied by ``scale``; the message's header stamp is its time (the bag time without
    one)."""

    topic: str
    fields: list[str]
    scale: float = 1.0

    @field_validator("fields")
    @classmethod
    def _paths(cls, v: list[str]) -> list[str]:
        import re

        if len(v) not in (2, 4):
            raise ValueError("give 2 field paths (left, right) or 4 (FL, RL, FR, RR)")
        for f in v:
            if not re.match(_FIELD_PATH, f):
                raise ValueError(f"{f!r} is not a field path like a.b or measured_currents[1]")
        return v


class FieldStreams(_Model):
    """Wheel rates (rad/s after ``scale``) and motor currents (A after ``scale``) from message
    fields; currents are interpolated onto the wheel-rate stamps. Wheel rates given here
    replace the JointState stream; currents here replace JointState's effort."""

    wheel_rates: FieldSource | None = None
    currents: FieldSource | None = None


class SensorConfig(_Model):
    """Sensor topics and extrinsics (body frame: x forward, y left, z up; REP-103)."""

    topics: TopicConfig = TopicConfig()
    fields: FieldStreams = FieldStreams()
    wheel_joint_names: tuple[str, str, str, str] = (
        "front_left_wheel",
        "rear_left_wheel",
        "front_right_wheel",
        "rear_right_wheel",
    )
    stereo: StereoCalibrationConfig | None = None
    cam_xyz_m: tuple[float, float, float] = Field(
        (0.30, 0.0, 0.80), description="left camera centre in the body frame"
    )
    cam_pitch_down_deg: float = Field(20.0, description="downward tilt of the optical axis")
    cam_roll_deg: float = 0.0
    cam_yaw_deg: float = 0.0
    imu_rpy_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="IMU mounting rotation, body from IMU, RPY (Eq. 14 order)"
    )
    gnss_lever_arm_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="GNSS antenna position in the body frame"
    )
    wheel_rate_samples: Literal["interval_mean", "instant"] = Field(
        "interval_mean",
        description=(
            "what a wheel-rate (or odometry-twist) sample is: the mean over the sample period "
            "that ends at its stamp (count differences, as encoder firmware and ROS wheel "
            "controllers report it) or the rate at the stamp"
        ),
    )

    def T_body_cam(self) -> np.ndarray:  # noqa: N802 (frame naming convention)
        """4x4 pose of the left camera's optical frame (x right, y down, z forward) in the body."""
        # optical axes expressed in a level, forward-looking body-aligned frame
        R_level_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        R_body_level = rpy_to_matrix(
            math.radians(self.cam_roll_deg),
            math.radians(self.cam_pitch_down_deg),
            math.radians(self.cam_yaw_deg),
        )
        T = np.eye(4)
        T[:3, :3] = R_body_level @ R_level_opt
        T[:3, 3] = self.cam_xyz_m
        return T

    def R_body_imu(self) -> np.ndarray:  # noqa: N802
        """3x3 rotation from the IMU frame to the body frame."""
        return rpy_to_matrix(*np.radians(self.imu_rpy_deg))


class PatchConfig(_Model):
    """Ground patches: the chassis footprint, cut every ``travel_m`` of travel, and time
    windows where the vehicle does not travel (``mode``)."""

    length_m: float = Field(0.70, gt=0)
    width_m: float = Field(0.70, gt=0)
    travel_m: float = Field(0.70, gt=0)
    mode: Literal["travel", "time", "auto"] = Field(
        "travel",
        description=(
            "travel: a patch every travel_m (the paper's); time: windows of window_s; auto: "
            "travel patches, and time windows where the vehicle stands or turns on the spot"
        ),
    )
    window_s: float = Field(2.0, gt=0, description="length of a time window (s)")
    window_overlap: float = Field(
        0.0, ge=0, lt=1, description="fraction of a window shared with the next (0.5: half)"
    )
    still_speed_m_s: float = Field(
        0.05, gt=0, description="auto: slower mean travel speed over a window is not travel"
    )
    min_points: int = Field(50, ge=0, description="fewer stereo points: colour/geometry flagged")
    min_samples: int = Field(5, ge=0, description="fewer IMU/wheel samples: proprio flagged")
    # Turning patches (issue 15): the paper measures slip in straight motion only; a
    # skid-steer turn makes the wheels skid sideways and the sides slip apart, so f_r and slip
    # on a turning patch measure something else. 3 deg/s: the straight-patch limit on
    # the real Husky bag (mean |yaw rate| below it); at 0.5 m/s it is a 10 m turn radius.
    # Time windows (mode time / auto) are never flagged turning: they are cut where the
    # vehicle stands or spins on the spot, and a spin run has nothing else to train on.
    turning_rate_deg_s: float = Field(
        3.0, gt=0, description="|mean gyro yaw rate| over a patch above this: turning (deg/s)"
    )
    turning_exclude: bool = Field(
        True,
        description=(
            "leave turning patches out of the slip study and of proprio training (the "
            "paper's straight-motion condition); false keeps them"
        ),
    )


class VOConfig(_Model):
    """Stereo visual odometry (furrow.estimation.vo). Pixels px, metres, degrees, seconds."""

    # features
    max_features: int = Field(1500, gt=0, description="corner budget per keyframe")
    detector: Literal["fast", "gftt"] = "fast"
    fast_threshold: int = Field(20, gt=0)
    bucket_px: int = Field(50, gt=4, description="bucket side; budget spread evenly over them")
    min_feature_distance_px: int = Field(8, ge=1)
    # tracking and stereo matching
    highpass_sigma_px: float = Field(
        5.0,
        ge=0,
        description=(
            "images minus their Gaussian blur of this sigma before tracking and matching "
            "(robust to exposure changes and cloud shadows; 0: off)"
        ),
    )
    track_from: Literal["keyframe", "previous"] = Field(
        "keyframe",
        description=(
            "KLT from the keyframe's image to each frame, or chained frame to frame (chaining "
            "a slow vehicle's sub-pixel steps accumulates LK's sub-pixel bias)"
        ),
    )
    klt_window_px: int = Field(9, ge=5)
    klt_levels: int = Field(3, ge=0)
    klt_max_error: float = Field(30.0, gt=0, description="max mean abs grey difference")
    track_bias_correction: bool = Field(
        True,
        description=(
            "correct each track for the texture centroid of its window times the local flow "
            "gradient (estimation.stereo_frontend.window_bias)"
        ),
    )
    track_affine: bool = Field(
        True,
        description=(
            "refine each track under the local affine warp of its neighbours' flow and drop "
            "the tracks that cannot be (estimation.affine_track.refine_affine; replaces "
            "track_bias_correction when on): tracked from the keyframe the ground's image "
            "expands, and LK's single shift came out short (simulated ploughed, a 0.2 m step: "
            "-0.29 % of the flow with the window-bias correction, -0.03 % refined). VO scale "
            "error with the true disparity offset, seed 1, full runs, concrete / dirt road / "
            "unploughed / gravel / ploughed: off +0.015 / -0.021 / -0.037 / -0.035 / -0.249 %, "
            "on -0.004 / -0.043 / -0.007 / -0.010 / -0.014 % (bench/vo_scale_sim.py); KITTI "
            "drift 0.621 % (0.635 % off), 21.3 pairs/s (20.8 off; bench/vo_kitti.py, the tracking "
            "stage 10.7 ms per pair against 5.6 off: the fit and 81 bilinear samples per track "
            "and iteration)"
        ),
    )
    stereo_window_px: int = Field(9, ge=5, description="LK window of the left-right matches")
    stereo_levels: int = Field(4, ge=0, description="pyramid levels for unguided matches")
    stereo_max_dy_px: float = Field(1.0, gt=0, description="max distance to the epipolar line")
    stereo_lr_check_px: float = Field(0.5, gt=0, description="left-right consistency")
    stereo_gate_px: float = Field(3.0, gt=0, description="max disparity minus prediction")
    stereo_current: Literal["match", "track"] = Field(
        "match",
        description=(
            "a frame's right positions: matched left-right afresh, or tracked from the "
            "keyframe's right matches in the right image (the disparity change then shares the "
            "keyframe match's bias; on 20 s simulated runs with the true offset: ploughed "
            "-0.26 % vs -0.30 %, dirt road -0.05 % vs -0.00 %: no clear gain)"
        ),
    )
    stereo_bias_correction: bool = Field(
        True,
        description=(
            "correct each match's disparity for the texture centroid of its window times the "
            "local disparity gradient (the window's bias on the ground, which passes for a "
            "disparity offset; estimation.stereo_frontend.window_bias)"
        ),
    )
    min_disparity_px: float = Field(1.0, gt=0)
    # motion
    pnp: Literal["pycolmap", "opencv"] = Field(
        "opencv", description="same final accuracy, 3x faster (bench/pnp_compare.py)"
    )
    pnp_threshold_px: float = Field(2.0, gt=0)
    pnp_max_iterations: int = Field(200, gt=0)
    refine_huber_px: float = Field(1.0, gt=0)
    refine_outlier_px: float = Field(2.0, gt=0)
    refine_gate_sigma: float = Field(
        4.0, ge=0, description="drop observations beyond this many measured sigmas (0: off)"
    )
    refine_iterations: int = Field(8, gt=0)
    sigma_floor_px: float = Field(0.05, gt=0, description="floor of the image-position noise")
    disparity_sigma_floor_px: float = Field(0.1, gt=0, description="floor of the disparity noise")
    disparity_sigma_inflation: float = Field(
        2.0,
        ge=1,
        description=(
            "factor on the disparity noise seen in the residuals: a point's matching error "
            "repeats in both frames (correlation ~0.75 measured on synthetic pairs at keyframe "
            "spacing), so the residuals show ~sqrt(1 - 0.75) = 1/2 of it"
        ),
    )
    model_trans_sigma_frac: float = Field(
        0.0,
        ge=0,
        description=(
            "added translation noise per axis, fraction of the step (calibration error; the "
            "image-noise covariance is consistent on the simulator with 0)"
        ),
    )
    model_rot_sigma_deg: float = Field(0.0, ge=0, description="added rotation noise per axis")
    covariance_scale: float = Field(
        3.0,
        gt=0,
        description=(
            "multiplies each motion's image-noise covariance (before the model_* terms). The "
            "two-view refinement's covariance counts every observation's noise as independent "
            "and new in each step, but the errors of consecutive motions are positively "
            "correlated (over chains of motions the NEES grows faster than independent steps "
            "allow: part of a feature's error persists while it is tracked, e.g. its texture or a "
            "moving cloud shadow), which no per-step model sees. Measured on furrow.sim "
            "against its exact poses (bench/consistency_sim.py: mixed and parcels, seeds 1-5, "
            "320x240) with scale 1: NEES per motion 11.5 (mixed) and 11.9 (parcels) for 6 dof, "
            "over chains of 4 motions (about one 0.7 m patch) 19.4 and 20.6; 3 puts them at "
            "3.8-4.0 and 6.5-6.9 (the graph's roll-pitch NEES and fused ATE also improve). 1 is "
            "the image-noise model alone (consistent on furrow.sim without its appearance "
            "effects); the graph's own graph.vo_covariance_scale multiplies on top"
        ),
    )
    estimate_disparity_offset: bool = Field(
        True,
        description=(
            "estimate a stereo disparity offset (true = measured + offset) jointly with each "
            "motion, carried from frame to frame as a random walk (self-calibration: a wrong "
            "offset makes near and far points disagree under the motion)"
        ),
    )
    disparity_offset_backcorrect: bool = Field(
        False,
        description=(
            "move every motion to the offset's final estimate, to first order (off: on 20 s "
            "simulated runs the final estimate was no better than the running ones, and a "
            "noisy one moved the whole run; KITTI drift 0.664 % vs 0.641 % without)"
        ),
    )
    offset_from_calibration: bool = Field(
        True,
        description=(
            "with a calibration that holds the rig's disparity offset (furrow calibrate on "
            "reference runs with images), hold the offset fixed at it instead of estimating "
            "it again (CalibrationConfig.vo_settings): the VO/wheel ratio lambda is calibrated "
            "for that offset"
        ),
    )
    disparity_offset_px: float = Field(0.0, description="known offset, or the estimate's start")
    disparity_offset_prior_sigma_px: float = Field(0.5, gt=0, description="sigma of the start")
    disparity_offset_walk_px: float = Field(
        0.0,
        ge=0,
        description=(
            "random walk of the offset per frame (sigma); 0 = a constant of the rig, estimated "
            "ever more tightly (KITTI: drift 0.656 % vs 0.682 % with 0.01; furrow.sim mixed "
            "route: VO ATE 0.022 m vs 0.027 m)"
        ),
    )
    min_inliers: int = Field(30, ge=6, description="fewer: the frame is flagged as failed")
    max_speed_m_s: float = Field(40.0, gt=0, description="faster steps are flagged as failed")
    max_rotation_rate_deg_s: float = Field(120.0, gt=0)
    max_lost_frames: int = Field(5, ge=0, description="failures in a row before a new segment")
    # keyframes: a new one when any of these is reached
    min_keyframe_motion_m: float = Field(0.20, ge=0)
    min_keyframe_rotation_deg: float = Field(2.0, ge=0)
    max_keyframe_interval_s: float = Field(1.0, gt=0)
    keyframe_min_tracked_fraction: float = Field(0.5, ge=0, le=1)

    def held_at(self, offset_px: float) -> VOConfig:
        """These settings with the disparity offset held fixed at ``offset_px`` (px of the
        images it runs on), not estimated: how a calibrated rig's VO runs."""
        return self.model_copy(
            update={"estimate_disparity_offset": False, "disparity_offset_px": float(offset_px)}
        )


GNSS_BIAS_PROFILES: dict[str, tuple[float, float, float]] = {
    # (sigma horizontal m, sigma vertical m, time constant s): the Gauss-Markov parts of
    # furrow.sim's GNSS profiles (furrow/sim/settings.py GNSS_PROFILES, sources there)
    "rtk": (0.01, 0.01, 30.0),
    "sbas": (0.5, 1.1, 120.0),
    "consumer": (1.5, 3.75, 180.0),
}
"""Default GNSS bias process per receiver class (graph.gnss_bias)."""


class GraphConfig(_Model):
    """Factor graph (furrow.graph)."""

    smoother: Literal["batch", "fixed_lag"] = "batch"
    slip_random_walk_sigma_per_sqrt_m: float = Field(
        0.05,
        gt=0,
        description=(
            "slip random-walk noise per sqrt(m) of wheel travel (random_walk; with "
            "level_adaptive, the first pass and the ceiling)"
        ),
    )
    slip_process: Literal["random_walk", "level_adaptive"] = Field(
        "level_adaptive",
        description=(
            "random_walk: one process noise (slip_random_walk_sigma_per_sqrt_m) for the whole "
            "run; level_adaptive: a second pass whose noise follows the slip's local level "
            "(slip_level_* fields), so that slip pools on firm ground and still moves on soft"
        ),
    )
    slip_level_relative_sigma_per_sqrt_m: float = Field(
        0.4,
        gt=0,
        description=(
            "level_adaptive: random-walk noise per sqrt(m) as a fraction of the local slip "
            "level (soil strength, hence slip, varies by tens of percent over metres)"
        ),
    )
    slip_level_sigma_min_per_sqrt_m: float = Field(
        0.001, gt=0, description="level_adaptive: floor of the random-walk noise per sqrt(m)"
    )
    slip_level_window_m: float = Field(
        1.0, gt=0, description="level_adaptive: half-width (m of travel) of the level's mean"
    )
    slip_level_jump_gain: float = Field(
        1.0,
        ge=0,
        description=(
            "level_adaptive: weight of the first pass's local slip change (a terrain boundary) "
            "in the random-walk noise; 0 follows the level alone"
        ),
    )
    slip_level_passes: int = Field(
        2,
        ge=1,
        le=5,
        description=(
            "level_adaptive: passes whose walk follows the level, each taking the level from "
            "the pass before (the first from the run-wide walk's pass). That pass's slip is "
            "noisy (0.27 %% rms off the truth on furrow.sim's mixed seed 1 under RTK, 0.09 %% "
            "after): its level and jumps made the walk 1.4x the truth's, the walk the truth's "
            "slip gives; a second level pass takes it to 1.0x and a third changes it by 2 %%"
        ).replace("%%", "%"),
    )
    slip_random_walk_kernel: Literal["none", "huber", "cauchy"] = Field(
        "none",
        description=(
            "robust kernel on the slip's random-walk steps: pools slip within a terrain and "
            "still lets it jump at a boundary"
        ),
    )
    robust_kernel: Literal["huber", "cauchy", "none"] = "huber"
    robust_quantile: float = Field(
        0.95, gt=0, lt=1, description="kernel threshold: this chi^2 quantile of the factor's dim"
    )
    use_vo: bool = Field(True, description="put VO steps in the graph when there are any")
    vo_covariance_scale: float = Field(
        1.0, gt=0, description="multiplies the VO covariances (a VO that under-reports its noise)"
    )
    use_gnss: bool = Field(True, description="put GNSS fixes in the graph when the log has any")
    vo_scale: Annotated[
        Literal["off", "with_gnss", "always"],
        YAML_OFF,
    ] = Field(
        "with_gnss",
        description=(
            "the VO's scale, one latent constant for the run, in the batch smoother: with_gnss "
            "estimates it when GNSS is in the graph (GNSS observes it) and otherwise keeps it at "
            "its prior mean (the calibration's, or 0) as a consider parameter whose prior goes "
            "into every travel-reduction sigma; always also estimates it without GNSS (biased "
            "towards a short VO by the weak prior: for experiments); off leaves it out"
        ),
    )
    vo_scale_prior_sigma: float = Field(
        0.01, gt=0, description="prior sigma of the VO's scale error (fraction)"
    )
    vo_scale_min_information: float = Field(
        0.75,
        ge=0,
        le=1,
        description=(
            "with_gnss: the share of the VO scale's posterior information that must come from "
            "the fixes (1 - its posterior variance with them / without them) for the scale to "
            "be estimated; below it the scale stays at its prior mean as a consider parameter, "
            "as without GNSS. On furrow.sim's runs an RTK receiver gives 99-100 %; SBAS 16 % "
            "over 17 m, 45-55 % over 50-110 m, 83 % over 300 m; consumer 3-38 %. A partly "
            "observed scale is pulled short by the slip random walk and the wheel counts "
            "(furrow.graph.voscale): estimated at 38-55 % the fused path came out worse than "
            "VO alone on 3 of 6 runs, at 83-87 % better on 3 of 3"
        ),
    )
    vo_tilt_drift: Annotated[
        Literal["off", "rtk", "with_gnss", "always"],
        YAML_OFF,
    ] = Field(
        "rtk",
        description=(
            "the VO's roll and pitch drift per metre as a latent of the batch smoother: rtk "
            "when the fixes in the graph are an RTK receiver's (furrow.graph.gnssbias."
            "receiver_class): their cm heights hold the pitch against the VO's drift, and a "
            "turn then rolls the body unless the drift takes the difference (furrow.sim's "
            "parcels: roll 0.84 deg off without it); with fixes that wander by metres, or "
            "none, the pull is 0.2 deg and the drift only trades the VO's shape against the "
            "attitude factors' correlated errors (the tilt sigma then 2.5-3x the error; "
            "high-slip without GNSS, no drift in its VO: fused ATE 0.81 -> 1.03 x VO's); "
            "with_gnss with fixes of any class, always also without, off never"
        ),
    )
    vo_tilt_drift_sigma_deg_per_m: float = Field(
        0.1,
        gt=0,
        description=(
            "prior sigma of the VO's roll and pitch drift per metre driven (batch smoother), a "
            "latent the attitude factors, the gyro and GNSS observe: "
            "a stereo rig slightly off bends the ground it sees and its rotations drift "
            "(furrow.sim's parcels: 0.03-0.04 deg/m in pitch, which without it pulled the "
            "smoothed roll 0.8 deg off in turns; furrow.graph.voscale)"
        ),
    )
    vo_tilt_drift_walk_deg_per_m_sqrt_m: float = Field(
        0.0025,
        ge=0,
        description=(
            "random walk of the VO's tilt drift per sqrt(m) of VO steps (nodes every 5 m): "
            "the drift follows the scene (furrow.sim's parcels: 0.01-0.08 deg/m from one 10 m "
            "to the next); 0 keeps one drift for the whole run. On bench/consistency_sim.py's "
            "RTK runs (seeds 1-5), 0.0025: roll-pitch NEES/dof 0.55-0.59, mean roll +0.02 / "
            "+0.03 deg (mixed / parcels); 0.005: 0.47-0.48, -0.01 / +0.02 deg (both with the "
            "attitude sigma at 1 deg). With the sigma from the IMU's covariance (0.2 deg): "
            "0.0025 gives 0.52 / 0.65, 0.001 0.54 / 0.69, 0.0005 and 0 0.55 / 0.69, mean roll "
            "and pitch within 0.02 deg in each: the walk no longer sets the width"
        ),
    )
    keyframe_rate_hz: float = Field(
        8.5, gt=0, description="keyframe rate without VO, and inside VO gaps"
    )
    gnss_snap_ms: float = Field(
        5.0, ge=0, description="a fix this close to a keyframe is put on it, else it adds one"
    )
    gnss_bias: Annotated[
        Literal["auto", "off", "rtk", "sbas", "consumer"],
        YAML_OFF,
    ] = Field(
        "auto",
        description=(
            "a Gauss-Markov GNSS bias per fix keyframe (batch smoother): a receiver class "
            "gives the defaults of the gnss_bias_* settings below; auto = the class of the "
            "log's receiver (its NavSatStatus and reported covariance: "
            "furrow.graph.gnssbias.receiver_class), white fixes under the fixed-lag smoother "
            "(its windows carry no bias); off = white fixes"
        ),
    )
    gnss_bias_sigma_h_m: float | None = Field(
        None, gt=0, description="bias std per horizontal axis (m); None: the class's"
    )
    gnss_bias_sigma_v_m: float | None = Field(
        None, gt=0, description="bias std, vertical (m); None: the class's"
    )
    gnss_bias_corr_s: float | None = Field(
        None, gt=0, description="bias time constant (s); None: the class's"
    )
    gnss_covariance_inflation: float = Field(
        1.0,
        gt=0,
        description=(
            "multiplies the NavSatFix covariance (a variance factor: 4 doubles the sigmas); "
            "consumer receivers often report sigmas 2x too small"
        ),
    )
    gnss_horizontal_sigma_min_m: float = Field(
        0.0,
        ge=0,
        description=(
            "floor of the GNSS horizontal sigma per axis (after the inflation); 0 keeps the "
            "reported one"
        ),
    )
    gnss_vertical_sigma_min_m: float = Field(
        0.0,
        ge=0,
        description=(
            "floor of the GNSS vertical sigma: a cheap receiver's altitude can be far worse "
            "than its covariance says (the Husky bag's wanders by 40 m); 0 keeps the reported one"
        ),
    )
    wheel_travel_sigma_frac: float = Field(
        0.002,
        gt=0,
        description=(
            "accumulating error of the wheel travel per keyframe step (fraction): the "
            "encoders' rate noise and the sides' counts; tyre deflection and uneven ground are "
            "part of the travel reduction itself (zero-condition radius), which the slip's walk "
            "follows. 0.01 until issue 24, a first guess: on furrow.sim's runs the travel "
            "against (1 - true TR) x the true path, less the latch jitter, wanders by "
            "0.25-0.33 %% per 0.05 m step, most of it the true slip's own short-scale change, "
            "and 1 %% made the slip sigma 1.6x its error (99.8-100 %% of keyframes within 2 "
            "sigma with RTK; 98.5-98.8 %% at 0.2 %%, bench/consistency_sim.py)"
        ).replace("%%", "%"),
    )
    wheel_count_jitter_s: float = Field(
        0.001,
        ge=0,
        description=(
            "timing jitter of the encoder counts' latch (s): a non-accumulating error of the "
            "counted travel of speed x jitter at each keyframe"
        ),
    )
    wheel_sigma_floor_m: float = Field(
        0.001, gt=0, description="floor of the lateral and vertical step noises (m)"
    )
    nonholonomic_sigma_frac: float = Field(
        0.05, gt=0, description="lateral / vertical step displacement noise (fraction of travel)"
    )
    gyro_noise_rad_s_sqrt_hz: float = Field(0.005, gt=0, description="gyro white noise")
    gyro_bias_prior_rad_s: float = Field(0.01, gt=0, description="prior sigma of the gyro bias")
    gyro_bias_rw_rad_s_sqrt_s: float = Field(
        1e-4, gt=0, description="random walk of the gyro bias per sqrt(s)"
    )
    wheel_yaw_sigma_frac: float = Field(
        0.3, gt=0, description="yaw-change error when the yaw comes from the wheels (no gyro)"
    )
    attitude_sigma_deg: Annotated[float, Field(gt=0)] | Literal["auto"] = Field(
        "auto",
        description=(
            "IMU orientation roll/pitch noise (deg, 1 sigma) of the attitude factors; auto = "
            "what the log's IMU reports, its sensor_msgs/Imu orientation_covariance (the roll "
            "and pitch variances in the body frame, median over the samples: "
            "furrow.graph.imu.orientation_sigma_from_log), else attitude_sigma_default_deg. "
            "A fixed 1 deg was 5x furrow.sim's 0.2 deg and left the roll-pitch NEES/dof at "
            "0.19-0.30 on bench/consistency_sim.py (target 0.5-2)"
        ),
    )
    attitude_sigma_default_deg: float = Field(
        1.0,
        gt=0,
        description=(
            "attitude_sigma_deg under auto when the log gives no orientation covariance (none, "
            "ROS's all-zero 'unknown', or only in some samples), deg: 1 deg, the loose end of "
            "what MEMS AHRS units state for dynamic roll/pitch (0.2-1 deg), as an unknown "
            "IMU's attitude is better too loose than too tight"
        ),
    )
    attitude_correlation_s: float = Field(
        5.0,
        ge=0,
        description=(
            "correlation time of the IMU's roll/pitch errors: the attitude factors inside one "
            "share one measurement's information (0 = independent per keyframe)"
        ),
    )
    accel_tilt_sigma_deg: float = Field(
        1.0, gt=0, description="accelerometer tilt noise when quasi-static"
    )
    accel_dynamics_gain: float = Field(
        1.0, ge=0, description="tilt noise growth per g of unexplained dynamics"
    )
    slip_prior_sigma: float = Field(0.3, gt=0, description="prior on the first slip (about 0)")
    first_pose_sigma_m: float = Field(0.01, gt=0, description="prior on the first position")
    first_yaw_sigma_deg: float = Field(1.0, gt=0, description="prior on the first heading")
    max_iterations: int = Field(30, gt=0)
    relative_tolerance: float = Field(1e-7, gt=0, description="stop when the cost drops less")
    fixed_lag_s: float = Field(
        20.0, gt=0, description="fixed-lag mode: every state is smoothed with >= this future"
    )
    covariances: Literal["slip", "slip+pose", "none"] = Field(
        "slip+pose", description="which marginal covariances to compute"
    )
    # --- VO-only graph (a log with stereo but no wheel data: issue 16)
    motion_prior_accel_m_s2_sqrt_hz: float = Field(
        2.0,
        gt=0,
        description=(
            "VO-only graph: white-noise acceleration of the constant-velocity prior between "
            "consecutive keyframe steps, m/s^2/sqrt(Hz): the steps' mean velocities may differ "
            "by this x sqrt(dt) (0.63 m/s at 10 Hz, several times a VO step's own sigma, so "
            "the prior bridges failed steps without fighting the VO)"
        ),
    )
    motion_prior_angular_accel_rad_s2_sqrt_hz: float = Field(
        1.0,
        gt=0,
        description="VO-only graph: the same for the angular velocity, rad/s^2/sqrt(Hz)",
    )

    def resolved_gnss_bias(self, receiver_class: str | None = None) -> str:
        """``off`` or the receiver class whose bias model the graph uses: ``gnss_bias``
        itself, or under ``auto`` ``receiver_class`` (the run's, from its fixes), ``off``
        without one (no fixes) and under the fixed-lag smoother (its windows carry no bias)."""
        if self.gnss_bias != "auto":
            return self.gnss_bias
        if self.smoother != "batch" or receiver_class is None:
            return "off"
        if receiver_class not in GNSS_BIAS_PROFILES:
            raise ValueError(f"unknown GNSS receiver class {receiver_class!r}")
        return receiver_class

    def gnss_bias_process(
        self, receiver_class: str | None = None
    ) -> tuple[float, float, float] | None:
        """(sigma horizontal m, sigma vertical m, time constant s) of the GNSS bias, or None
        when it resolves to off (:meth:`resolved_gnss_bias`, ``receiver_class`` the run's
        under ``auto``): the receiver class's defaults (GNSS_BIAS_PROFILES) with the
        gnss_bias_* settings that are given."""
        name = self.resolved_gnss_bias(receiver_class)
        if name == "off":
            return None
        h, v, tau = GNSS_BIAS_PROFILES[name]
        return (
            self.gnss_bias_sigma_h_m or h,
            self.gnss_bias_sigma_v_m or v,
            self.gnss_bias_corr_s or tau,
        )


class FeatureConfig(_Model):
    """Terrain features (furrow.features)."""

    load_compensation: Literal["none", "paper", "extended"] = Field(
        "extended",
        description=(
            "F_z in f_r (Eq. 13): none = W/4 per wheel; paper = Eqs. 18-21 at the tilt; "
            "extended = paper, with the grade and inertial force m f_x removed from the traction "
            "(the default: +3 points of classifier accuracy on the Vulpi runs, see "
            "furrow.features.proprio)"
        ),
    )
    standing_excluded: bool = Field(
        True,
        description=(
            "in a travel patch, the f_r, current, a_z and vibration-band statistics leave out "
            "the samples where the vehicle stands (mean wheel speed below "
            "patches.still_speed_m_s): a stop inside a patch otherwise dilutes its vibration "
            "energy with seconds of none and its f_r with a standing current, and the patch "
            "looks like smoother ground (the demo's test route: its one patch with the 3 s "
            "stop, 9.6 s long against 1.4 s, was called ploughed by the fused sets; training "
            "runs have no stop). False: every sample, as before issue 25"
        ),
    )
    tilt_lowpass_hz: float = Field(
        0.5,
        ge=0,
        description=(
            "cut-off of the zero-phase low-pass on the accelerometer before roll/pitch are "
            "taken from it (0 = none); vibration above it is not tilt"
        ),
    )
    az_lowpass_hz: float = Field(
        2.0,
        ge=0,
        description=(
            "cut-off of the zero-phase low-pass on the vertical acceleration before its patch "
            "RMS/std (0 = none): the body motion the paper's a_z features describe, not the "
            "drivetrain vibration above it"
        ),
    )
    ground_range_m: float = Field(
        6.0,
        gt=0,
        description=(
            "stereo ground points are matched out to this depth (m): the near-range ground map "
            "and the patches' colour and geometry (a camera mounted high sees the ground only "
            "farther out: the KITTI preset sets 12 m)"
        ),
    )
    joint_patch_slip_sigma: bool = Field(
        False,
        description=(
            "add slip_sigma, the sigma of each patch's mean slip from the graph's joint "
            "posterior (batch smoother; one more elimination, ~1 s per 10 minutes of run); "
            "slip_sigma_mean, the mean keyframe sigma, is its upper bound and within a few "
            "percent of it on furrow.sim's runs"
        ),
    )


class ClassifierConfig(_Model):
    """Terrain classifier (furrow.classify)."""

    features: str = Field(
        "colour+colour_inv+proprio_ext",
        description=(
            "feature sets: colour, colour_ext, colour_inv, geometric, proprio, proprio_ext, "
            "proprio_dist, all, a+b. The default adds the light-invariant colour_inv to the "
            "paper's 12 colour moments and the extended proprio set: on the demo's test route "
            "(8 out-and-back training runs, held out, late fusion) 93.5 % of the patches "
            "against 80.6 % for colour+proprio_ext (issue 25, README 'Terrain classifier'); "
            "the paper's "
            "colour+proprio, whose three a_z/f_r features follow the driving direction across "
            "furrows, stays available by name"
        ),
    )
    C: float = Field(1.0, gt=0, description="linear SVM regularisation")
    class_weight: Literal["balanced"] | None = None
    flagged: Literal["route", "drop"] = Field(
        "route",
        description=(
            "patches missing a feature set: route = classify with a sub-model trained on the "
            "sets they have; drop = leave them unclassified"
        ),
    )
    n_splits: int = Field(5, ge=2, description="folds of the cross-validation protocols")
    random_state: int = Field(0, description="seed of the fold shuffling and score calibration")
    balance_runs: bool = Field(
        True,
        description=(
            "weight each training patch so that every run of a class weighs the same (a long "
            "run no longer outvotes the others of its class); class totals are kept"
        ),
    )
    fusion: Literal["late", "stack", "concat"] = Field(
        "late",
        description=(
            "several feature sets: late = a log-linear pool of the per-set sub-models' and the "
            "joint SVM's calibrated probabilities, weighted by their grouped-by-run out-of-fold "
            "log loss (a set that does not transfer between the training runs gets a small "
            "weight or none; out of fold the pool is never below its best member; needs two "
            "classes with two runs, else the joint SVM); stack = a logistic regression on their "
            "out-of-fold decision values, used only when more than 2 standard errors better "
            "(three runs of every class; it never engaged on the data measured); concat = one "
            "SVM on all the columns (the paper's)"
        ),
    )
    reject_below: float | None = Field(
        None,
        gt=0,
        lt=1,
        description=(
            "label a patch 'unknown' when the calibrated probability of its predicted class is "
            "below this (None: off, every classified patch keeps its label)"
        ),
    )


class MapConfig(_Model):
    """Terrain map exports (furrow.mapping)."""

    voxel_size_m: float = Field(0.05, gt=0)
    geodetic_origin_lla: tuple[float, float, float] | None = Field(
        None,
        description=(
            "(lat_deg, lon_deg, alt_m) of the world origin for runs without GNSS; with it the "
            "GeoJSON is WGS84, without it local metres. A run's own GNSS origin wins."
        ),
    )
    local_yaw_deg: float = Field(
        0.0,
        description=(
            "with geodetic_origin_lla: angle from East to the world x axis, counter-clockwise "
            "(0 when the world frame is ENU, as it is for runs with GNSS)"
        ),
    )
    point_layer_radius_m: float = Field(
        1.0,
        gt=0,
        description="ground points within this horizontal distance of the path get its layers",
    )
    far_range: bool = Field(
        True,
        description=(
            "far-range terrain map (issue 16): carry the near-range labels to all the ground "
            "the stereo camera sees, as raster layers (map_*.tif); needs stereo"
        ),
    )
    far_range_m: float = Field(
        20.0, gt=0, le=60, description="farthest ground labelled from its appearance (m)"
    )
    cell_m: float = Field(0.25, gt=0, description="cell of the raster layers (m)")
    far_range_spacing_m: float = Field(
        1.0,
        gt=0,
        description="a keyframe is viewed for the far-range map each time the vehicle moves this",
    )
    far_range_stereo_m: float = Field(
        8.0,
        gt=0,
        description=(
            "far-range tiles nearer than this are put on the ground by their stereo depth, "
            "farther ones by the keyframe's fitted ground plane (m)"
        ),
    )
    far_range_tile_px: int = Field(
        16,
        ge=4,
        description=(
            "far-range tile side (px) at 320 px image width, scaled with the width; far rows "
            "get shorter tiles (down to 4 px) so a tile spans at most ~15 % of its range"
        ),
    )
    far_range_model: Literal["hgb", "linear"] = Field(
        "hgb",
        description=(
            "far-range tile model (furrow.farrange.model): hgb = gradient boosting with the "
            "range as a feature, linear = logistic regression with range-bin interactions; on "
            "the simulated parcels hgb was right on 67.7 % of the 10-20 m cells against 57.0 % "
            "(true near-range labels, bench/far_range.py)"
        ),
    )
    mcap: bool = Field(
        True,
        description=(
            "write results.mcap (Foxglove schemas, the log's clock) and foxglove_layout.json "
            "beside the other outputs (furrow.mapping.mcap)"
        ),
    )


class CalibrationRunRecord(_Model):
    """One reference run a calibration used: its name, where it was read, its checksum."""

    name: str
    path: str
    sha256: str | None = None
    straight_m: float | None = None


class CalibrationConfig(_Model):
    """The vehicle's calibration, as written by ``furrow calibrate`` (a config overlay).

    Rolling radii are the zero-condition radii r0 (ASABE S296: travel per radian of wheel
    rotation on a hard surface with no drawbar pull) per side. ``vo_scale`` is lambda, true
    camera translation = (1 + lambda) x the VO's. ``covariance`` (3 x 3) is the joint
    covariance of [rho_left, rho_right, lambda], with rho = r0 / wheel_radius_m - 1; the
    graph puts it as the prior of its latent constants. Without a calibration
    (``calibrated: false``) the graph uses a wide prior (vehicle.rolling_radius_sigma_frac,
    graph.vo_scale_prior_sigma) and every travel-reduction sigma carries it.
    """

    calibrated: bool = False
    reference: Literal["rtk_gnss", "distance", "vo_only"] | None = Field(
        None, description="what gave the absolute scale: RTK GNSS, a surveyed distance, none"
    )
    wheel_radius_m: float | None = Field(
        None, gt=0, description="the undeformed radius the counts were converted with"
    )
    rolling_radius_left_m: float | None = Field(None, gt=0)
    rolling_radius_right_m: float | None = Field(None, gt=0)
    vo_scale: float | None = Field(None, description="lambda (fraction); None: not calibrated")
    vo_scale_run_sigma: float = Field(
        0.001,
        ge=0,
        description=(
            "run-to-run spread of the VO's scale beyond the calibration (fraction): added to "
            "lambda's variance in every run; measured by the calibration when it has three or "
            "more runs, else this default. The VO's scale depends on the scene as well as on "
            "the rig: on furrow.sim's four train-* terrains (seeds 1-10, 320x240, the VO "
            "holding the calibration's disparity offset), (1 + lambda) x the VO's path over the "
            "truth's came out within -0.02..+0.23 %%, rms 0.09 %% (ploughed furrows the worst, "
            "+0.17 %% on average; bench/calibration_sim.py). Simulated only: no real log here "
            "has a calibration run with a camera. 0.003 before the offset was held (the VO "
            "re-estimating it on each ground: rms 0.17 %%)"
        ).replace("%%", "%"),
    )
    covariance: list[list[float]] | None = Field(
        None, description="3 x 3 covariance of [rho_left, rho_right, lambda]"
    )
    disparity_offset_px: float | None = Field(
        None,
        description=(
            "the stereo rig's disparity offset (true = measured + offset, px at "
            "disparity_offset_width_px), estimated by the VO on the reference runs; lambda is "
            "the scale of a VO that holds the offset at this value, and so is every field "
            "run's (VOConfig.offset_from_calibration). None: not calibrated"
        ),
    )
    disparity_offset_sigma_px: float | None = Field(
        None, ge=0, description="the reference VO's standard deviation of that estimate"
    )
    disparity_offset_width_px: int | None = Field(
        None, gt=0, description="width of the images the offset is in px of"
    )
    effective_track_m: float | None = Field(
        None, gt=0, description="skid-steer yaw-rate scale: (v_right - v_left) / yaw rate"
    )
    effective_track_std_m: float | None = Field(None, ge=0)
    loss_current_a: list[float] | None = Field(
        None,
        description=(
            "drivetrain loss current per side at zero speed [left, right] (A): motor no-load "
            "current and gearhead static friction"
        ),
    )
    loss_current_a_per_m_s: list[float] | None = Field(
        None, description="its growth with wheel speed omega r [left, right] (A per m/s)"
    )
    hard_surface_fr: float = Field(
        0.015,
        ge=0,
        description=(
            "rolling-resistance coefficient assumed for the reference's hard surface when the "
            "loss current is fitted (tyres on concrete 0.01-0.02: Wong, Theory of Ground "
            "Vehicles, Table 1.1)"
        ),
    )
    runs: list[CalibrationRunRecord] = Field(default_factory=list)
    furrow_version: str | None = None
    sha256: str | None = Field(None, description="checksum of the calibration's values")

    def vo_settings(self, vo: VOConfig, width_px: int) -> VOConfig:
        """``vo`` for a run whose images are ``width_px`` wide: with the calibration's
        disparity offset held fixed (scaled from its images' width: the offset is a shift of
        the principal points, in px) when the calibration has one and
        ``vo.offset_from_calibration`` is on, else ``vo`` itself. The offset is a constant of
        the rig; estimated again on each run it moved with the ground's texture (on
        furrow.sim's concrete reference 0.05-0.13 px more negative than on the fields), and
        lambda, calibrated with the reference's estimate, did not carry over."""
        if not (self.calibrated and vo.offset_from_calibration) or self.disparity_offset_px is None:
            return vo
        return vo.held_at(
            self.disparity_offset_px * width_px / (self.disparity_offset_width_px or width_px)
        )

    def constants_prior(
        self, vehicle: VehicleConfig, vo_scale_prior_sigma: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Prior mean (3,) and covariance (3, 3) of the graph's latent constants
        [rho_left, rho_right, lambda] (fractions), rho = r0 / vehicle.wheel_radius_m - 1.

        Calibrated: the calibration's values and covariance, lambda's variance grown by the
        run-to-run spread (and lambda's uncalibrated prior when the calibration has no VO
        scale). Uncalibrated: mean 0; the sides share ``rolling_radius_sigma_frac`` and each
        has its own ``rolling_radius_side_sigma_frac``; lambda ``vo_scale_prior_sigma``.
        """
        r = vehicle.wheel_radius_m
        sc, sd = vehicle.rolling_radius_sigma_frac, vehicle.rolling_radius_side_sigma_frac
        mean = np.zeros(3)
        cov = np.zeros((3, 3))
        cov[:2, :2] = sc**2 + np.diag([sd**2, sd**2])
        cov[2, 2] = vo_scale_prior_sigma**2
        if not self.calibrated:
            return mean, cov
        if self.rolling_radius_left_m is not None and self.rolling_radius_right_m is not None:
            mean[0] = self.rolling_radius_left_m / r - 1.0
            mean[1] = self.rolling_radius_right_m / r - 1.0
        if self.vo_scale is not None:
            mean[2] = self.vo_scale
        if self.covariance is not None:
            c = np.asarray(self.covariance, np.float64)
            if c.shape != (3, 3):
                raise ConfigError(
                    "calibration.covariance: must be 3 x 3 over [rho_l, rho_r, lambda]"
                )
            # the counts' radius is the config's; the calibration's fractions are of its own
            k = (self.wheel_radius_m or r) / r
            J = np.diag([k, k, 1.0])
            c = J @ c @ J.T
            if self.vo_scale is None:
                c[2, :2] = c[:2, 2] = 0.0
                c[2, 2] = vo_scale_prior_sigma**2
            cov = 0.5 * (c + c.T)
        if self.vo_scale is not None:
            cov[2, 2] += self.vo_scale_run_sigma**2
        return mean, cov


class FurrowConfig(_Model):
    """The whole resolved configuration of a furrow job."""

    vehicle: VehicleConfig = VehicleConfig()
    sensors: SensorConfig = SensorConfig()
    patches: PatchConfig = PatchConfig()
    vo: VOConfig = VOConfig()
    graph: GraphConfig = GraphConfig()
    features: FeatureConfig = FeatureConfig()
    classifier: ClassifierConfig = ClassifierConfig()
    map: MapConfig = MapConfig()
    calibration: CalibrationConfig = CalibrationConfig()

    @model_validator(mode="before")
    @classmethod
    def _vehicle_preset(cls, data: Any) -> Any:
        """Allow ``vehicle: husky_a200`` (a preset name) or ``vehicle: {preset: ..., ...}``."""
        if isinstance(data, dict):
            v = data.get("vehicle")
            if isinstance(v, str):
                data = {**data, "vehicle": _preset(v)}
            elif isinstance(v, dict) and "preset" in v:
                rest = {k: val for k, val in v.items() if k != "preset"}
                data = {**data, "vehicle": {**_preset(v["preset"]), **rest}}
        return data


def _preset(name: str) -> dict[str, Any]:
    if name not in VEHICLE_PRESETS:
        raise ValueError(f"unknown vehicle preset {name!r}; known: {', '.join(VEHICLE_PRESETS)}")
    return {"name": name, **VEHICLE_PRESETS[name]}


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the paper's Eq. 14 (angles in rad)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _format_validation(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "<root>"
    if first["type"] == "extra_forbidden":
        return f"{source}: unknown key '{loc}' (misspelt?); see `furrow config dump` for valid keys"
    return f"{source}: {loc}: {first['msg']}"


def config_from_dict(data: dict[str, Any] | None, source: str = "config") -> FurrowConfig:
    """Validate a plain mapping into a FurrowConfig.

    Raises:
        ConfigError: unknown key or invalid value, naming the key.
    """
    try:
        return FurrowConfig.model_validate(data or {})
    except ValidationError as err:
        raise ConfigError(_format_validation(err, source)) from None


def load_config(path: str | Path | list | tuple | None) -> FurrowConfig:
    """Load one YAML config file, or several overlays merged in order (a later file's keys
    win, section by section), over the defaults; ``None`` or ``[]`` gives the defaults.

    Raises:
        ConfigError: a file is missing, is not YAML, or has an unknown key or bad value.
    """
    paths = [] if path is None else list(path) if isinstance(path, list | tuple) else [path]
    merged: dict[str, Any] = {}
    for one in paths:
        merged = _deep_merge(merged, _read_yaml_mapping(Path(one)))
    source = ", ".join(str(p) for p in paths) or "config"
    return config_from_dict(merged, source)


def _read_yaml_mapping(p: Path) -> dict[str, Any]:
    if not p.is_file():
        raise ConfigError(f"{p}: config file not found; give an existing YAML file")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"{p}: cannot read the config ({err.strerror or err})") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{p}: not valid YAML ({str(err).splitlines()[0]})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file; give a YAML config") from None
    if data is not None and not isinstance(data, dict):
        raise ConfigError(f"{p}: the top level must be a mapping of sections")
    return data or {}


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def dump_config(cfg: FurrowConfig) -> str:
    """The resolved configuration as YAML text (loadable by :func:`load_config`)."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def config_hash(cfg: FurrowConfig) -> str:
    """A short stable hash of the resolved configuration (16 hex digits)."""
    return hashlib.sha256(dump_config(cfg).encode()).hexdigest()[:16]


# --- input presets: the rig of a dataset whose files do not describe it (issue 16)

INPUT_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # KITTI odometry: the left grey camera (cam0) 1.65 m above the road, looking forward and
    # level (Geiger et al., IJRR 2013, Fig. 3); the body origin on the road under it. From
    # that height the image's bottom row meets flat ground 6.2 m ahead, so ground points are
    # matched out to 12 m.
    "kitti": {
        "vehicle": {"preset": "vw_passat_kitti"},
        "sensors": {"cam_xyz_m": (0.0, 0.0, 1.65), "cam_pitch_down_deg": 0.0},
        "features": {"ground_range_m": 12.0},
    },
}
"""Per reader (``furrow.io.READERS`` name): the settings its inputs imply, applied by
:func:`with_input_preset` to whatever the user's config leaves unset."""


def with_input_preset(cfg: FurrowConfig, reader: str) -> tuple[FurrowConfig, str | None]:
    """``cfg`` with the :data:`INPUT_PRESETS` of ``reader`` in every field the user did not set
    (a config file's own values win: a field counts as set when a YAML overlay or the caller
    gave it; the vehicle is kept whole when the config names one), and a note saying what was
    applied, or None when nothing was.

    Raises:
        ConfigError: the preset does not validate (a bug in the preset table).
    """
    preset = INPUT_PRESETS.get(reader)
    if not preset:
        return cfg, None
    data = cfg.model_dump(mode="python")
    applied: list[str] = []
    for section, values in preset.items():
        if section == "vehicle":
            if "vehicle" not in cfg.model_fields_set:
                data["vehicle"] = values
                applied.append(f"vehicle {values.get('preset')}")
            continue
        have = getattr(cfg, section).model_fields_set
        for key, value in values.items():
            if key not in have:
                data[section][key] = value
                applied.append(f"{section}.{key} = {value}")
    if not applied:
        return cfg, None
    note = (
        f"{reader} input: its rig's settings were applied ({'; '.join(applied)}); "
        "set them in a config (-c) to override"
    )
    return config_from_dict(data, f"the {reader} input preset"), note
