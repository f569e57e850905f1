"""The feature-set registry: the column names of every feature set and modality.

It holds names only, so that the extractors (:mod:`furrow.features.colour`,
:mod:`~furrow.features.geometry`, :mod:`~furrow.features.proprio`) and the table helpers
(:mod:`furrow.features.table`) all import it without importing each other.
"""

from __future__ import annotations

__all__ = [
    "COLOUR_EXT_FEATURES",
    "COLOUR_FEATURES",
    "COLOUR_INV_FEATURES",
    "INV_LBP_SCALES",
    "LIT_KEEP_ABOVE",
    "LIT_MIN_SHARE",
    "SHADING_SIGMA_FRAC",
    "FEATURE_SETS",
    "GEOMETRIC_FEATURES",
    "ID_COLUMNS",
    "LBP_BINS",
    "MODALITIES",
    "OPTIONAL_FEATURES",
    "PROPRIO_DIST_FEATURES",
    "PROPRIO_EXT_FEATURES",
    "PROPRIO_FEATURES",
    "SPATIAL_BANDS_CYC_M",
    "SPATIAL_STEP_M",
    "VIBRATION_BANDS_HZ",
    "VIBRATION_CHANNELS",
]

_CHANNELS = ("c1", "c2", "c3")
_MOMENTS = ("mean", "var", "m3", "m4")
COLOUR_FEATURES: list[str] = [f"{c}_{m}" for c in _CHANNELS for m in _MOMENTS]
"""The paper's 12 colour features, channel-major: c1_mean, c1_var, c1_m3, c1_m4, c2_mean, ..."""

LBP_BINS = 10  # riu2 codes of an 8-neighbour pattern: 0..8 uniform, 9 non-uniform
COLOUR_EXT_FEATURES: list[str] = (
    [f"{c}_{m}_s4" for c in _CHANNELS for m in ("mean", "var")]
    + ["grad_mean", "grad_std"]
    + [f"lbp_{k}" for k in range(LBP_BINS)]
)
"""Extra colour/texture features of the ``colour_ext`` set (beyond :data:`COLOUR_FEATURES`)."""

INV_LBP_SCALES: tuple[int, ...] = (1, 2, 4)
"""Block sizes (px) of the grey image the ``colour_inv`` LBP histograms are taken on."""
SHADING_SIGMA_FRAC = 0.25
"""Smoothing of a patch's slow brightness field, as a share of its shorter side."""
LIT_KEEP_ABOVE = 0.9
"""Shadow-aware sampling: pixels whose slow brightness is below this share of its 75th
percentile over the patch are in the darker mode and dropped ..."""
LIT_MIN_SHARE = 0.4
"""... unless fewer than this share of the patch would be left."""
COLOUR_INV_FEATURES: list[str] = (
    [f"{c}_mean_cc" for c in _CHANNELS]
    + ["lrg_std", "lbg_std", "lrg_luma_corr", "lbg_luma_corr"]
    + ["luma_log_std", "luma_q90_q50", "luma_q50_q10"]
    + ["lrg_dark", "lbg_dark", "lrg_bright", "lbg_bright"]
    + [f"lbp{k}_{b}_sqrt" for k in INV_LBP_SCALES for b in range(LBP_BINS)]
)
"""The light-invariant ``colour_inv`` set (issue 25), 44 values of a patch's lit part
(shadow-aware sampling, :func:`furrow.features.colour.lit_mask`), brightness flattened
(:func:`~furrow.features.colour.flatten_shading`); see
:func:`~furrow.features.colour.colour_inv_features`:

- ``c{1,2,3}_mean_cc``: mean c1c2c3 (rad) after colour constancy, the light's colour
  estimated by shades of grey (p = 6) over the keyframe's ground below the patch
  (:func:`~furrow.features.colour.colour_constancy`);
- ``lrg_std``, ``lbg_std``: std of log(R/G) and log(B/G) (a white balance only shifts
  them); ``lrg_luma_corr``, ``lbg_luma_corr``: their correlation with log luma;
- ``luma_log_std``, ``luma_q90_q50``, ``luma_q50_q10``: spread of log luma and its asymmetry;
- ``lrg_dark``, ``lbg_dark``, ``lrg_bright``, ``lbg_bright``: mean log(R/G), log(B/G) of the
  darkest and brightest fifth of the pixels minus that of the middle fifth (stubble, leaves
  and stones against the soil they lie on);
- ``lbp{k}_{b}_sqrt``: square root of the 10-bin LBP^riu2 histogram of the grey image
  block-averaged over k x k pixels, k in :data:`INV_LBP_SCALES`.
"""

GEOMETRIC_FEATURES: list[str] = ["slope_rad", "plane_fit_m2", "z_var_m2", "z_range_m"]
"""The paper's four geometric features (Eq. 8), in this order."""

PROPRIO_FEATURES: list[str] = ["fr", "slip_mean", "az_rms_m_s2", "az_std_m_s2"]
"""The paper's proprioceptive vector; ``slip_mean`` is present only when the run has slip."""

VIBRATION_CHANNELS: tuple[str, ...] = ("az", "ax", "ay", "gx", "gy", "gz")
"""IMU channels of the band energies: gravity-compensated vertical acceleration, longitudinal
and lateral specific force (m/s^2), roll, pitch and yaw rate (rad/s), all in the body frame."""

