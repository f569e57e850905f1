"""The VO's scale as a latent variable of the graph.

A stereo VO's translation scale rests on its calibration (baseline, disparity offset): an error
there scales every step of a run alike. The VO's per-step covariances are independent from
step to step and cannot carry it, so a graph that trusts them puts the scale error into the
slip (1 - d / W moves by the scale error) and, with GNSS, pulls the fused path between the
VO's scale and the GNSS's (on furrow.sim's train-ploughed run: VO 0.72 % short, fused 0.43 %
short with 247 fixes). One scalar lambda, true camera translation = (1 + lambda) x the VO's,
fixes that: with GNSS it is observed, without it is not (scale and slip are degenerate) and
only its prior remains.

The VO factors then depend on lambda, so they leave the native graph for
:class:`VOScaleBlock`, which evaluates all of them at once in numpy, as the wheel-slip block
does: for the step from keyframe a to b with body-frame measurement [R_m, t_m + lambda u]
(u = R_bc t_cam: the body-frame translation is linear in lambda),

    e_rot   = Log(R_m^T R_a^T R_b)
    e_trans = R_a^T (p_b - p_a) - (t_m + lambda u)

whitened with the VO covariance moved to this residual (its translation block rotated by R_m)
and reweighted by the same robust kernel (Huber or Cauchy, GTSAM's threshold), so that to first
order it is GTSAM's BetweenFactorPose3 on the scaled measurement.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import gtsam
import numpy as np

from furrow.graph.factors import extract_poses, relative_motion, relative_motion_jacobians
from furrow.graph.keys import pose_key
from furrow.graph.lie import log_so3

__all__ = [
    "VO_SCALE_KEY",
    "CombinedBlock",
    "VOScaleBlock",
    "VOScaleSteps",
    "vo_scale_residuals",
]

VO_SCALE_KEY = gtsam.Symbol("l", 0).key()
"""Key of lambda (a 1-vector): true camera translation = (1 + lambda) x the VO's."""


@dataclass(frozen=True)
class VOScaleSteps:
    """The VO steps of a graph in the body frame: keyframes ``i0``, ``i1`` (M,), unscaled
    measurement ``T_body`` (M, 4, 4), ``u`` (M, 3) = R_bc t_cam (the translation's change per
    unit lambda), ``cov`` (M, 6, 6) the body-frame covariance in GTSAM's [rot, trans] tangent,
    and the robust ``kernel`` ("none", "huber", "cauchy") with its threshold ``k``."""

    i0: np.ndarray
    i1: np.ndarray
    T_body: np.ndarray
    u: np.ndarray
    cov: np.ndarray
    kernel: str = "none"
    k: float = 0.0

    def __len__(self) -> int:
        return int(self.i0.size)

    @cached_property
    def sqrt_info(self) -> np.ndarray:
        """(M, 6, 6) L with L^T L the information of [e_rot, e_trans]: the covariance's
        translation rows and columns rotated by R_m (T_m Exp(xi) moves t_m by R_m xi_t)."""
        B = np.tile(np.eye(6), (len(self), 1, 1))
        B[:, 3:, 3:] = self.T_body[:, :3, :3]
        C = B @ self.cov @ np.swapaxes(B, -1, -2)
        C = 0.5 * (C + np.swapaxes(C, -1, -2))
        return np.swapaxes(np.linalg.cholesky(np.linalg.inv(C)), -1, -2)


