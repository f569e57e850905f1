"""A GNSS bias state: the receiver's correlated error as a Gauss-Markov process (issue 15).

A consumer or SBAS fix carries metres of error that decorrelate over minutes (furrow.sim's
``consumer`` profile: 1.5 m per horizontal axis, 3.75 m vertical, 180 s). As white noise
that error pulls the trajectory, and the slip with it, wherever it drifts. Here each
keyframe with a fix has a bias b_k (ENU, m; key ``g`` k) and

- each fix: z_j = t_k + R_k lever + b_k + white noise with the fix's covariance (after the
  graph's inflation and floors), under the GNSS robust kernel (Huber / Cauchy on the norm of
  the whitened residual, threshold ``graph.robust_quantile`` of chi(3)) against multipath
  jumps;
- between consecutive bias keyframes (dt apart): b_k' = phi b_k + w, phi = exp(-dt / tau),
  w ~ N(0, (1 - phi^2) sigma^2) per axis (sigma horizontal / vertical): the exact
  discretisation of a first-order Gauss-Markov process; the first b ~ N(0, sigma^2).

Everything is evaluated at once in numpy and appended as JacobianFactors to the natively
linearised graph, like the wheel-slip block (cost linear in N: ../shared/PITFALLS.md).

Which process (``graph.gnss_bias: auto``, the default) comes from the log itself:
:func:`receiver_class` reads the receiver's class off its NavSatStatus and reported
covariance (issue 24).
"""

from __future__ import annotations

from typing import NamedTuple

import gtsam
import numpy as np

from furrow.graph.factors import extract_poses, robust_threshold
from furrow.graph.keys import pose_key
from furrow.streams import NAVSAT_STATUS, GnssData

__all__ = [
    "GNSS_BIAS_CHAR",
    "RECEIVER_CLASSES",
    "RTK_SIGMA_H_MAX_M",
    "SBAS_SIGMA_H_MAX_M",
    "GnssBiasBlock",
    "ReceiverClass",
    "gnss_bias_key",
    "gnss_receiver_summary",
    "receiver_class",
]

RECEIVER_CLASSES = ("rtk", "sbas", "consumer")
"""The receiver classes of graph.gnss_bias, from the narrowest bias to the widest."""

RTK_SIGMA_H_MAX_M = 0.1
"""Reported horizontal sigma, sqrt(var_east + var_north) (m), below which a fix is RTK's: a
fixed RTK solution reports 1-3 cm per axis, everything else (RTK float, SBAS, DGPS, a single
point) decimetres or more."""

SBAS_SIGMA_H_MAX_M = 1.0
"""Reported horizontal sigma (m) below which a fix is SBAS-corrected: WAAS/EGNOS fixes report
0.5-0.7 m (0.35-0.5 m per axis; furrow.sim's sbas profile 0.50 m), a consumer single-point
fix 1-3 m (datasheet CEP 2.5 m is 2.1 m per axis; furrow.sim's consumer profile, optimistic
by 2x, 1.08 m); 1 m lies between them."""

_STATUS_NAMES = {v: k.upper() for k, v in NAVSAT_STATUS.items()}  # 1 -> "SBAS_FIX"
_STATUS_CLASS = {0: "consumer", 1: "sbas", 2: "rtk"}
_COV_TYPE_NAMES = {0: "UNKNOWN", 1: "approximated", 2: "diagonal known", 3: "known"}


class ReceiverClass(NamedTuple):
    """A GNSS receiver's class (``rtk``, ``sbas`` or ``consumer``) and the one line that says
    why, for a user."""

    name: str
    reason: str


def _majority(a: np.ndarray) -> tuple[int, float]:
    vals, counts = np.unique(a, return_counts=True)
    i = int(np.argmax(counts))
    return int(vals[i]), float(counts[i] / a.size)


