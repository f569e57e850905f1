"""The VO's scale as a latent variable of the graph.

A stereo VO's translation scale rests on its calibration (baseline, disparity offset): an error
there scales every step of a run alike. The VO's per-step covariances are independent from
step to step and cannot carry it, so a graph that trusts them puts the scale error into the
slip (1 - d / W moves by the scale error) and, with GNSS, pulls the fused path between the
VO's scale and the GNSS's (on furrow.sim's train-ploughed run: VO 0.72 % short, fused 0.43 %
short with 247 fixes). One scalar lambda, true camera translation = (1 + lambda) x the VO's,
fixes that: with GNSS it is observed, without it is not (scale and slip are degenerate) and
only its prior remains.

Only as far as the fixes observe it (``graph.vo_scale_min_information``, issue 24): a scale
the fixes barely tell (consumer or SBAS fixes over a short run: 3-20 % of its information
theirs) stays at its prior mean, a consider parameter as without GNSS. Estimated there, it
moved by up to a prior sigma on what the fixes' slow error and a spurious pull said, and the
fused path came out worse than VO alone (issue 24: 0.074-0.090 m against 0.035 m). The pull:
the VO's step noise that the slip random walk and the wheel counts absorb scales with
(1 + lambda) while their sigmas stay, so their cost falls with a shorter scale (about 7.5 per
unit lambda over 460 keyframes of furrow.sim's mixed route: -0.3 % on a scale the fixes tell to
2 %, -0.5 % over 300 m with a consumer receiver, all seeds short). The same residuals make the
wheels alone seem to observe the scale (70-76 % of the prior's information on parcels, none of
it real), so the share is the fixes' against the system without them
(:func:`scale_posterior_std` with and without the GNSS rows).

The VO factors then depend on lambda, so they leave the native graph for
:class:`VOScaleBlock`, which evaluates all of them at once in numpy, as the wheel-slip block
does: for the step from keyframe a to b with body-frame measurement [R_m, t_m + lambda u]
(u = R_bc t_cam: the body-frame translation is linear in lambda),

    e_rot   = Log(R_m^T R_a^T R_b)
    e_trans = R_a^T (p_b - p_a) - (t_m + lambda u)

whitened with the VO covariance moved to this residual (its translation block rotated by R_m)
and reweighted by the same robust kernel (Huber or Cauchy, GTSAM's threshold), so that to first
order it is GTSAM's BetweenFactorPose3 on the scaled measurement.

The VO's tilt drift. A stereo VO whose rig is off (a disparity offset, a baseline error) sees
the ground slightly bent and drifts in pitch (and roll) with the distance driven: on furrow.sim's
``parcels`` runs +0.027 and +0.040 deg/m in pitch (1.5-2.2 deg over 55 m), while its reported
rotation sigma is 0.01 deg per step. Trusted as white, that drift met the GNSS-held pitch and,
in every turn, found a cheaper way out: a body frame rolled by delta turns a yaw rate w into a
pitch rate delta x w, and the gyro bias took up what the gyro then disagreed with, so the
smoothed roll sat 0.76-0.79 deg off the truth (the VO factors' pull, against the attitude
factors; with the VO's rotations taken from the truth it was 0.12 deg). So the VO steps carry a
drift beta = [roll, pitch] per metre (body frame; yaw is left to the VO and the gyro as before)
that may wander with the scene (:class:`VODrift`: nodes every ``DRIFT_NODE_M`` of steps, a
random walk between them): the step's rotation residual is Log(R_m^T R_a^T R_b Exp(s beta))
with s the step's length, and the attitude factors, the gyro and the GNSS observe beta.
The whitening is the lower-triangular one (rotation rows first, then the translation given the
rotation), and the translation rows take the rotation residual without the drift: the
translation error that the VO's covariance ties to its rotation error moves with the drift, so
the rotation rows act on (X_a, X_b, beta) and the translation rows on (X_a, X_b, lambda),
each a JacobianFactor of GTSAM's three keys at most.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import gtsam
import numpy as np

from furrow.graph.factors import extract_poses, relative_motion, relative_motion_jacobians
from furrow.graph.keys import pose_key
from furrow.graph.lie import exp_so3, jl_so3, jr_inv_so3, log_so3

__all__ = [
    "VO_DRIFT_KEY",
    "VO_SCALE_KEY",
    "CombinedBlock",
    "VOScaleBlock",
    "VODrift",
    "VOScaleSteps",
    "scale_posterior_std",
    "vo_drift_key",
    "vo_scale_residuals",
]

VO_SCALE_KEY = gtsam.Symbol("l", 0).key()
"""Key of lambda (a 1-vector): true camera translation = (1 + lambda) x the VO's."""

