"""The light-invariant appearance of each near-range patch, cut from a keyframe's image
(issue 25).

The stitched stereo points (:mod:`furrow.features.patches`) give a patch its colour point
by point, which is all the paper's 12 moments need, but texture (local binary patterns at
several scales, the spread of the log chromaticity) needs the pixels in their image grid.
So each footprint is also projected into the left image of one keyframe that saw it whole,
before the vehicle entered it, from the nearest such keyframe (the finest view), and cut
out along its outline, as ``bench/appearance_sim.py`` cuts its simulated patches:
:func:`furrow.features.colour.colour_inv_features` of that crop, the keyframe's ground below
the patch (the rows from the crop's top edge down) the colour-constancy reference. A patch
no keyframe saw whole keeps NaN ``colour_inv`` features.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from furrow.features.colour import colour_inv_features
from furrow.features.sets import COLOUR_INV_FEATURES
from furrow.streams import StereoCalibration, StereoSequence

__all__ = [
    "PATCH_IMAGE_FEATURES",
    "crop_features",
    "footprint_outline",
    "patch_crop",
    "patch_image_features",
    "plan_patch_crops",
]

PATCH_IMAGE_FEATURES = COLOUR_INV_FEATURES
"""The columns :func:`patch_image_features` gives: the ``colour_inv`` set."""

MIN_CROP_PX = 64
"""Fewest pixels of a footprint's crop for its texture features to count."""


def footprint_outline(row: pd.Series | dict, n: int = 6) -> np.ndarray:
    """(4n, 3) world points around a patch's footprint (its oriented rectangle at the centre's
    height), ``n`` per side."""
    c, s = np.cos(row["yaw_rad"]), np.sin(row["yaw_rad"])
    hl, hw = row["length_m"] / 2, row["width_m"] / 2
    u = np.linspace(-hl, hl, n)
    v = np.linspace(-hw, hw, n)
    edge = np.concatenate(
        [
            np.column_stack([u, np.full(n, v[0])]),
            np.column_stack([np.full(n, u[-1]), v]),
            np.column_stack([u[::-1], np.full(n, v[-1])]),
            np.column_stack([np.full(n, u[0]), v[::-1]]),
        ]
    )
    xy = np.column_stack(
        [
            row["centre_x_m"] + c * edge[:, 0] - s * edge[:, 1],
            row["centre_y_m"] + s * edge[:, 0] + c * edge[:, 1],
        ]
    )
    return np.column_stack([xy, np.full(len(xy), row["centre_z_m"])])


def _project(p_world: np.ndarray, T_world_cam: np.ndarray, cal: StereoCalibration):
    pc = (p_world - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
    with np.errstate(invalid="ignore", divide="ignore"):
        uv = np.column_stack(
            [cal.fx * pc[:, 0] / pc[:, 2] + cal.cx, cal.fy * pc[:, 1] / pc[:, 2] + cal.cy]
        )
    inside = bool(
        np.all(pc[:, 2] > 0.1)
        and uv.min() >= 0
        and np.all(uv.max(0) <= [cal.width - 1, cal.height - 1])
    )
    return uv, inside, float(np.median(pc[:, 2]))


def patch_crop(image: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The image cut to the polygon ``uv`` (px): (rgb, mask, top row of the crop)."""
    import cv2

    lo = np.floor(uv.min(0)).astype(int)
    hi = np.ceil(uv.max(0)).astype(int) + 1
    mask = np.zeros(image.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.round(uv).astype(np.int32)], 1)
    sl = (slice(lo[1], hi[1]), slice(lo[0], hi[0]))
    return image[sl], mask[sl] > 0, int(lo[1])


def plan_patch_crops(
    t_frames_ns: np.ndarray,
    T_world_body_at: Callable[[np.ndarray], np.ndarray],
    T_body_cam: np.ndarray,
    calibration: StereoCalibration,
    footprints: pd.DataFrame,
) -> dict[int, list[tuple[int, np.ndarray]]]:
    """Which keyframe each footprint is cut from: keyframe position k (in ``t_frames_ns``)
    -> [(footprint row, its outline in that image, px)], the nearest keyframe before the
    footprint was entered that saw it whole."""
    best: dict[int, list[tuple[int, np.ndarray]]] = {}
    if len(footprints) == 0 or len(t_frames_ns) == 0:
        return best
    t_f = np.asarray(t_frames_ns, dtype=np.int64)
    T_wc = T_world_body_at(t_f) @ T_body_cam
    t_start = footprints["t_start_ns"].to_numpy(np.int64)
    for i, row in enumerate(footprints.to_dict("records")):
        outline = footprint_outline(row)
        last = int(np.searchsorted(t_f, t_start[i], side="left"))
        for k in range(last - 1, -1, -1):  # nearest first
            uv, inside, _ = _project(outline, T_wc[k], calibration)
            if inside:
                best.setdefault(k, []).append((i, uv))
                break
            if k < last - 6:  # the patch is farther than any view would show it whole
                break
    return best


def crop_features(left: np.ndarray, items: list[tuple[int, np.ndarray]], out: np.ndarray) -> None:
    """Fill ``out[i]`` with the ``colour_inv`` features of each (i, outline) cut from the left
    image ``left`` (its ground below the crop the colour-constancy reference)."""
    if left.ndim == 2:
        left = np.repeat(left[..., None], 3, axis=2)
    for i, uv in items:
        rgb, mask, top = patch_crop(left, uv)
        if mask.sum() < MIN_CROP_PX:
            continue
        out[i] = colour_inv_features(rgb, mask, reference=left[top:])


def patch_image_features(
    stereo: StereoSequence,
    frames: Sequence[int],
    T_world_body_at: Callable[[np.ndarray], np.ndarray],
    T_body_cam: np.ndarray,
    footprints: pd.DataFrame,
) -> np.ndarray:
    """(n_patches, len(PATCH_IMAGE_FEATURES)) ``colour_inv`` features of the footprints (rows
    with ``centre_*_m``, ``yaw_rad``, ``length_m``, ``width_m``, ``t_start_ns``), each from
    the nearest of the keyframes ``frames`` (indices into ``stereo``) that saw it whole
    before it was entered (:func:`plan_patch_crops`); NaN where none did. Each chosen
    keyframe's left image is decoded once (the pipeline instead hands over the images the
    stereo matching decoded: :func:`furrow.features.extract.with_stereo_features`)."""
    out = np.full((len(footprints), len(PATCH_IMAGE_FEATURES)), np.nan)
    frames = np.asarray(list(frames), dtype=np.int64)
    if frames.size == 0:
        return out
    plan = plan_patch_crops(
        stereo.t_ns[frames], T_world_body_at, T_body_cam, stereo.calibration, footprints
    )
    for k, items in plan.items():
        crop_features(stereo.pair(int(frames[k]))[0], items, out)
    return out
