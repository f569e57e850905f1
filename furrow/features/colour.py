"""Colour features of ground patches and photographs (paper Section 5.1.1).

The paper's set is the c1c2c3 colour model of Gevers and Smeulders (Eqs. 1-3),

    c1 = arctan(r / max(g, b)),  c2 = arctan(g / max(r, b)),  c3 = arctan(b / max(r, g)),

in radians (each in [0, pi/2]), and four moments per channel over the N points of a patch
(Eqs. 4-7): the mean E_i, the variance sigma_i^2 and the *raw* third and fourth central
moments Sk_i^3 = 1/N sum (x - E_i)^3 and Ku_i^4 = 1/N sum (x - E_i)^4 (not normalised by
sigma^3, sigma^4: the paper calls them skewness and kurtosis but defines them this way, and
that is what is computed here). 12 values per patch: :data:`COLOUR_FEATURES`.

The ``colour_ext`` extension (:data:`COLOUR_EXT_FEATURES`, used on photographs) adds what the
bench in ``bench/classify_images.py`` found to earn its place: the same moments on a coarser
scale, contrast-normalised gradient statistics and a rotation-invariant local-binary-pattern
texture histogram (18 values).

Issue 25 (appearance that does not follow the light) adds colour constancy
(:func:`colour_constancy`, shades of grey over a reference: the keyframe's ground),
shadow-aware sampling (:func:`lit_mask`: a patch half in a cloud shadow is sampled on its lit
part), shading flattening (:func:`flatten_shading`) and the light-invariant ``colour_inv``
set (:func:`colour_inv_features`: mean c1c2c3 after colour constancy, log-chromaticity and
log-luma spread, LBP at three scales).
The paper's ``colour`` set is left as it was, for comparison with the paper.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from furrow.errors import DataError, ReaderError
from furrow.features.sets import (
    COLOUR_EXT_FEATURES,
    COLOUR_FEATURES,
    COLOUR_INV_FEATURES,
    INV_LBP_SCALES,
    LBP_BINS,
    LIT_KEEP_ABOVE,
    LIT_MIN_SHARE,
    SHADING_SIGMA_FRAC,
)
from furrow.features.table import finalize_table

__all__ = [
    "COLOUR_EXT_FEATURES",
    "COLOUR_FEATURES",
    "COLOUR_INV_FEATURES",
    "IMAGE_SUFFIXES",
    "c1c2c3",
    "colour_cc_features",
    "colour_constancy",
    "colour_ext_features",
    "colour_inv_features",
    "colour_moments",
    "flatten_shading",
    "grouped_colour_moments",
    "illuminant",
    "image_colour_features",
    "image_folder_table",
    "is_image_folder",
    "lbp_histogram",
    "lit_mask",
]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_LUMA = np.array([0.299, 0.587, 0.114])  # ITU-R 601 luma weights
ILLUMINANT_MAX_PX = 20000
"""Most pixels :func:`illuminant` averages over (a strided subset of a larger reference)."""


def c1c2c3(rgb: np.ndarray) -> np.ndarray:
    """c1c2c3 colour of each pixel or point (paper Eqs. 1-3), in rad, shape (..., 3).

    ``rgb`` is (..., 3) in any linear scale (uint8 0-255 or float 0-1; the model is scale-free).
    ``arctan(x / m)`` is evaluated as ``arctan2(x, m)``, equal for m > 0 and well defined for
    m = 0: pi/2 for a pure primary, 0 for black.
    """
    c = np.asarray(rgb, dtype=np.float64)
    if c.shape[-1] != 3:
        raise DataError(f"c1c2c3: expected (..., 3) RGB values, got shape {c.shape}")
    r, g, b = c[..., 0], c[..., 1], c[..., 2]
    return np.stack(
        [
            np.arctan2(r, np.maximum(g, b)),
            np.arctan2(g, np.maximum(r, b)),
            np.arctan2(b, np.maximum(r, g)),
        ],
        axis=-1,
    )


def colour_moments(values: np.ndarray) -> np.ndarray:
    """The paper's four moments per channel (Eqs. 4-7) of (N, C) values: (4*C,) channel-major
    [E, sigma^2, Sk^3, Ku^4] with Sk^3 and Ku^4 the raw third and fourth central moments
    (1/N normalisation, units rad^k for c1c2c3). NaN when N = 0."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 2:
        raise DataError(f"colour_moments: expected (N, C) values, got shape {x.shape}")
    if x.shape[0] == 0:
        return np.full(4 * x.shape[1], np.nan)
    mean = x.mean(axis=0)
    d = x - mean
    out = np.stack([mean, (d**2).mean(0), (d**3).mean(0), (d**4).mean(0)], axis=1)
    return out.reshape(-1)