VIBRATION_BANDS_HZ: tuple[tuple[float, float], ...] = (
    (0.3, 1.5),
    (1.5, 4.0),
    (4.0, 8.0),
    (8.0, 12.0),
    (12.0, 16.0),
    (16.0, 24.0),
)
"""Frequency bands (Hz) of the ``proprio_ext`` band energies. At 0.5 m/s they span ground
wavelengths from 1.7 m (undulations, furrows) through the quarter-vehicle resonance (5.6 Hz
for the paper's k_w, m_b) to 2 cm (tyre lugs, gravel); a 50 Hz IMU covers them all."""

LOAD_CURRENT_FEATURES: list[str] = [
    "fr_std",
    "fr_left",
    "fr_right",
    "current_left_a",
    "current_right_a",
    "current_std_a",
]
"""The f_r spread, per-side f_r and motor currents that ``proprio_ext`` and ``proprio_dist``
both add beside their vibration bands."""

PROPRIO_EXT_FEATURES: list[str] = [
    *LOAD_CURRENT_FEATURES,
    *[f"{ch}_band{k}_log" for ch in VIBRATION_CHANNELS for k in range(len(VIBRATION_BANDS_HZ))],
]
"""Features the ``proprio_ext`` set adds to :data:`PROPRIO_FEATURES` (42 values):

- ``fr_std``: std of the vehicle f_r over the patch; ``fr_left``, ``fr_right``: per-side f_r
  (the compensation of ``FeatureConfig.load_compensation``);
- ``current_left_a``, ``current_right_a``: mean motor current per side (A);
  ``current_std_a``: std of the total current over the patch (torque ripple, A);
- ``{ch}_band{k}_log``: log10 of the mean square over the patch of IMU channel ``ch``
  (:data:`VIBRATION_CHANNELS`, unfiltered) band-passed to :data:`VIBRATION_BANDS_HZ` ``[k]``
  (4th-order Butterworth, zero phase; log10 of (m/s^2)^2 or (rad/s)^2). Where the vibration
  energy lies tells the terrains apart far better than its total: on the Vulpi runs concrete
  and unploughed ground have the same f_r and a_z RMS but differ above 12 Hz laterally and
  below 4 Hz in pitch rate (``bench/classify_vulpi.py``, ablation lines).
"""

SPATIAL_STEP_M = 0.01
"""Distance step (m) the IMU channels are resampled to for the per-metre bands (Nyquist
50 cycles/m)."""

SPATIAL_BANDS_CYC_M: tuple[tuple[float, float], ...] = (
    (0.5, 1.5),
    (1.5, 4.0),
    (4.0, 8.0),
    (8.0, 16.0),
    (16.0, 32.0),
)
"""Spatial-frequency bands (cycles per metre of travel) of the ``proprio_dist`` band
energies: ground wavelengths from 2 m (undulations, furrows) to 3 cm (clods, gravel, tyre
lugs). An IMU at f Hz samples a band up to h cycles/m only below f / (2 h) m/s (50 Hz: the
last band up to 0.78 m/s, the others up to 1.56 m/s); above that the band is NaN."""

PROPRIO_DIST_FEATURES: list[str] = [
    *LOAD_CURRENT_FEATURES,
    *[f"{ch}_dband{k}_log" for ch in VIBRATION_CHANNELS for k in range(len(SPATIAL_BANDS_CYC_M))],
]
"""Features the ``proprio_dist`` set adds to :data:`PROPRIO_FEATURES` (36 values): the
motion-resistance and current terms of ``proprio_ext``, and in place of its per-second band
energies the per-metre ones, which do not follow the driving speed:

- ``{ch}_dband{k}_log``: log10 of the mean square over the patch of IMU channel ``ch``
  normalised by the travel speed v (accelerations over v^2, in 1/m: the second derivative of
  the ground profile along the path, as a rigid wheel at speed v turns a profile h(x) into
  v^2 h''(x); angular rates over v, in rad/m), resampled every :data:`SPATIAL_STEP_M` of
  travel and band-passed to :data:`SPATIAL_BANDS_CYC_M` ``[k]`` (cycles/m; 4th-order
  Butterworth, zero phase). NaN in time windows (no travel) and for a band the IMU rate does
  not resolve at the patch's speed.
"""

ID_COLUMNS = ("patch_id", "run", "t_start_ns", "t_end_ns")

FEATURE_SETS: dict[str, list[str]] = {
    "colour": COLOUR_FEATURES,
    "colour_ext": COLOUR_FEATURES + COLOUR_EXT_FEATURES,
    "colour_inv": COLOUR_INV_FEATURES,
    "geometric": GEOMETRIC_FEATURES,
    "proprio": PROPRIO_FEATURES,
    "proprio_ext": PROPRIO_FEATURES + PROPRIO_EXT_FEATURES,
    "proprio_dist": PROPRIO_FEATURES + PROPRIO_DIST_FEATURES,
}
"""Named feature sets -> their columns. ``*_ext`` sets contain their base set."""

MODALITIES: dict[str, str] = {
    "colour": "colour",
    "colour_ext": "colour",
    "colour_inv": "colour",
    "geometric": "geometric",
    "proprio": "proprio",
    "proprio_ext": "proprio",
    "proprio_dist": "proprio",
}
"""Feature set -> the sensing modality whose ``valid_<modality>`` flag gates it."""

OPTIONAL_FEATURES = frozenset({"slip_mean"})
"""Columns a set does without when a table lacks them (slip needs an estimated speed)."""
