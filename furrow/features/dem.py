"""A digital elevation model from the stitched stereo ground points, and how well it agrees
with them.

DEM definition (shared with the far-range map's ``map_dem.tif``): the world (x, y) plane is cut
into square cells of ``map.cell_m`` with edges at integer multiples of the cell
(cell (i, j) = [i c, (i + 1) c) x [j c, (j + 1) c), i = floor(x / c)), and a cell's height is the
median z of the stitched stereo ground points inside it (world frame, m); a cell without
points has none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GroundDem", "dem_agreement", "ground_dem"]


@dataclass(frozen=True)
class GroundDem:
    """M cells: ``ij`` (M, 2) int64 cell indices, ``z_m`` (M,) median height, ``count`` (M,)
    points per cell; ``cell_of_point`` (N,) the cell (row of ``ij``) of each input point."""

    cell_m: float
    ij: np.ndarray
    z_m: np.ndarray
    count: np.ndarray
    cell_of_point: np.ndarray


def ground_dem(xyz_m: np.ndarray, cell_m: float) -> GroundDem:
    """The DEM of the points ``xyz_m`` (N, 3) (world frame, m) on cells of ``cell_m``: the
    median z per cell (module docstring)."""
    xyz = np.asarray(xyz_m, np.float64).reshape(-1, 3)
    ij = np.floor(xyz[:, :2] / cell_m).astype(np.int64)
    cells, inv, count = np.unique(ij, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    order = np.lexsort((xyz[:, 2], inv))  # by cell, then by height
    zs = xyz[order, 2]
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    lo = start + (count - 1) // 2
    hi = start + count // 2
    z_med = 0.5 * (zs[lo] + zs[hi]) if zs.size else np.zeros(0)
    return GroundDem(float(cell_m), cells.reshape(-1, 2), z_med, count, inv)


def dem_agreement(xyz_m: np.ndarray, cell_m: float, min_points: int = 3) -> dict[str, float]:
    """How well the DEM of ``xyz_m`` (:func:`ground_dem`) agrees with its own points: the
    median over the points of |z - DEM(cell)| (m), counting only cells with at least
    ``min_points`` points (a cell of one point agrees with itself trivially), with the number
    of points and cells it was taken over and the 90th percentile. NaN without such cells."""
    dem = ground_dem(xyz_m, cell_m)
    xyz = np.asarray(xyz_m, np.float64).reshape(-1, 3)
    keep = dem.count[dem.cell_of_point] >= min_points
    dev = np.abs(xyz[keep, 2] - dem.z_m[dem.cell_of_point[keep]])
    return {
        "median_abs_dev_m": float(np.median(dev)) if dev.size else float("nan"),
        "p90_abs_dev_m": float(np.percentile(dev, 90)) if dev.size else float("nan"),
        "points": int(keep.sum()),
        "cells": int(np.sum(dem.count >= min_points)),
        "cell_m": float(cell_m),
        "min_points": int(min_points),
    }