def grouped_colour_moments(values: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """:func:`colour_moments` of many patches at once: (n_groups, 4*C) for (N, C) ``values``
    whose row k belongs to patch ``group[k]`` (0..n_groups-1; negative = no patch).

    Two passes over the points (means, then powers of the deviations) with ``np.bincount``,
    so the result equals the per-patch computation to rounding. Patches with no point are NaN.
    """
    x = np.asarray(values, dtype=np.float64)
    g = np.asarray(group, dtype=np.int64)
    keep = g >= 0
    x, g = x[keep], g[keep]
    n = np.bincount(g, minlength=n_groups).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (
            np.stack([np.bincount(g, x[:, c], n_groups) for c in range(x.shape[1])], axis=1)
            / n[:, None]
        )
        d = x - mean[g]
        cols = [mean]
        for p in (2, 3, 4):
            cols.append(
                np.stack(
                    [np.bincount(g, d[:, c] ** p, n_groups) for c in range(x.shape[1])], axis=1
                )
                / n[:, None]
            )
    return np.stack(cols, axis=2).reshape(n_groups, -1)


def _load_rgba(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            rgba = np.asarray(im.convert("RGBA"))
    except (OSError, UnidentifiedImageError) as err:
        raise ReaderError(f"{path}: cannot read image ({err})") from None
    return rgba[..., :3], rgba[..., 3] > 0


def _mask_of(rgb: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    if mask is None:
        return np.ones(rgb.shape[:2], dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape != rgb.shape[:2]:
        raise DataError(f"image mask has shape {m.shape}, image is {rgb.shape[:2]}")
    return m


def image_colour_features(rgb: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """The paper's 12 colour moments (:data:`COLOUR_FEATURES`) of the pixels of an (H, W, 3)
    image where ``mask`` (H, W) is True (all pixels when None), c1c2c3 in rad."""
    m = _mask_of(rgb, mask)
    return colour_moments(c1c2c3(rgb[..., :3][m]))


def lbp_histogram(grey: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Normalised histogram (10 bins) of rotation-invariant uniform local binary patterns
    (Ojala et al. 2002, LBP^riu2 with P = 8 neighbours at radius 1 px) of a grey image.

    Bin k < 9 counts uniform patterns with k neighbours >= the centre; bin 9 the non-uniform
    ones. Only pixels whose 3x3 neighbourhood lies in ``mask`` count. Sums to 1 (NaN if empty).
    """
    g = np.asarray(grey, dtype=np.float64)
    h, w = g.shape
    if h < 3 or w < 3:
        return np.full(LBP_BINS, np.nan)
    centre = g[1:-1, 1:-1]
    offsets = [(-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1)]
    bits = np.stack([g[1 + dy : h - 1 + dy, 1 + dx : w - 1 + dx] >= centre for dy, dx in offsets])
    ones = bits.sum(axis=0)
    transitions = (bits != np.roll(bits, 1, axis=0)).sum(axis=0)
    code = np.where(transitions <= 2, ones, LBP_BINS - 1)
    valid = np.ones_like(centre, dtype=bool)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        valid = np.ones_like(valid)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                valid &= m[1 + dy : h - 1 + dy, 1 + dx : w - 1 + dx]
    counts = np.bincount(code[valid], minlength=LBP_BINS).astype(np.float64)
    total = counts.sum()
    return counts / total if total > 0 else np.full(LBP_BINS, np.nan)


def _downsample(a: np.ndarray, k: int) -> np.ndarray:
    """Block mean over k x k pixels (trailing rows/columns dropped)."""
    h, w = (a.shape[0] // k) * k, (a.shape[1] // k) * k
    a = a[:h, :w]
    return a.reshape(h // k, k, w // k, k, *a.shape[2:]).mean(axis=(1, 3))


def colour_ext_features(rgb: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """The ``colour_ext`` additions (:data:`COLOUR_EXT_FEATURES`) of an (H, W, 3) uint8 image:

    - c1c2c3 mean and variance (rad, rad^2) of the image block-averaged over 4x4 pixels (the
      colour spread that survives at a coarser scale: fine texture averages out);
    - mean and std of the grey-level gradient magnitude (ITU-R 601 luma, central differences,
      per px) over the grey-level std: how fine the texture is, independent of contrast and
      brightness (brightness itself is left out: c1c2c3 discards it on purpose, and it added
      0.1 point on the photographs);
    - the 10-bin LBP^riu2 texture histogram (:func:`lbp_histogram`).
    """
    m = _mask_of(rgb, mask)
    rgbf = np.asarray(rgb[..., :3], dtype=np.float64)
    k = 4 if min(rgbf.shape[:2]) >= 16 else 1
    small = _downsample(rgbf, k)
    small_mask = _downsample(m.astype(np.float64), k) > 0.999
    if not small_mask.any():
        small, small_mask = rgbf, m
    mom = colour_moments(c1c2c3(small[small_mask])).reshape(3, 4)[:, :2].reshape(-1)
    grey = (rgbf @ np.array([0.299, 0.587, 0.114])) / 255.0
    gv = grey[m]
    gy, gx = np.gradient(grey)
    grad = np.hypot(gx, gy)[m]
    spread = gv.std() if gv.size else np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        gstats = [grad.mean() / spread, grad.std() / spread] if gv.size else [np.nan, np.nan]
    return np.concatenate([mom, gstats, lbp_histogram(grey, m)])


def is_image_folder(path: str | Path) -> bool:
    """True when ``path`` is a folder of class sub-folders holding images (or images itself)."""
    p = Path(path)
    if not p.is_dir():
        return False
    if any(f.suffix.lower() in IMAGE_SUFFIXES for f in p.iterdir() if f.is_file()):
        return True
    return any(
        f.suffix.lower() in IMAGE_SUFFIXES for d in p.iterdir() if d.is_dir() for f in d.iterdir()
    )


def image_folder_table(path: str | Path, extended: bool = True) -> pd.DataFrame:
    """A FeatureTable of a folder of terrain photographs: one row per image.

    ``path`` holds one sub-folder per class (the folder name is the label) of RGB or RGBA
    images; the alpha channel, when there is one, marks the surface pixels. A folder holding
    the images directly gives unlabelled rows. Each image is its own ``run`` (the photographs
    are independent), so grouped cross-validation equals plain cross-validation here.

    Columns: ``patch_id``, ``run``, ``source``, ``label``, ``n_points`` (surface pixels), the 12
    :data:`COLOUR_FEATURES`, the :data:`COLOUR_EXT_FEATURES` and :data:`COLOUR_INV_FEATURES`
    when ``extended`` (a photograph is its own colour-constancy
    reference: no wider view of the ground comes with it), and ``valid_colour``.

    Raises:
        ReaderError: no such folder, no image in it, or an unreadable image.
    """
    p = Path(path)
    if not p.is_dir():
        raise ReaderError(f"{p}: no such image folder; give a folder of class sub-folders")
    direct = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
    files: list[tuple[Path, str | None]] = [(f, None) for f in direct]
    for d in sorted(x for x in p.iterdir() if x.is_dir()):
        files += [
            (f, d.name)
            for f in sorted(d.iterdir())
            if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES
        ]
    if not files:
        raise ReaderError(f"{p}: no images ({', '.join(IMAGE_SUFFIXES)}) found in it or below")
    rows = []
    for i, (f, label) in enumerate(files):
        rgb, mask = _load_rgba(f)
        feats = image_colour_features(rgb, mask)
        row: dict[str, object] = {
            "patch_id": i,
            "run": f"{label}/{f.stem}" if label else f.stem,
            "source": str(f),
            "label": label,
            "n_points": int(mask.sum()),
        }
        row.update(zip(COLOUR_FEATURES, feats, strict=True))
        if extended:
            row.update(zip(COLOUR_EXT_FEATURES, colour_ext_features(rgb, mask), strict=True))
            row.update(zip(COLOUR_INV_FEATURES, colour_inv_features(rgb, mask), strict=True))
        rows.append(row)
    log.info("%s: colour features of %d images", p, len(rows))
    return finalize_table(pd.DataFrame(rows))


# ------------------------------------------------------------------ colour constancy (issue 25)
def illuminant(pixels: np.ndarray, p: float = 6.0) -> np.ndarray:
    """Shades-of-grey estimate of the light's colour (Finlayson and Trezzi 2004) from (N, 3)
    linear RGB pixels: the Minkowski p-mean per channel, (mean x_c^p)^(1/p), normalised to a
    mean of 1. ``p = 1`` is grey-world (Buchsbaum 1980), ``p = inf`` max-RGB (white patch).
    (1, 1, 1) when there is no pixel or a channel is black. Of more than
    :data:`ILLUMINANT_MAX_PX` pixels, an evenly strided subset is used."""
    x = np.asarray(pixels).reshape(-1, 3)
    if x.shape[0] > ILLUMINANT_MAX_PX:
        x = x[:: -(-x.shape[0] // ILLUMINANT_MAX_PX)]
    x = x.astype(np.float64)
    if x.shape[0] == 0:
        return np.ones(3)
    if np.isinf(p):
        e = x.max(axis=0)
    else:
        scale = max(float(x.max()), 1e-12)
        e = ((x / scale) ** p).mean(axis=0) ** (1.0 / p) * scale
    if not np.all(e > 0):
        return np.ones(3)
    return e / e.mean()


def colour_constancy(
    rgb: np.ndarray,
    mask: np.ndarray | None = None,
    p: float = 6.0,
    reference: np.ndarray | None = None,
) -> np.ndarray:
    """``rgb`` (..., 3) under a neutral light: each channel divided by the :func:`illuminant`
    (a von Kries, diagonal correction: what a camera's white balance is) estimated from
    ``reference`` ((N, 3) or (..., 3) pixels: the frame's ground, the run's ground) or, when
    None, from the pixels of ``rgb`` where ``mask`` is True. Float64, the same brightness
    scale as ``rgb`` (the illuminant has mean 1). One function for every colour feature that
    corrects the light: the near-range patches and the far-range tiles
    (:mod:`furrow.farrange.tiles`)."""
    img = np.asarray(rgb, dtype=np.float64)
    if img.shape[-1] != 3:
        raise DataError(f"colour_constancy: expected (..., 3) RGB values, got shape {img.shape}")
    if reference is None:
        ref = img[_mask_of(img, mask)] if img.ndim == 3 else img.reshape(-1, 3)
    else:
        ref = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    return img / illuminant(ref, p)


def _brightness_field(img: np.ndarray, m: np.ndarray, sigma_frac: float) -> np.ndarray:
    """The slow brightness of an (H, W, 3) float image over mask ``m``: its grey level (ITU-R
    601 luma) Gaussian-smoothed over ``sigma_frac`` of the shorter side, normalised over the
    mask (pixels outside it do not bleed in); the mask's mean grey level where undefined.
    Smoothed on the image area-downscaled to about 8 samples per sigma when larger (the
    field is slow by construction; this keeps a 640x480 patch's cost to milliseconds)."""
    import cv2

    mf = m.astype(np.float64)
    grey = img @ _LUMA
    h, w = grey.shape
    sigma = max(1.0, sigma_frac * min(h, w))
    k = max(1, int(sigma // 8))
    num, den = grey * mf, mf
    if k > 1:
        size = (max(1, w // k), max(1, h // k))
        num = cv2.resize(num, size, interpolation=cv2.INTER_AREA)
        den = cv2.resize(den, size, interpolation=cv2.INTER_AREA)
    s_k = max(1.0, sigma / k)
    num = cv2.GaussianBlur(num, (0, 0), s_k, borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(den, (0, 0), s_k, borderType=cv2.BORDER_CONSTANT)
    if k > 1:
        num = cv2.resize(num, (w, h), interpolation=cv2.INTER_LINEAR)
        den = cv2.resize(den, (w, h), interpolation=cv2.INTER_LINEAR)
    with np.errstate(invalid="ignore", divide="ignore"):
        field = num / den
    mean = grey[m].mean() if m.any() else 1.0
    return np.where(np.isfinite(field) & (field > 1e-6), field, mean)


def flatten_shading(
    rgb: np.ndarray, mask: np.ndarray | None = None, sigma_frac: float = SHADING_SIGMA_FRAC
) -> np.ndarray:
    """``rgb`` (H, W, 3) with the slow brightness field divided out (:func:`_brightness_field`
    over ``mask``, ``sigma_frac`` of the patch's shorter side): a patch under a soft cloud
    shadow's edge or a brightness drift becomes evenly lit; the result keeps the mask's mean
    grey level. Texture finer than the smoothing (clods, stones, leaves) and every pixel's
    chromaticity are left as they were. Float64."""
    img = np.asarray(rgb, dtype=np.float64)
    m = _mask_of(img, mask)
    field = _brightness_field(img, m, sigma_frac)
    mean = (img @ _LUMA)[m].mean() if m.any() else 1.0
    return img * (mean / field)[..., None]


def lit_mask(
    rgb: np.ndarray,
    mask: np.ndarray | None = None,
    keep_above: float = LIT_KEEP_ABOVE,
    min_share: float = LIT_MIN_SHARE,
    sigma_frac: float = SHADING_SIGMA_FRAC,
) -> np.ndarray:
    """Shadow-aware sampling: the pixels of ``mask`` outside the patch's darker mode. A patch
    half in a cloud shadow (or half on a wet, darker blotch) is sampled on its lit part only:
    the pixels whose slow brightness (:func:`_brightness_field`) is below ``keep_above`` times
    its 75th percentile over the patch are dropped, unless fewer than ``min_share`` of the
    pixels would be left (then the patch is sampled whole: it is evenly lit, or mostly dark)."""
    img = np.asarray(rgb, dtype=np.float64)
    m = _mask_of(img, mask)
    if not m.any():
        return m
    field = _brightness_field(img, m, sigma_frac)
    keep = m & (field > keep_above * np.percentile(field[m], 75))
    return keep if keep.sum() >= min_share * m.sum() else m


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation, 0 when either has (almost) no spread, NaN when empty."""
    if a.size == 0:
        return np.nan
    da, db = a - a.mean(), b - b.mean()
    sa, sb = np.sqrt((da**2).mean()), np.sqrt((db**2).mean())
    return float((da * db).mean() / (sa * sb)) if sa > 1e-9 and sb > 1e-9 else 0.0


def _block_mean(a: np.ndarray, m: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k x k block means of ``a`` and the blocks wholly inside mask ``m``."""
    if k == 1:
        return a, m
    return _downsample(a, k), _downsample(m.astype(np.float64), k) > 0.999


def colour_cc_features(
    rgb: np.ndarray, mask: np.ndarray | None = None, reference: np.ndarray | None = None
) -> np.ndarray:
    """The paper's 12 c1c2c3 moments (:data:`COLOUR_FEATURES` order) of the pixels of ``rgb``
    where ``mask`` is True after :func:`colour_constancy` with the light estimated from
    ``reference`` (the keyframe's ground; the patch itself when None)."""
    m = _mask_of(rgb, mask)
    return colour_moments(c1c2c3(colour_constancy(rgb, m, reference=reference)[m]))


def colour_inv_features(
    rgb: np.ndarray,
    mask: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    shadow_aware: bool = True,
) -> np.ndarray:
    """The light-invariant ``colour_inv`` set (:data:`COLOUR_INV_FEATURES`, 44 values) of the
    pixels of an (H, W, 3) image patch where ``mask`` is True.

    The patch is sampled on its lit part (:func:`lit_mask`, unless ``shadow_aware`` is
    False); its mean c1c2c3 is taken after :func:`colour_constancy` by ``reference`` (the
    keyframe's ground below the patch; the patch itself when None, which leaves the means
    nearly constant), and the rest after :func:`flatten_shading`: the spread of log(R/G)
    and log(B/G) and their correlation with log luma, the spread of log luma, the
    chromaticity of the darkest and brightest fifth of the pixels against the middle fifth,
    and the square roots (Hellinger) of LBP^riu2 histograms at :data:`INV_LBP_SCALES`.
    A diagonal change of the light (white balance) or of its brightness moves none of
    them but the means, which the reference corrects.
    """
    m = _mask_of(rgb, mask)
    base = np.asarray(rgb, dtype=np.float64)
    keep = lit_mask(base, m) if shadow_aware else m
    if not keep.any():
        return np.full(len(COLOUR_INV_FEATURES), np.nan)
    means = c1c2c3(colour_constancy(base, keep, reference=reference)[keep]).mean(axis=0)
    flat = flatten_shading(base, keep)
    px = flat[keep] + 1.0
    lr, lb = np.log(px[:, 0] / px[:, 1]), np.log(px[:, 2] / px[:, 1])
    ll = np.log(px @ _LUMA)
    q10, q20, q40, q50, q60, q80, q90 = np.percentile(ll, [10, 20, 40, 50, 60, 80, 90])
    chroma = [lr.std(), lb.std(), _corr(lr, ll), _corr(lb, ll)]
    luma = [ll.std(), q90 - q50, q50 - q10]
    dark, mid, bright = ll <= q20, (ll >= q40) & (ll <= q60), ll >= q80
    bands = [
        lr[dark].mean() - lr[mid].mean(),
        lb[dark].mean() - lb[mid].mean(),
        lr[bright].mean() - lr[mid].mean(),
        lb[bright].mean() - lb[mid].mean(),
    ]
    grey = flat @ _LUMA
    lbps = []
    for k in INV_LBP_SCALES:
        g, gm = _block_mean(grey, keep, k)
        lbps.append(np.sqrt(lbp_histogram(g, gm)))
    return np.concatenate([means, chroma, luma, bands, *lbps])