DRIFT_NODE_M = 5.0
"""Spacing (m of VO steps) of the tilt drift's nodes when it may wander."""


def vo_drift_key(j: int) -> int:
    """Key of the VO's tilt drift at node ``j`` (a 2-vector, rad per metre of step, about the
    body's x and y axes): the VO's step rotation is the true one times Exp(-s [beta, 0])."""
    return int(gtsam.Symbol("v", int(j)).key())


VO_DRIFT_KEY = vo_drift_key(0)
"""Key of the first (or only) node of the VO's tilt drift."""


@dataclass(frozen=True)
class VODrift:
    """The VO's tilt drift as nodes every ``DRIFT_NODE_M`` of VO steps, linked by a random walk
    of ``walk`` rad/m per sqrt(m) (one node for the whole run when ``walk`` is 0), the first
    with a prior of ``sigma`` rad/m: ``node`` (M,) each step's node."""

    node: np.ndarray
    last_kf: np.ndarray
    sigma: float
    walk: float

    @classmethod
    def of(cls, steps: VOScaleSteps, sigma: float, walk: float) -> VODrift:
        """The nodes of ``steps`` (in keyframe order)."""
        order = np.argsort(steps.i0, kind="stable")
        node = np.zeros(len(steps), np.int64)
        if walk > 0 and len(steps):
            along = np.cumsum(steps.length_m[order]) - steps.length_m[order]
            node[order] = np.floor(along / DRIFT_NODE_M).astype(np.int64)
            _, node = np.unique(node, return_inverse=True)  # no empty nodes
        n = int(node.max()) + 1 if len(steps) else 0
        last = np.zeros(n, np.int64)
        np.maximum.at(last, node, steps.i1.astype(np.int64))
        return cls(node, last, float(sigma), float(walk))

    def __len__(self) -> int:
        return int(self.last_kf.size)

    @property
    def keys(self) -> list[int]:
        return [vo_drift_key(j) for j in range(len(self))]

    def factors(self) -> list[gtsam.NonlinearFactor]:
        """The prior of the first node and the random walk between nodes (native)."""
        out: list[gtsam.NonlinearFactor] = [
            gtsam.PriorFactorVector(
                vo_drift_key(0), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, self.sigma)
            )
        ]
        step = gtsam.noiseModel.Isotropic.Sigma(2, max(self.walk * math.sqrt(DRIFT_NODE_M), 1e-12))
        for j in range(len(self) - 1):
            out.append(
                gtsam.BetweenFactorVector(vo_drift_key(j), vo_drift_key(j + 1), np.zeros(2), step)
            )
        return out

    def after(self) -> dict[int, list[int]]:
        """Ordering: each node right after the last keyframe its steps touch."""
        out: dict[int, list[int]] = {}
        for j, k in enumerate(self.last_kf):
            out.setdefault(int(k), []).append(vo_drift_key(j))
        return out

    def values(self, values: gtsam.Values) -> np.ndarray:
        """(nodes, 2) the drift in ``values``."""
        return np.array([values.atVector(k) for k in self.keys]).reshape(-1, 2)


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
        """(M, 6, 6) lower-triangular L with L^T L the information of [e_rot, e_trans] (L =
        chol(C)^-1: its rotation rows whiten the rotation alone, its translation rows the
        translation given the rotation): the covariance's translation rows and columns
        rotated by R_m (T_m Exp(xi) moves t_m by R_m xi_t)."""
        B = np.tile(np.eye(6), (len(self), 1, 1))
        B[:, 3:, 3:] = self.T_body[:, :3, :3]
        C = B @ self.cov @ np.swapaxes(B, -1, -2)
        C = 0.5 * (C + np.swapaxes(C, -1, -2))
        return np.linalg.inv(np.linalg.cholesky(C))

    @cached_property
    def length_m(self) -> np.ndarray:
        """(M,) the steps' length (m, at lambda's prior mean): the drift's lever."""
        return np.linalg.norm(self.T_body[:, :3, 3], axis=1)