def receiver_class(gnss: GnssData) -> ReceiverClass:
    """The receiver class of ``gnss``'s fixes, from what the receiver says of them.

    - NavSatStatus (``gnss.status``), the status most fixes carry: GBAS_FIX -> rtk, SBAS_FIX
      -> sbas, FIX (no augmentation) -> consumer.
    - The reported horizontal sigma, sqrt(var_east + var_north) of ``cov_3x3``, median over
      the fixes: below :data:`RTK_SIGMA_H_MAX_M` rtk, below :data:`SBAS_SIGMA_H_MAX_M` sbas,
      else consumer. A covariance of type UNKNOWN (``cov_type`` 0 on most fixes) or all zero
      says nothing.

    The two combine so that the bias model is never narrower than the receiver's own words:
    without a status, the covariance decides (consumer, the widest bias and the safe choice,
    when it says nothing either); with GBAS or SBAS, the wider of the two classes (an RTK
    float solution reports decimetres under GBAS_FIX); with a plain FIX, consumer, unless
    the sigma is an RTK fix's (a driver that does not report the augmentation). The fix
    rate (median interval) is given in the reason as supporting evidence only: receivers
    of every class log at 1-10 Hz.
    """
    n = len(gnss)
    parts: list[str] = []
    by_status = status_name = None
    if gnss.status is not None and np.any(gnss.status >= 0):
        top, share = _majority(gnss.status[gnss.status >= 0])
        share *= float(np.mean(gnss.status >= 0))  # of all the fixes
        status_name = _STATUS_NAMES.get(top, f"status {top}")
        by_status = _STATUS_CLASS.get(top)
        parts.append(f"status {status_name} on {100 * share:.0f} % of {n} fixes")
    else:
        parts.append(f"no NavSatStatus on its {n} fixes")
    cov_type = None if gnss.cov_type is None else _majority(gnss.cov_type)[0]
    c = gnss.cov_3x3
    sigma_h = float(np.median(np.sqrt(np.maximum(c[:, 0, 0] + c[:, 1, 1], 0.0))))
    if cov_type == 0 or not np.any(c):
        by_cov = None
        parts.append("no reported covariance (type UNKNOWN or zero)")
    else:
        by_cov = (
            "rtk"
            if sigma_h < RTK_SIGMA_H_MAX_M
            else "sbas"
            if sigma_h < SBAS_SIGMA_H_MAX_M
            else "consumer"
        )
        kind = "" if cov_type is None else f" ({_COV_TYPE_NAMES.get(cov_type, cov_type)})"
        parts.append(f"reported horizontal sigma {_metres(sigma_h)}{kind}")
    if n > 1:
        dt_s = float(np.median(np.diff(gnss.t_ns))) * 1e-9
        if dt_s > 0:
            parts.append(f"{1.0 / dt_s:.1f} Hz")
    rank = RECEIVER_CLASSES.index
    why = ""
    if by_status is None:
        name = by_cov or "consumer"
        if by_cov is None:
            why = "; nothing tells the class: consumer, the widest bias, is the safe choice"
    elif by_status == "consumer":
        name = "rtk" if by_cov == "rtk" else "consumer"
        if name == "rtk":
            why = "; a cm-level sigma under a plain FIX: an RTK fix whose driver omits GBAS_FIX"
        elif by_cov == "sbas":
            why = "; a plain FIX is not augmented, whatever sigma it reports"
    else:
        name = by_status if by_cov is None else max(by_status, by_cov, key=rank)
        if name != by_status:
            why = f"; the sigma is a {name} fix's, wider than {status_name} implies"
    return ReceiverClass(name, f"GNSS receiver class {name}: {', '.join(parts)}{why}")


def _metres(x: float) -> str:
    return f"{x:.3f} m" if x < 0.1 else f"{x:.2f} m" if x < 10 else f"{x:.0f} m"