def vo_scale_residuals(
    T0: np.ndarray, T1: np.ndarray, lam: float, steps: VOScaleSteps, jacobians: bool = False
) -> tuple[np.ndarray, ...]:
    """Whitened residuals (M, 6) of the scaled VO factors, their robust loss (M,), and with
    ``jacobians`` the whitened, reweighted Jacobians with respect to GTSAM's Pose3 tangent at
    ``T0`` = X_i0 and ``T1`` = X_i1 (M, 6, 6) and to lambda (M, 6, 1), with the reweighted
    residuals (M, 6) they go with.

    Returns:
        ``(r_w, loss)`` or ``(r_w, loss, rr, H0, H1, Hl)``.
    """
    R_rel, t_rel = relative_motion(T0, T1)
    Rm = steps.T_body[:, :3, :3]
    e_rot = log_so3(np.swapaxes(Rm, -1, -2) @ R_rel)
    e_trans = t_rel - (steps.T_body[:, :3, 3] + lam * steps.u)
    r = np.concatenate([e_rot, e_trans], axis=1)
    L = steps.sqrt_info
    r_w = np.einsum("kij,kj->ki", L, r)
    e = np.linalg.norm(r_w, axis=1)
    k = steps.k
    if steps.kernel == "huber":
        loss = np.where(e <= k, 0.5 * e**2, k * (e - 0.5 * k))
        w = np.where(e <= k, 1.0, k / np.maximum(e, 1e-300))
    elif steps.kernel == "cauchy":
        loss = 0.5 * k**2 * np.log1p((e / k) ** 2)
        w = 1.0 / (1.0 + (e / k) ** 2)
    else:
        loss, w = 0.5 * e**2, np.ones_like(e)
    if not jacobians:
        return r_w, loss
    m = r.shape[0]
    H0, H1 = relative_motion_jacobians(R_rel, t_rel, e_rot)
    Hl = np.zeros((m, 6, 1))
    Hl[:, 3:, 0] = -steps.u
    sw = np.sqrt(w)[:, None, None]
    return (
        r_w,
        loss,
        r_w * sw[:, :, 0],
        sw * (L @ H0),
        sw * (L @ H1),
        sw * (L @ Hl),
    )


class VOScaleBlock:
    """The VO factors with the scale lambda, all evaluated at once in numpy (the Values must
    hold the poses of exactly the keyframes ``kf`` and lambda)."""

    def __init__(self, steps: VOScaleSteps) -> None:
        self.steps = steps
        self._keys = (
            [pose_key(int(i)) for i in steps.i0],
            [pose_key(int(i)) for i in steps.i1],
        )
        self._unit = gtsam.noiseModel.Unit.Create(6)

    def __len__(self) -> int:
        return len(self.steps)

    def evaluate(
        self, values: gtsam.Values, kf: np.ndarray, jacobians: bool = True
    ) -> tuple[float, tuple[np.ndarray, ...] | None]:
        """Robust error at ``values`` and, with ``jacobians``, what :meth:`push_linear`
        needs."""
        if len(self) == 0:
            return 0.0, None
        poses = extract_poses(values)
        i0 = np.searchsorted(kf, self.steps.i0)
        i1 = np.searchsorted(kf, self.steps.i1)
        lam = float(values.atVector(VO_SCALE_KEY)[0])
        out = vo_scale_residuals(poses[i0], poses[i1], lam, self.steps, jacobians)
        return float(np.sum(out[1])), (out[2:] if jacobians else None)

    def push_linear(self, gfg: gtsam.GaussianFactorGraph, lin: tuple[np.ndarray, ...]) -> None:
        """Append one JacobianFactor on (X_i0, X_i1, lambda) per step (b = -r)."""
        rr, H0, H1, Hl = lin
        b = -rr
        k0, k1 = self._keys
        jf = gtsam.JacobianFactor
        unit = self._unit
        push = gfg.push_back
        for i in range(rr.shape[0]):
            push(jf(k0[i], H0[i], k1[i], H1[i], VO_SCALE_KEY, Hl[i], b[i], unit))

    def linearize_into(
        self, gfg: gtsam.GaussianFactorGraph, values: gtsam.Values, kf: np.ndarray
    ) -> None:
        """Append the block's JacobianFactors at ``values`` to ``gfg``."""
        _, lin = self.evaluate(values, kf)
        if lin is not None:
            self.push_linear(gfg, lin)


class CombinedBlock:
    """Several numpy-side blocks (the wheel-slip block, the VO-scale block) behind the one
    interface :func:`furrow.graph.smoothers.gauss_newton` drives."""

    def __init__(self, *blocks: object) -> None:
        self.blocks = [b for b in blocks if b is not None and len(b) > 0]

    def __len__(self) -> int:
        return sum(len(b) for b in self.blocks)

    def evaluate(
        self, values: gtsam.Values, kf: np.ndarray, jacobians: bool = True
    ) -> tuple[float, list | None]:
        err, lins = 0.0, []
        for b in self.blocks:
            e, lin = b.evaluate(values, kf, jacobians)
            err += e
            lins.append(lin)
        return err, (lins if jacobians else None)

    def push_linear(self, gfg: gtsam.GaussianFactorGraph, lin: list) -> None:
        for b, part in zip(self.blocks, lin, strict=True):
            if part is not None:
                b.push_linear(gfg, part)

    def linearize_into(
        self, gfg: gtsam.GaussianFactorGraph, values: gtsam.Values, kf: np.ndarray
    ) -> None:
        for b in self.blocks:
            b.linearize_into(gfg, values, kf)
