"""GTSAM keys of the graph's variables, one set per keyframe k.

- ``X(k)``: Pose3 T_world_body at keyframe k.
- ``S(k)``: Z_k = [S_k, b_x, b_y, b_z, c_k, a_k], a 6-vector (``values.atVector``; never
  insert it as a double): the latent longitudinal slip S_k (travel reduction, paper Eq. 22)
  over the interval [k, k+1], the gyro bias b_k (rad/s, body frame), the wheel travel the
  encoders have counted up to keyframe k without their latch error, c_k (m), and the wheel
  travel over the interval, a_k = c_k+1 - c_k up to the encoders' accumulating noise (m).
  They share one variable so that the wheel-slip factor keeps three keys (GTSAM's Python
  JacobianFactor takes at most three): the counted travel's non-accumulating error (when the
  counts are latched, not what they count) enters as c_k, and the step travel a_k carries it
  into the motion. The marginal of the slip is entry [0, 0].
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import S, X

__all__ = [
    "RADIUS_KEY",
    "POSE_CHAR",
    "SLIP_CHAR",
    "Z_BIAS",
    "Z_COUNT",
    "Z_DIM",
    "Z_SLIP",
    "Z_TRAVEL",
    "pose_key",
    "pose_keys",
    "slip_key",
    "slip_keys",
]

Z_DIM = 6
"""Dimension of Z_k = [slip, gyro bias x, y, z, counted travel, step travel]."""
Z_SLIP = 0
Z_BIAS = slice(1, 4)
Z_COUNT = 4
Z_TRAVEL = 5
POSE_CHAR = "x"
RADIUS_KEY = int(gtsam.Symbol("r", 0).key())
"""Key of [rho_left, rho_right] (a 2-vector): each side's zero-condition rolling radius r0 =
(1 + rho) x vehicle.wheel_radius_m, a latent constant of the run (batch smoother)."""
SLIP_CHAR = "s"


def pose_key(k: int) -> int:
    """Key of the pose X_k (Pose3 T_world_body)."""
    return X(int(k))


def slip_key(k: int) -> int:
    """Key of Z_k = [slip, gyro bias, counted travel, step travel] (6-vector)."""
    return S(int(k))


def pose_keys(idx: np.ndarray) -> list[int]:
    """Keys of the poses at keyframe indices ``idx``."""
    return [X(int(k)) for k in np.asarray(idx).reshape(-1)]


def slip_keys(idx: np.ndarray) -> list[int]:
    """Keys of the slips at keyframe indices ``idx``."""
    return [S(int(k)) for k in np.asarray(idx).reshape(-1)]