def gnss_receiver_summary(
    receiver: ReceiverClass, setting: str, bias_model: str, process: tuple | None
) -> dict[str, str]:
    """metrics.json's ``gnss_receiver``: the receiver's ``class`` and ``reason``, the bias
    model the graph used (``bias_model``: a receiver class or ``off``) under
    ``graph.gnss_bias`` = ``setting``, and ``note``, one line for the report."""
    if process is None:
        model = "the fixes fused as white noise"
        if setting == "auto":
            model += " (the fixed-lag smoother carries no GNSS bias)"
    else:
        h, v, tau = process
        model = (
            f"the {bias_model} class's GNSS bias ({_metres(h)} horizontal, {_metres(v)} "
            f"vertical, {tau:.0f} s)"
        )
    how = "graph.gnss_bias auto" if setting == "auto" else f"graph.gnss_bias {setting} (set)"
    return {
        "class": receiver.name,
        "reason": receiver.reason,
        "bias_model": bias_model,
        "setting": setting,
        "note": f"{receiver.reason}. {how}: {model}.",
    }


GNSS_BIAS_CHAR = "g"


def gnss_bias_key(k: int) -> int:
    """Key of the GNSS bias at keyframe ``k`` (a Vector3, ENU, m)."""
    return int(gtsam.Symbol(GNSS_BIAS_CHAR, int(k)).key())


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class GnssBiasBlock:
    """The GNSS fixes with a Gauss-Markov bias per fix keyframe (see the module docstring).

    ``fix_kf`` (M,) keyframe of each fix; ``position_enu_m`` (M, 3); ``cov_3x3`` (M, 3, 3) the
    white part's covariance; ``t_kf_ns`` (N,) keyframe times; ``sigma_m`` (3,) the bias's std
    per axis (east, north, up); ``corr_s`` its time constant; ``kernel`` ``huber``, ``cauchy``
    or ``none``.
    """

    def __init__(
        self,
        fix_kf: np.ndarray,
        position_enu_m: np.ndarray,
        cov_3x3: np.ndarray,
        lever_arm_m: np.ndarray,
        t_kf_ns: np.ndarray,
        sigma_m: np.ndarray,
        corr_s: float,
        kernel: str = "huber",
        quantile: float = 0.95,
    ) -> None:
        self.fix_kf = np.asarray(fix_kf, np.int64)
        self.z = np.asarray(position_enu_m, np.float64).reshape(-1, 3)
        cov = np.asarray(cov_3x3, np.float64).reshape(-1, 3, 3)
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        # whitening W = L^-1 with cov = L L^T: ||W r||^2 = r^T cov^-1 r
        self.W = np.linalg.inv(np.linalg.cholesky(cov)) if len(cov) else np.zeros((0, 3, 3))
        self.arm = np.asarray(lever_arm_m, np.float64)
        self.bias_kf = np.unique(self.fix_kf)
        self.fix_bias = np.searchsorted(self.bias_kf, self.fix_kf)
        sigma = np.asarray(sigma_m, np.float64)
        t = np.asarray(t_kf_ns, np.int64)[self.bias_kf] * 1e-9
        phi = np.exp(-np.diff(t) / float(corr_s))
        self.phi = phi
        self.link_sigma = np.sqrt(np.maximum(1.0 - phi**2, 1e-12))[:, None] * sigma[None, :]
        self.prior_sigma = sigma
        self.kernel = kernel
        self.k = robust_threshold(3, quantile) if kernel != "none" else np.inf
        self._unit3 = gtsam.noiseModel.Unit.Create(3)

    def __len__(self) -> int:
        return int(self.fix_kf.size)

    @property
    def keys(self) -> list[int]:
        """The bias keys, in keyframe order."""
        return [gnss_bias_key(int(k)) for k in self.bias_kf]

    def after(self) -> dict[int, list[int]]:
        """Ordering: each bias right after its keyframe's Z and X."""
        return {int(k): [gnss_bias_key(int(k))] for k in self.bias_kf}

    def insert_initial(self, values: gtsam.Values) -> None:
        """Insert zero biases for the keys ``values`` lacks."""
        for key in self.keys:
            if not values.exists(key):
                values.insert(key, np.zeros(3))

    def biases(self, values: gtsam.Values) -> np.ndarray:
        """(B, 3) the biases in ``values``, in keyframe order (m)."""
        return np.array([values.atVector(key) for key in self.keys]).reshape(-1, 3)

    def _weights(self, norm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Robust weight and loss of each whitened residual norm."""
        k = self.k
        if self.kernel == "huber":
            w = np.where(norm <= k, 1.0, k / np.maximum(norm, 1e-300))
            loss = np.where(norm <= k, 0.5 * norm**2, k * norm - 0.5 * k * k)
        elif self.kernel == "cauchy":
            w = 1.0 / (1.0 + (norm / k) ** 2)
            loss = 0.5 * k * k * np.log1p((norm / k) ** 2)
        else:
            w = np.ones_like(norm)
            loss = 0.5 * norm**2
        return w, loss

    def evaluate(
        self, values: gtsam.Values, kf: np.ndarray, jacobians: bool = True
    ) -> tuple[float, tuple | None]:
        """Error (GTSAM's convention: the robust loss, 0.5 ||.||^2 for the Gaussian parts) at
        ``values`` and, with ``jacobians``, what :meth:`push_linear` needs."""
        if len(self) == 0:
            return 0.0, None
        poses = extract_poses(values)
        T = poses[np.searchsorted(kf, self.fix_kf)]
        b = self.biases(values)
        R, t = T[:, :3, :3], T[:, :3, 3]
        r = t + R @ self.arm + b[self.fix_bias] - self.z
        wr = np.einsum("nij,nj->ni", self.W, r)
        w, loss = self._weights(np.linalg.norm(wr, axis=1))
        d = b[1:] - self.phi[:, None] * b[:-1]
        link = d / self.link_sigma
        prior = b[0] / self.prior_sigma
        err = float(loss.sum() + 0.5 * np.sum(link**2) + 0.5 * np.sum(prior**2))
        if not jacobians:
            return err, None
        sw = np.sqrt(w)[:, None, None]
        H_rot = -R @ _skew_stack(self.arm, len(R))
        A_pose = sw * (self.W @ np.concatenate([H_rot, R], axis=2))  # (M, 3, 6)
        A_bias = sw * self.W
        rhs = -(np.sqrt(w)[:, None] * wr)
        return err, (A_pose, A_bias, rhs, link, prior)

    def push_linear(self, gfg: gtsam.GaussianFactorGraph, lin: tuple) -> None:
        """Append the linearised fixes, links and prior as JacobianFactors."""
        A_pose, A_bias, rhs, link, prior = lin
        unit = self._unit3
        keys = self.keys
        for j in range(len(self)):
            gfg.push_back(
                gtsam.JacobianFactor(
                    pose_key(int(self.fix_kf[j])),
                    A_pose[j],
                    keys[int(self.fix_bias[j])],
                    A_bias[j],
                    rhs[j],
                    unit,
                )
            )
        eye = np.eye(3)
        for i in range(len(keys) - 1):
            s = self.link_sigma[i]
            gfg.push_back(
                gtsam.JacobianFactor(
                    keys[i], -self.phi[i] * eye / s[:, None], keys[i + 1], eye / s[:, None],
                    -link[i], unit,
                )
            )  # fmt: skip
        gfg.push_back(gtsam.JacobianFactor(keys[0], eye / self.prior_sigma[:, None], -prior, unit))

    def linearize_into(
        self, gfg: gtsam.GaussianFactorGraph, values: gtsam.Values, kf: np.ndarray
    ) -> None:
        """Evaluate at ``values`` and append the linear factors."""
        _, lin = self.evaluate(values, kf)
        if lin is not None:
            self.push_linear(gfg, lin)


def _skew_stack(v: np.ndarray, n: int) -> np.ndarray:
    return np.broadcast_to(_skew(v), (n, 3, 3))
