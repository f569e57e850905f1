"""The graph's factors.

Native GTSAM factors carry every measurement that GTSAM can model on its own: VO relative
poses (``BetweenFactorPose3`` through T_body_cam, robust), IMU roll/pitch
(``AttitudeFactorPose3``), GNSS (``GPSFactor`` / ``GPSFactorArm``), the slip random walk
(``BetweenFactorVector``), priors, and the linear wheel-count factors (a ``JacobianFactor``
in a ``LinearContainerFactor``).

The wheel-slip odometry factor couples X_k, X_k+1 and Z_k = [S_k, b_k, c_k, a_k] (slip, gyro
bias, counted wheel travel, step travel: one 6-vector per keyframe, see
:mod:`furrow.graph.keys`) and has no native equivalent. A
Python ``gtsam.CustomFactor`` inside GTSAM's C++ optimisers costs O(N^2) (it receives a copy of
all Values on each call; ../shared/PITFALLS.md), so :class:`WheelSlipBlock` evaluates the
residuals and Jacobians of *all* intervals at once in numpy and appends them as
``gtsam.JacobianFactor`` to the natively linearised graph. :func:`wheel_slip_custom_factor`
wraps the same numpy model as a CustomFactor for small graphs and for checking.

Wheel-slip factor (6 rows, Pose3 tangent order [rot, trans]) for interval k:

    e_rot   = Log(Exp(b_k dt_k) R_gyro^T R_k^T R_k+1)         gyro relative rotation, bias b_k
    e_trans = R_k^T (p_k+1 - p_k) - (1 - S_k) a_k J_l(phi_gyro) e_x

with a_k the wheel travel over the interval (the integral of omega r, paper Eq. 22's V_t
integrated) and J_l(phi) e_x the chord direction of a constant-rate turn (exactly e_x when
driving straight): the forward displacement is (1 - S_k) a_k, the lateral and vertical ones
are zero up to the noise (non-holonomic motion).

Wheel-count factor (2 rows, Z_k and Z_k+1) for interval k, linear:

    e_step  = (c_k+1 - c_k - a_k) / sigma_acc     the step travel is the counted one's increment
    e_count = (c_k+1 - [(1 + rho_L) C^L_k+1 + (1 + rho_R) C^R_k+1] / 2) / sigma_count
                                                  the count at k+1 as measured

with C^L, C^R the measured wheel travel of each side (omega r with the undeformed radius r)
integrated up to keyframe k+1, rho = r0 / r - 1 each side's zero-condition rolling radius
(the latent constants, key ``RADIUS_KEY``, or fixed at their prior mean), sigma_acc the
encoders' accumulating noise over the step and sigma_count their non-accumulating error at the
keyframe (speed x the latch's timing jitter): a latch error moves one count, and so two
neighbouring steps in opposite directions, but never the travel over a longer stretch. Modelled
as white per step instead, it would grow as the square root of the number of steps. The
counted travel c and step travel a are therefore in true metres of zero-condition rolling, and
the slip S of the wheel-slip factor is the travel reduction against r0 (ASABE S296); the
paper's Eq. 22 slip against r is 1 - (1 - S)(1 + rho).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import gtsam
import numpy as np

from furrow.graph.keys import (
    RADIUS_KEY,
    Z_BIAS,
    Z_COUNT,
    Z_DIM,
    Z_SLIP,
    Z_TRAVEL,
    pose_key,
    slip_key,
)
from furrow.graph.lie import exp_so3, jl_inv_so3, jl_so3, jr_inv_so3, log_so3, skew

__all__ = [
    "WheelSlipBlock",
    "WheelSlipMeasurements",
    "attitude_factor",
    "gnss_factor",
    "relative_motion",
    "relative_motion_jacobians",
    "robust_model",
    "robust_threshold",
    "slip_random_walk_factor",
    "vo_between_factor",
    "vo_body_factor",
    "vo_measurement_in_body",
    "wheel_count_factors",
    "wheel_count_residuals",
    "wheel_slip_custom_factor",
    "wheel_slip_residuals",
]

E_X = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True)
class WheelSlipMeasurements:
    """Per-interval wheel + gyro measurements for K intervals (numpy arrays).

    ``i0``, ``i1`` (K,) keyframe indices the interval joins (slip and bias are Z_i0);
    ``travel_m`` (K,) W = integral of omega r; ``R_gyro`` (K, 3, 3) relative body rotation
    integrated from the raw gyro; ``dt_s`` (K,) interval length; ``sigma`` (K, 6) standard
    deviations of [e_rot (rad), e_trans (m)]; ``count_m`` (K,) the measured wheel travel
    integrated up to keyframe i1 (from the run's first keyframe); ``count_sigma_m`` (K,) its
    non-accumulating error there; ``travel_sigma_m`` (K,) the accumulating error of W;
    ``count_side_m`` (K, 2) the left and right sides' measured travel up to keyframe i1
    (their mean is ``count_m``; None: both sides are ``count_m``).
    """

    i0: np.ndarray
    i1: np.ndarray
    travel_m: np.ndarray
    R_gyro: np.ndarray
    dt_s: np.ndarray
    sigma: np.ndarray
    count_m: np.ndarray
    count_sigma_m: np.ndarray
    travel_sigma_m: np.ndarray
    count_side_m: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.i0.size)

    @property
    def chord_dir(self) -> np.ndarray:
        """(K, 3) unit-speed chord direction J_l(phi_gyro) e_x in the body frame at k."""
        return jl_so3(log_so3(self.R_gyro)) @ E_X

    def subset(self, mask: np.ndarray) -> WheelSlipMeasurements:
        """The intervals where ``mask`` is True (boolean or index array)."""
        return WheelSlipMeasurements(
            self.i0[mask],
            self.i1[mask],
            self.travel_m[mask],
            self.R_gyro[mask],
            self.dt_s[mask],
            self.sigma[mask],
            self.count_m[mask],
            self.count_sigma_m[mask],
            self.travel_sigma_m[mask],
            None if self.count_side_m is None else self.count_side_m[mask],
        )

    @property
    def sides(self) -> np.ndarray:
        """(K, 2) the sides' counted travel up to keyframe i1 (``count_m`` on both when the
        log has no sides)."""
        if self.count_side_m is not None:
            return self.count_side_m
        return np.repeat(np.asarray(self.count_m, np.float64)[:, None], 2, axis=1)

    def counted_m(self, rho: np.ndarray) -> np.ndarray:
        """(K,) the counted travel up to keyframe i1 in zero-condition metres for the radius
        scales ``rho`` = [rho_left, rho_right]: [(1 + rho_L) C^L + (1 + rho_R) C^R] / 2."""
        return 0.5 * (self.sides @ (1.0 + np.asarray(rho, np.float64).reshape(2)))


def relative_motion(T0: np.ndarray, T1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R_rel = R_0^T R_1 (K, 3, 3) and t_rel = R_0^T (p_1 - p_0) (K, 3) of (K, 4, 4) poses."""
    R0t = np.swapaxes(T0[:, :3, :3], -1, -2)
    return R0t @ T1[:, :3, :3], np.einsum("kij,kj->ki", R0t, T1[:, :3, 3] - T0[:, :3, 3])


