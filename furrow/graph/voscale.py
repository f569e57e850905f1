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
:class:`VOScaleBlock`: for each step a ``BetweenFactorPose3`` on the scaled measurement is
built at the current lambda (its robust kernel, whitening and pose Jacobians are GTSAM's), and
the column for lambda is added, d(residual)/d(lambda) by central differences, whitened and
reweighted as GTSAM's robust model does the pose columns. In the body frame the scaled
measurement is T_b(lambda) = [R_b, t_b + lambda R_bc t_cam], linear in lambda.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from furrow.graph.keys import pose_key

__all__ = ["VO_SCALE_KEY", "CombinedBlock", "VOScaleBlock", "VOScaleSteps"]

VO_SCALE_KEY = gtsam.Symbol("l", 0).key()
"""Key of lambda (a 1-vector): true camera translation = (1 + lambda) x the VO's."""

_EPS = 1e-6


@dataclass(frozen=True)
class VOScaleSteps:
    """The VO steps of a graph in the body frame: keyframes ``i0``, ``i1`` (M,), unscaled
    measurement ``T_body`` (M, 4, 4), ``u`` (M, 3) = R_bc t_cam (the translation's change per
    unit lambda), and each step's noise ``models`` (robust as the native VO factors)."""

    i0: np.ndarray
    i1: np.ndarray
    T_body: np.ndarray
    u: np.ndarray
    models: list

    def __len__(self) -> int:
        return int(self.i0.size)

    def factor(self, j: int, lam: float, robust: bool = True) -> gtsam.BetweenFactorPose3:
        """Step ``j`` as a BetweenFactorPose3 with the measurement scaled by ``lam``."""
        T = self.T_body[j].copy()
        T[:3, 3] += lam * self.u[j]
        model = self.models[j] if robust else gtsam.noiseModel.Unit.Create(6)
        return gtsam.BetweenFactorPose3(
            pose_key(int(self.i0[j])), pose_key(int(self.i1[j])), gtsam.Pose3(T), model
        )


class VOScaleBlock:
    """The VO factors with the scale lambda, evaluated and linearised from Python (one GTSAM
    factor per step and evaluation; the VO steps are a fifth of the keyframes)."""

    def __init__(self, steps: VOScaleSteps) -> None:
        self.steps = steps
        self._unit = gtsam.noiseModel.Unit.Create(6)

    def __len__(self) -> int:
        return len(self.steps)

    def evaluate(
        self, values: gtsam.Values, kf: np.ndarray, jacobians: bool = True
    ) -> tuple[float, list[gtsam.JacobianFactor] | None]:
        """Error at ``values`` and, with ``jacobians``, the whitened JacobianFactors on
        (X_i0, X_i1, lambda)."""
        lam = float(values.atVector(VO_SCALE_KEY)[0])
        err = 0.0
        lin: list[gtsam.JacobianFactor] | None = [] if jacobians else None
        s = self.steps
        for j in range(len(s)):
            f = s.factor(j, lam)
            err += f.error(values)
            if lin is None:
                continue
            A, b = f.linearize(values).jacobian()
            model = f.noiseModel()
            r = f.unwhitenedError(values)
            dr = (
                s.factor(j, lam + _EPS, False).unwhitenedError(values)
                - s.factor(j, lam - _EPS, False).unwhitenedError(values)
            ) / (2 * _EPS)
            if isinstance(model, gtsam.noiseModel.Robust):
                base = np.asarray(model.unweightedWhiten(r))
                nb = float(np.linalg.norm(base))
                sw = float(np.linalg.norm(model.whiten(r))) / nb if nb > 0 else 1.0
                col = sw * np.asarray(model.unweightedWhiten(dr))
            else:
                col = np.asarray(model.whiten(dr))
            lin.append(
                gtsam.JacobianFactor(
                    pose_key(int(s.i0[j])),
                    A[:, :6],
                    pose_key(int(s.i1[j])),
                    A[:, 6:],
                    VO_SCALE_KEY,
                    col.reshape(6, 1),
                    b,
                    self._unit,
                )
            )
        return err, lin

    def push_linear(self, gfg: gtsam.GaussianFactorGraph, lin: list[gtsam.JacobianFactor]) -> None:
        """Append the factors of :meth:`evaluate` to ``gfg``."""
        for f in lin:
            gfg.push_back(f)

    def linearize_into(
        self, gfg: gtsam.GaussianFactorGraph, values: gtsam.Values, kf: np.ndarray
    ) -> None:
        """Append the block's JacobianFactors at ``values`` to ``gfg``."""
        _, lin = self.evaluate(values, kf)
        assert lin is not None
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
