"""Geometric features of a ground patch from its 3D points (paper Section 5.1.2, Eq. 8).

For the N points p_i = (x, y, z) of a patch in a z-up frame (world ENU, metres):

- slope theta_p = arccos(|n_p . z|), rad: the angle between the least-squares plane (normal
  n_p, the eigenvector of the smallest eigenvalue of the covariance C_p) and the horizontal;
- goodness of fit F = min lambda_i(C_p), m^2: the mean squared distance of the points from
  that plane along its normal (C_p symmetric positive semi-definite, so its singular values
  are its eigenvalues);
- sigma_z^2 = 1/N sum (z_i - mean z)^2, m^2;
- delta_z = |z_max - z_min|, m.

C_p uses the 1/N normalisation throughout, so F and sigma_z^2 are comparable. Points are
(N, 3); :func:`grouped_geometric_features` does many patches at once.
"""

from __future__ import annotations

import numpy as np

from furrow.errors import DataError
from furrow.features.sets import GEOMETRIC_FEATURES

__all__ = ["GEOMETRIC_FEATURES", "geometric_features", "grouped_geometric_features"]


def _check_points(points_xyz_m: np.ndarray) -> np.ndarray:
    p = np.asarray(points_xyz_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise DataError(f"geometric features: points must be (N, 3) xyz, got shape {p.shape}")
    return p


def _from_covariances(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(slope rad, min eigenvalue) of a stack of (K, 3, 3) covariances (NaN stays NaN)."""
    k = cov.shape[0]
    slope = np.full(k, np.nan)
    fit = np.full(k, np.nan)
    ok = np.isfinite(cov).all(axis=(1, 2))
    if ok.any():
        w, v = np.linalg.eigh(cov[ok])  # ascending eigenvalues; column 0 is the plane normal
        normal_z = np.abs(v[:, 2, 0])
        slope[ok] = np.arccos(np.clip(normal_z, 0.0, 1.0))
        fit[ok] = np.maximum(w[:, 0], 0.0)
    return slope, fit


def geometric_features(points_xyz_m: np.ndarray) -> np.ndarray:
    """The four features of Eq. 8 for one patch: [theta_p (rad), F (m^2), sigma_z^2 (m^2),
    delta_z (m)]; all NaN with fewer than 3 points (no plane).

    Raises:
        DataError: ``points_xyz_m`` is not (N, 3).
    """
    p = _check_points(points_xyz_m)
    if p.shape[0] < 3:
        return np.full(4, np.nan)
    d = p - p.mean(axis=0)
    cov = d.T @ d / p.shape[0]
    slope, fit = _from_covariances(cov[None])
    z = p[:, 2]
    return np.array([slope[0], fit[0], z.var(), z.max() - z.min()])


def grouped_geometric_features(
    points_xyz_m: np.ndarray, group: np.ndarray, n_groups: int
) -> np.ndarray:
    """:func:`geometric_features` of many patches at once: (n_groups, 4) for points whose row
    k belongs to patch ``group[k]`` (0..n_groups-1; negative = in no patch). Two-pass
    covariances with ``np.bincount`` and one batched ``eigh``; patches with < 3 points are NaN.
    """
    p = _check_points(points_xyz_m)
    g = np.asarray(group, dtype=np.int64)
    if g.shape != (p.shape[0],):
        raise DataError(f"geometric features: group has shape {g.shape}, expected ({len(p)},)")
    keep = g >= 0
    p, g = p[keep], g[keep]
    n = np.bincount(g, minlength=n_groups).astype(np.float64)
    out = np.full((n_groups, 4), np.nan)
    enough = n >= 3
    if not enough.any():
        return out
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.stack([np.bincount(g, p[:, c], n_groups) for c in range(3)], axis=1) / n[:, None]
        d = p - mean[g]
        cov = np.empty((n_groups, 3, 3))
        for a in range(3):
            for b in range(a, 3):
                cov[:, a, b] = cov[:, b, a] = np.bincount(g, d[:, a] * d[:, b], n_groups) / n
    cov[~enough] = np.nan
    out[:, 0], out[:, 1] = _from_covariances(cov)
    out[:, 2] = cov[:, 2, 2]
    zmax = np.full(n_groups, -np.inf)
    zmin = np.full(n_groups, np.inf)
    np.maximum.at(zmax, g, p[:, 2])
    np.minimum.at(zmin, g, p[:, 2])
    out[:, 3] = np.where(enough, zmax - zmin, np.nan)
    return out