def relative_motion_jacobians(
    R_rel: np.ndarray, t_rel: np.ndarray, e_rot: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians (K, 6, 6) of [e_rot, e_trans] = [Log(M^T R_rel), t_rel - const] with respect
    to GTSAM's Pose3 tangent at X_0 and X_1, where R_rel = R_0^T R_1 and t_rel = R_0^T (p_1 -
    p_0) (any fixed rotation M on the left of R_rel): the blocks the wheel-slip and the VO-scale
    factors share."""
    Jri = jr_inv_so3(e_rot)
    k = R_rel.shape[0]
    H0 = np.zeros((k, 6, 6))
    H0[:, :3, :3] = -Jri @ np.swapaxes(R_rel, -1, -2)
    H0[:, 3:, :3] = skew(t_rel)
    H0[:, 3:, 3:] = -np.eye(3)
    H1 = np.zeros((k, 6, 6))
    H1[:, :3, :3] = Jri
    H1[:, 3:, 3:] = R_rel
    return H0, H1


def wheel_slip_residuals(
    T0: np.ndarray,
    T1: np.ndarray,
    z: np.ndarray,
    meas: WheelSlipMeasurements,
    jacobians: bool = False,
    whiten: bool = True,
) -> tuple[np.ndarray, ...]:
    """Residuals (K, 6) of the wheel-slip factor and optionally their Jacobians.

    ``T0``, ``T1`` are (K, 4, 4) poses T_world_body at the interval ends, ``z`` (K, 6) the
    latent Z_i0 = [S, b_x, b_y, b_z, c, a] (gyro bias in rad/s, body frame; travel in m).
    Jacobians are with respect to GTSAM's Pose3 tangent at T0 and T1 (K, 6, 6) and to z
    (K, 6, 6). ``whiten`` divides rows by ``meas.sigma``.

    Returns:
        ``(r,)`` or ``(r, H0, H1, Hz)``.
    """
    z = np.asarray(z, np.float64).reshape(-1, Z_DIM)
    slip, bias, step = z[:, Z_SLIP], z[:, Z_BIAS], z[:, Z_TRAVEL]
    R_rel, t_rel = relative_motion(T0, T1)
    B = exp_so3(bias * meas.dt_s[:, None])
    e_rot = log_so3(B @ np.swapaxes(meas.R_gyro, -1, -2) @ R_rel)
    chord = meas.chord_dir
    wc = step[:, None] * chord
    e_trans = t_rel - (1.0 - slip)[:, None] * wc
    r = np.concatenate([e_rot, e_trans], axis=1)
    w = 1.0 / meas.sigma if whiten else np.ones_like(meas.sigma)
    if not jacobians:
        return (r * w,)
    k = r.shape[0]
    H0, H1 = relative_motion_jacobians(R_rel, t_rel, e_rot)
    Hz = np.zeros((k, 6, Z_DIM))
    Hz[:, 3:, Z_SLIP] = wc
    Hz[:, 3:, Z_TRAVEL] = -(1.0 - slip)[:, None] * chord
    # Exp((b + d) dt) = Exp(J_l(b dt) d dt) Exp(b dt)
    Hz[:, :3, Z_BIAS] = (
        jl_inv_so3(e_rot) @ jl_so3(bias * meas.dt_s[:, None]) * meas.dt_s[:, None, None]
    )
    wc_ = w[:, :, None]
    return r * w, H0 * wc_, H1 * wc_, Hz * wc_


def wheel_count_residuals(
    z0: np.ndarray,
    z1: np.ndarray,
    meas: WheelSlipMeasurements,
    jacobians: bool = False,
    whiten: bool = True,
    rho: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Residuals (K, 2) of the wheel-count factor [e_step, e_count] (linear, see the module
    docstring) and optionally their Jacobians (K, 2, 6) with respect to ``z0`` = Z_i0 and
    ``z1`` = Z_i1 (each (K, 6)) and (K, 2, 2) to the radius scales ``rho`` = [rho_L, rho_R]
    (0 when None). ``whiten`` divides by [travel_sigma_m, count_sigma_m].

    Returns:
        ``(r,)`` or ``(r, J0, J1, Jrho)``.
    """
    z0 = np.asarray(z0, np.float64).reshape(-1, Z_DIM)
    z1 = np.asarray(z1, np.float64).reshape(-1, Z_DIM)
    rho = np.zeros(2) if rho is None else np.asarray(rho, np.float64).reshape(2)
    r = np.column_stack(
        [
            z1[:, Z_COUNT] - z0[:, Z_COUNT] - z0[:, Z_TRAVEL],
            z1[:, Z_COUNT] - meas.counted_m(rho),
        ]
    )
    s = np.column_stack([meas.travel_sigma_m, meas.count_sigma_m])
    w = 1.0 / s if whiten else np.ones_like(s)
    if not jacobians:
        return (r * w,)
    k = r.shape[0]
    J0 = np.zeros((k, 2, Z_DIM))
    J0[:, 0, Z_COUNT] = -w[:, 0]
    J0[:, 0, Z_TRAVEL] = -w[:, 0]
    J1 = np.zeros((k, 2, Z_DIM))
    J1[:, 0, Z_COUNT] = w[:, 0]
    J1[:, 1, Z_COUNT] = w[:, 1]
    Jr = np.zeros((k, 2, 2))
    Jr[:, 1, :] = -0.5 * meas.sides * w[:, 1:2]
    return r * w, J0, J1, Jr


