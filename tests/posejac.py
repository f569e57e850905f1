"""Numerical Jacobians on GTSAM's Pose3 tangent, for the graph's factor tests."""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np


def retract(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(K, 4, 4) poses moved by the tangent step ``d`` (6,) as GTSAM's Pose3.retract does."""
    return np.stack([gtsam.Pose3(t).retract(d).matrix() for t in T])


def pose_jacobians(
    residual: Callable[[np.ndarray, np.ndarray], np.ndarray],
    T0: np.ndarray,
    T1: np.ndarray,
    h: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobians (K, R, 6) of ``residual(T0, T1)`` (K, R) with respect to
    the tangent at ``T0`` and at ``T1``."""
    out = []
    for which in (0, 1):
        cols = []
        for j in range(6):
            d = np.zeros(6)
            d[j] = h
            if which == 0:
                rp, rm = residual(retract(T0, d), T1), residual(retract(T0, -d), T1)
            else:
                rp, rm = residual(T0, retract(T1, d)), residual(T0, retract(T1, -d))
            cols.append((rp - rm) / (2 * h))
        out.append(np.stack(cols, axis=-1))
    return out[0], out[1]