def vo_scale_residuals(
    T0: np.ndarray,
    T1: np.ndarray,
    lam: float,
    steps: VOScaleSteps,
    jacobians: bool = False,
    drift: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Whitened residuals (M, 6) of the scaled VO factors, their robust loss (M,), and with
    ``jacobians`` the whitened, reweighted Jacobians with respect to GTSAM's Pose3 tangent at
    ``T0`` = X_i0 and ``T1`` = X_i1 (M, 6, 6), to lambda (M, 6, 1) and to the tilt drift
    ``drift`` (M, 6, 2; None without a drift), with the reweighted residuals (M, 6) they go
    with. ``drift`` (2,) or (M, 2): the VO's roll and pitch drift per metre (module docstring),
    one for all steps or each step's.

    Returns:
        ``(r_w, loss)`` or ``(r_w, loss, rr, H0, H1, Hl, Hd)``.
    """
    R_rel, t_rel = relative_motion(T0, T1)
    Rm = steps.T_body[:, :3, :3]
    E = np.swapaxes(Rm, -1, -2) @ R_rel
    e_rot0 = log_so3(E)
    m = E.shape[0]
    if drift is not None:
        sb = np.zeros((m, 3))
        sb[:, :2] = steps.length_m[:, None] * np.asarray(drift, np.float64).reshape(-1, 2)
        D = exp_so3(sb)
        e_rot = log_so3(E @ D)
    else:
        e_rot = e_rot0
    e_trans = t_rel - (steps.T_body[:, :3, 3] + lam * steps.u)
    L = steps.sqrt_info
    L11, L21, L22 = L[:, :3, :3], L[:, 3:, :3], L[:, 3:, 3:]
    r_w = np.concatenate(
        [
            np.einsum("kij,kj->ki", L11, e_rot),
            np.einsum("kij,kj->ki", L21, e_rot0) + np.einsum("kij,kj->ki", L22, e_trans),
        ],
        axis=1,
    )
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
    H0, H1 = relative_motion_jacobians(R_rel, t_rel, e_rot0)
    # the rotation rows at the drift-corrected residual Log(E D): X_b's rotation enters as
    # E D Exp(D^T xi), X_a's as E D Exp(-(R_rel D)^T xi)
    H0r, H1r = H0[:, :3].copy(), H1[:, :3].copy()
    Hd = None
    if drift is not None:
        Jri = jr_inv_so3(e_rot)
        Dt = np.swapaxes(D, -1, -2)
        H0r[:, :, :3] = -Jri @ Dt @ np.swapaxes(R_rel, -1, -2)
        H1r[:, :, :3] = Jri @ Dt
        # Exp(s (beta + d)) = Exp(s beta) Exp(J_r(s beta) s d), J_r(x) = J_l(-x)
        Jd = Jri @ jl_so3(-sb) * steps.length_m[:, None, None]
        Hd = np.zeros((m, 6, 2))
        Hd[:, :3] = L11 @ Jd[:, :, :2]
    Hw0 = np.concatenate([L11 @ H0r, L21 @ H0[:, :3] + L22 @ H0[:, 3:]], axis=1)
    Hw1 = np.concatenate([L11 @ H1r, L21 @ H1[:, :3] + L22 @ H1[:, 3:]], axis=1)
    Hl = np.zeros((m, 6, 1))
    Hl[:, 3:, 0] = -np.einsum("kij,kj->ki", L22, steps.u)
    sw = np.sqrt(w)[:, None, None]
    return (
        r_w,
        loss,
        r_w * sw[:, :, 0],
        sw * Hw0,
        sw * Hw1,
        sw * Hl,
        None if Hd is None else sw * Hd,
    )


class VOScaleBlock:
    """The VO factors, all evaluated at once in numpy, with the scale lambda (``scale``) and
    the tilt drift (``drift``) among their variables (the Values must hold the poses of
    exactly the keyframes ``kf``, and lambda and the drift when they are used)."""

    def __init__(
        self, steps: VOScaleSteps, scale: bool = True, drift: VODrift | None = None
    ) -> None:
        self.steps = steps
        self.scale = scale
        self.drift = drift
        self._dkeys = [] if drift is None else [vo_drift_key(int(j)) for j in drift.node]
        self._keys = (
            [pose_key(int(i)) for i in steps.i0],
            [pose_key(int(i)) for i in steps.i1],
        )
        self._unit = gtsam.noiseModel.Unit.Create(6)
        self._unit3 = gtsam.noiseModel.Unit.Create(3)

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
        lam = float(values.atVector(VO_SCALE_KEY)[0]) if self.scale else 0.0
        beta = None if self.drift is None else self.drift.values(values)[self.drift.node]
        out = vo_scale_residuals(poses[i0], poses[i1], lam, self.steps, jacobians, beta)
        return float(np.sum(out[1])), (out[2:] if jacobians else None)

    def push_linear(self, gfg: gtsam.GaussianFactorGraph, lin: tuple[np.ndarray, ...]) -> None:
        """Append the linearised steps (b = -r): one JacobianFactor on (X_i0, X_i1[, lambda])
        per step, or with the drift two, its rotation rows on (X_i0, X_i1, beta) and its
        translation rows on (X_i0, X_i1[, lambda])."""
        rr, H0, H1, Hl, Hd = lin
        b = -rr
        k0, k1 = self._keys
        jf = gtsam.JacobianFactor
        push = gfg.push_back
        lk = VO_SCALE_KEY
        if self.drift is None:
            unit = self._unit
            for i in range(rr.shape[0]):
                if self.scale:
                    push(jf(k0[i], H0[i], k1[i], H1[i], lk, Hl[i], b[i], unit))
                else:
                    push(jf(k0[i], H0[i], k1[i], H1[i], b[i], unit))
            return
        unit = self._unit3
        dk = self._dkeys
        for i in range(rr.shape[0]):
            push(jf(k0[i], H0[i, :3], k1[i], H1[i, :3], dk[i], Hd[i, :3], b[i, :3], unit))
            if self.scale:
                push(jf(k0[i], H0[i, 3:], k1[i], H1[i, 3:], lk, Hl[i, 3:], b[i, 3:], unit))
            else:
                push(jf(k0[i], H0[i, 3:], k1[i], H1[i, 3:], b[i, 3:], unit))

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


def scale_posterior_std(gfg: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering) -> float:
    """Posterior sigma of lambda in the linear system ``gfg`` (its prior included), with
    lambda last in ``ordering``: after the sequential elimination lambda's conditional has no
    parents, and its R (1 x 1, over the noise model's sigma) is the square root of lambda's
    marginal information. One elimination, as one Gauss-Newton iteration costs.

    Raises:
        ValueError: lambda is not the last variable of ``ordering``.
    """
    if ordering.at(ordering.size() - 1) != VO_SCALE_KEY:
        raise ValueError("scale_posterior_std: lambda must be eliminated last")
    bn = gfg.eliminateSequential(ordering)
    c = bn.at(bn.size() - 1)
    r = float(np.asarray(c.R())[0, 0])
    model = c.get_model()
    if model is not None:
        r /= float(np.asarray(model.sigmas())[0])
    return 1.0 / abs(r) if r != 0 else float("inf")