def wheel_count_factors(
    meas: WheelSlipMeasurements,
    z: np.ndarray,
    rho: np.ndarray | None = None,
    latent: bool = False,
) -> list[gtsam.NonlinearFactor]:
    """The wheel-count factors of ``meas`` as native factors, one per interval: the factor is
    linear, so its JacobianFactor (at ``z`` (N, 6), the Z of every keyframe, and the radius
    scales ``rho``) is wrapped once in a ``gtsam.LinearContainerFactor``, which GTSAM
    relinearises exactly in C++. With ``latent`` the factor also acts on ``RADIUS_KEY``;
    without, ``rho`` (default 0) is held fixed."""
    z = np.asarray(z, np.float64)
    rho = np.zeros(2) if rho is None else np.asarray(rho, np.float64).reshape(2)
    r, J0, J1, Jr = wheel_count_residuals(z[meas.i0], z[meas.i1], meas, jacobians=True, rho=rho)
    unit = gtsam.noiseModel.Unit.Create(2)
    out: list[gtsam.NonlinearFactor] = []
    for i in range(len(meas)):
        k0, k1 = slip_key(int(meas.i0[i])), slip_key(int(meas.i1[i]))
        lin = gtsam.Values()
        lin.insert(k0, z[meas.i0[i]].copy())
        lin.insert(k1, z[meas.i1[i]].copy())
        if latent:
            jf = gtsam.JacobianFactor(k0, J0[i], k1, J1[i], RADIUS_KEY, Jr[i], -r[i], unit)
            lin.insert(RADIUS_KEY, rho.copy())
        else:
            jf = gtsam.JacobianFactor(k0, J0[i], k1, J1[i], -r[i], unit)
        out.append(gtsam.LinearContainerFactor(jf, lin))
    return out


class WheelSlipBlock:
    """All wheel-slip factors of a graph, evaluated at once in numpy.

    The Values it is evaluated on must hold the poses and slips of exactly the keyframes
    ``kf`` (sorted keyframe indices, passed on each call): GTSAM returns them in key order.
    """

    def __init__(self, meas: WheelSlipMeasurements) -> None:
        self.meas = meas
        self._keys = (
            [pose_key(int(i)) for i in meas.i0],
            [pose_key(int(i)) for i in meas.i1],
            [slip_key(int(i)) for i in meas.i0],
        )
        self._unit = gtsam.noiseModel.Unit.Create(6)

    def __len__(self) -> int:
        return len(self.meas)

    def subset(self, mask: np.ndarray) -> WheelSlipBlock:
        """The block of the intervals where ``mask`` is True."""
        return WheelSlipBlock(self.meas.subset(mask))

    def _state(
        self, values: gtsam.Values, kf: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        poses, z = extract_state(values)
        if poses.shape[0] != kf.size or z.shape[0] != kf.size:
            raise KeyError(
                f"wheel-slip block: Values hold {poses.shape[0]} poses and {z.shape[0]} "
                f"slip/bias vectors for {kf.size} keyframes"
            )
        i0 = np.searchsorted(kf, self.meas.i0)
        i1 = np.searchsorted(kf, self.meas.i1)
        return poses[i0], poses[i1], z[i0]

    def residuals(self, values: gtsam.Values, kf: np.ndarray) -> np.ndarray:
        """(K, 6) whitened residuals at ``values``."""
        T0, T1, z0 = self._state(values, kf)
        return wheel_slip_residuals(T0, T1, z0, self.meas)[0]

    def error(self, values: gtsam.Values, kf: np.ndarray) -> float:
        """0.5 * sum of squared whitened residuals (GTSAM's factor-graph error)."""
        if len(self) == 0:
            return 0.0
        return 0.5 * float(np.sum(self.residuals(values, kf) ** 2))

    def evaluate(
        self, values: gtsam.Values, kf: np.ndarray, jacobians: bool = True
    ) -> tuple[float, tuple[np.ndarray, ...] | None]:
        """Error at ``values`` and, with ``jacobians``, the whitened (r, H0, H1, Hz) to hand
        to :meth:`push_linear` (so that a Gauss-Newton step that accepts a candidate reuses
        the evaluation made to judge it)."""
        if len(self) == 0:
            return 0.0, None
        T0, T1, z0 = self._state(values, kf)
        out = wheel_slip_residuals(T0, T1, z0, self.meas, jacobians=jacobians)
        return 0.5 * float(np.sum(out[0] ** 2)), (out if jacobians else None)

    def push_linear(self, gfg: gtsam.GaussianFactorGraph, lin: tuple[np.ndarray, ...]) -> None:
        """Append one JacobianFactor per interval (whitened A, b = -r) to ``gfg``."""
        r, H0, H1, Hz = lin
        b = -r
        k0, k1, ks = self._keys
        jf = gtsam.JacobianFactor
        unit = self._unit
        push = gfg.push_back
        for i in range(r.shape[0]):
            push(jf(k0[i], H0[i], k1[i], H1[i], ks[i], Hz[i], b[i], unit))

    def linearize_into(
        self, gfg: gtsam.GaussianFactorGraph, values: gtsam.Values, kf: np.ndarray
    ) -> None:
        """Append one JacobianFactor per interval (whitened A, b = -r) to ``gfg``."""
        if len(self) == 0:
            return
        _, lin = self.evaluate(values, kf)
        assert lin is not None
        self.push_linear(gfg, lin)


def extract_poses(values: gtsam.Values) -> np.ndarray:
    """Poses (P, 4, 4) T_world_body from Values, in key (= keyframe) order."""
    flat = gtsam.utilities.extractPose3(values)
    n = flat.shape[0]
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = flat[:, :9].reshape(n, 3, 3)
    poses[:, :3, 3] = flat[:, 9:]
    return poses


def extract_state(values: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
    """Poses (P, 4, 4) T_world_body and Z (P, 6) from Values, in key (= keyframe) order."""
    poses = extract_poses(values)
    n = poses.shape[0]
    z = gtsam.utilities.extractVectors(values, "s").reshape(n, Z_DIM) if n else np.zeros((0, Z_DIM))
    return poses, z


def wheel_slip_custom_factor(meas: WheelSlipMeasurements, j: int) -> gtsam.CustomFactor:
    """Interval ``j`` of ``meas`` as a ``gtsam.CustomFactor`` on (X_i0, X_i1, Z_i0).

    Same model as :class:`WheelSlipBlock`'s wheel-slip rows (its count rows are linear).
    Only for small graphs and checks: inside GTSAM's C++ optimisers a Python factor costs
    O(N^2) over a run.
    """
    one = meas.subset(np.array([j]))
    model = gtsam.noiseModel.Diagonal.Sigmas(one.sigma[0])

    def error(this: gtsam.CustomFactor, v: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        keys = this.keys()
        T0 = v.atPose3(keys[0]).matrix()[None]
        T1 = v.atPose3(keys[1]).matrix()[None]
        z = v.atVector(keys[2])[None]
        if H is None:
            return wheel_slip_residuals(T0, T1, z, one, whiten=False)[0][0]
        r, H0, H1, Hz = wheel_slip_residuals(T0, T1, z, one, jacobians=True, whiten=False)
        H[0] = H0[0]
        H[1] = H1[0]
        H[2] = Hz[0]
        return r[0]

    keys = [pose_key(int(one.i0[0])), pose_key(int(one.i1[0])), slip_key(int(one.i0[0]))]
    return gtsam.CustomFactor(model, keys, error)


@lru_cache(maxsize=16)
def robust_threshold(dim: int, quantile: float) -> float:
    """Threshold of the robust kernels: the ``quantile`` of the Mahalanobis distance of a
    ``dim``-dimensional Gaussian."""
    from scipy.stats import chi2

    return float(np.sqrt(chi2.ppf(quantile, dim)))


def robust_model(
    base: gtsam.noiseModel.Base, dim: int, kernel: str, quantile: float
) -> gtsam.noiseModel.Base:
    """Wrap ``base`` in a Huber or Cauchy kernel whose threshold is the ``quantile`` of the
    Mahalanobis distance of a ``dim``-dimensional Gaussian (GTSAM reweights on the norm of the
    whole whitened residual, so the threshold must grow with the dimension)."""
    if kernel == "none":
        return base
    k = robust_threshold(dim, quantile)
    est = gtsam.noiseModel.mEstimator
    m = est.Huber.Create(k) if kernel == "huber" else est.Cauchy.Create(k)
    return gtsam.noiseModel.Robust.Create(m, base)


def vo_measurement_in_body(
    T_rel_cam: np.ndarray, cov_cam: np.ndarray, T_body_cam: np.ndarray
) -> tuple[gtsam.Pose3, np.ndarray]:
    """The camera motion T_cam0_cam1 as the body motion T_body0_body1 = T_bc T_rel T_bc^-1,
    with its covariance moved by the adjoint: Sigma_body = Ad(T_bc) Sigma_cam Ad(T_bc)^T
    (both in GTSAM's [rot, trans] tangent)."""
    Tbc = gtsam.Pose3(T_body_cam)
    Tb = Tbc.compose(gtsam.Pose3(T_rel_cam)).compose(Tbc.inverse())
    Ad = Tbc.AdjointMap()
    return Tb, Ad @ cov_cam @ Ad.T


def vo_between_factor(
    k0: int,
    k1: int,
    T_rel_cam: np.ndarray,
    cov_cam: np.ndarray,
    T_body_cam: np.ndarray,
    kernel: str = "huber",
    quantile: float = 0.95,
) -> gtsam.BetweenFactorPose3:
    """VO step between keyframes k0 and k1 as a robust ``BetweenFactorPose3`` on the body."""
    Tb, cov_b = vo_measurement_in_body(T_rel_cam, cov_cam, T_body_cam)
    return vo_body_factor(k0, k1, Tb, cov_b, kernel, quantile)


def vo_body_factor(
    k0: int,
    k1: int,
    T_body: gtsam.Pose3,
    cov_body: np.ndarray,
    kernel: str = "huber",
    quantile: float = 0.95,
) -> gtsam.BetweenFactorPose3:
    """The robust ``BetweenFactorPose3`` of a VO step already in the body frame
    (:func:`vo_measurement_in_body`)."""
    cov_b = 0.5 * (cov_body + cov_body.T)
    model = robust_model(gtsam.noiseModel.Gaussian.Covariance(cov_b), 6, kernel, quantile)
    return gtsam.BetweenFactorPose3(pose_key(k0), pose_key(k1), T_body, model)


def attitude_factor(k: int, up_in_body: np.ndarray, sigma_rad: float) -> gtsam.AttitudeFactorPose3:
    """Absolute roll and pitch (yaw free): the world's up axis seen in the body frame.

    ``up_in_body`` = R_world_body^T e_z as measured (IMU orientation or gravity direction);
    the factor constrains R_world_body * up_in_body = e_z with a 2-D noise ``sigma_rad``.
    """
    return gtsam.AttitudeFactorPose3(
        pose_key(k),
        gtsam.Unit3(np.array([0.0, 0.0, 1.0])),
        gtsam.noiseModel.Isotropic.Sigma(2, float(sigma_rad)),
        gtsam.Unit3(np.asarray(up_in_body, np.float64)),
    )


def gnss_factor(
    k: int,
    position_enu_m: np.ndarray,
    cov_3x3: np.ndarray,
    lever_arm_m: np.ndarray,
    kernel: str = "huber",
    quantile: float = 0.95,
) -> gtsam.NonlinearFactor:
    """GNSS antenna position p + R * lever_arm = measured ENU position, robust."""
    cov = 0.5 * (np.asarray(cov_3x3) + np.asarray(cov_3x3).T)
    model = robust_model(gtsam.noiseModel.Gaussian.Covariance(cov), 3, kernel, quantile)
    arm = np.asarray(lever_arm_m, np.float64)
    if np.allclose(arm, 0.0):
        return gtsam.GPSFactor(pose_key(k), np.asarray(position_enu_m, np.float64), model)
    return gtsam.GPSFactorArm(pose_key(k), np.asarray(position_enu_m, np.float64), arm, model)


def slip_random_walk_factor(
    k0: int, k1: int, slip_sigma: float, bias_sigma: float, kernel: str = "none"
) -> list[gtsam.BetweenFactorVector]:
    """Z_k1 - Z_k0 ~ N(0, diag(slip_sigma, bias_sigma x 3, 1 m, 1 m)^2): the random walks of
    the slip and of the gyro bias between consecutive keyframes. The travel components (counted
    and step travel) are left nearly free (1 m; the count factors determine them), which keeps
    the last keyframe's step travel, which no interval uses, determined.

    With ``kernel`` ``"huber"`` or ``"cauchy"`` the slip's step gets a robust kernel (one
    factor on the slip component alone, threshold 1.345 sigma for Huber, 2.385 for Cauchy:
    95 % efficiency), so that slip pools strongly within a terrain yet can jump at a terrain
    boundary; the bias keeps its Gaussian walk in a second factor. Each factor leaves the other
    components free (sigma 1e6).
    """
    loose = 1.0
    if kernel == "none":
        sig = np.array([slip_sigma, bias_sigma, bias_sigma, bias_sigma, loose, loose])
        return [
            gtsam.BetweenFactorVector(
                slip_key(k0), slip_key(k1), np.zeros(Z_DIM), gtsam.noiseModel.Diagonal.Sigmas(sig)
            )
        ]
    free = 1e6
    est = gtsam.noiseModel.mEstimator
    m = est.Huber.Create(1.345) if kernel == "huber" else est.Cauchy.Create(2.385)
    slip_model = gtsam.noiseModel.Robust.Create(
        m,
        gtsam.noiseModel.Diagonal.Sigmas(np.array([slip_sigma, free, free, free, free, free])),
    )
    bias_model = gtsam.noiseModel.Diagonal.Sigmas(
        np.array([free, bias_sigma, bias_sigma, bias_sigma, loose, loose], np.float64)
    )
    z = np.zeros(Z_DIM)
    return [
        gtsam.BetweenFactorVector(slip_key(k0), slip_key(k1), z, slip_model),
        gtsam.BetweenFactorVector(slip_key(k0), slip_key(k1), z, bias_model),
    ]
