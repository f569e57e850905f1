"""Two-view stereo bundle adjustment with the relative motion's 6x6 covariance.

The refinement behind :mod:`furrow.estimation.vo`. The first (key)frame is fixed at the
origin; the unknowns are the pose ``T_ref_cur`` of the current left camera in the reference
left camera's frame and every point ``X`` (reference frame, m). Each point is observed as a
rectified stereo measurement ``(u_left, u_right, v)`` in px in the reference frame and as
``(u_left, u_right, v)`` or, without a right match, ``(u_left, v)`` in the current frame. The
points are eliminated with the Schur complement (one 3x3 block per point), so the cost is
linear in the number of points and the pose covariance accounts for the uncertainty of the
triangulated points.

Tangent convention (GTSAM ``Pose3``): ``xi = [omega, nu]`` (rotation rad, then translation m),
perturbed on the right, ``T = T_hat * Exp(xi)``; a ``gtsam.BetweenFactorPose3`` with this
covariance as its noise model uses exactly this convention.

Covariance model: ``cov = S^-1`` where ``S`` is the Schur-reduced Gauss-Newton information
of the pose at the solution, with every observation weighted by its Huber weight over its
group's pixel variance. The two groups are the reference frame's and the current frame's
observations (fresh detections versus tracked points); each group's variance is estimated
from the same frame's residuals and redundancy (variance component estimation: sum of
weighted squared residuals over ``count - sum of leverages``, floored at
``sigma_floor_px^2``), so the pixel noise is measured, not assumed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

REL_TOL = 1e-4

__all__ = [
    "StereoIntrinsics",
    "TwoViewResult",
    "adjoint_pose3",
    "refine_two_view",
    "se3_exp",
    "se3_inverse",
    "se3_log",
    "so3_exp",
    "so3_log",
    "stereo_project",
    "triangulate",
]


@dataclass(frozen=True)
class StereoIntrinsics:
    """Rectified stereo intrinsics: focal lengths and principal point (px), baseline (m)."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


def _inv3(A: np.ndarray) -> np.ndarray:
    """Inverses of a stack of 3x3 matrices (N, 3, 3) by the adjugate (much faster than
    ``np.linalg.inv`` for small blocks)."""
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    d, e, f = A[:, 1, 0], A[:, 1, 1], A[:, 1, 2]
    g, h, i = A[:, 2, 0], A[:, 2, 1], A[:, 2, 2]
    co = np.empty_like(A)
    co[:, 0, 0] = e * i - f * h
    co[:, 0, 1] = c * h - b * i
    co[:, 0, 2] = b * f - c * e
    co[:, 1, 0] = f * g - d * i
    co[:, 1, 1] = a * i - c * g
    co[:, 1, 2] = c * d - a * f
    co[:, 2, 0] = d * h - e * g
    co[:, 2, 1] = b * g - a * h
    co[:, 2, 2] = a * e - b * d
    det = a * co[:, 0, 0] + b * co[:, 1, 0] + c * co[:, 2, 0]
    return co / det[:, None, None]


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector ``w`` (rad), Rodrigues' formula."""
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    W = _skew(w)
    if th < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + math.sin(th) / th * W + (1.0 - math.cos(th)) / th**2 * W @ W


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a rotation matrix (inverse of :func:`so3_exp`)."""
    c = min(1.0, max(-1.0, (np.trace(R) - 1.0) / 2.0))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * v
    if math.pi - th < 1e-4:  # near pi: take the axis from the symmetric part
        B = (R + np.eye(3)) / 2.0
        axis = B[np.argmax(np.diag(B))]
        axis = axis / np.linalg.norm(axis)
        if axis @ v < 0:
            axis = -axis
        return th * axis
    return th / (2.0 * math.sin(th)) * v


def _left_jacobian_so3(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    W = _skew(w)
    if th < 1e-8:
        return np.eye(3) + 0.5 * W
    return np.eye(3) + (1.0 - math.cos(th)) / th**2 * W + (th - math.sin(th)) / th**3 * W @ W


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """4x4 pose of a tangent vector ``xi = [omega, nu]`` (GTSAM ``Pose3.Expmap``)."""
    xi = np.asarray(xi, dtype=float)
    T = np.eye(4)
    T[:3, :3] = so3_exp(xi[:3])
    T[:3, 3] = _left_jacobian_so3(xi[:3]) @ xi[3:]
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """Tangent vector ``[omega, nu]`` of a 4x4 pose (GTSAM ``Pose3.Logmap``)."""
    w = so3_log(T[:3, :3])
    return np.concatenate([w, np.linalg.solve(_left_jacobian_so3(w), T[:3, 3])])


def se3_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform."""
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def adjoint_pose3(T: np.ndarray) -> np.ndarray:
    """6x6 adjoint of ``T`` in GTSAM's ``[rot, trans]`` order: ``T Exp(xi) T^-1 = Exp(Ad xi)``."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = _skew(t) @ R
    return A


def stereo_project(P: np.ndarray, K: StereoIntrinsics) -> np.ndarray:
    """(N, 3) points in a rectified left camera frame (m) -> (N, 3) ``u_left, u_right, v`` px."""
    inv_z = 1.0 / P[:, 2]
    u = K.fx * P[:, 0] * inv_z + K.cx
    return np.column_stack([u, u - K.fx * K.baseline_m * inv_z, K.fy * P[:, 1] * inv_z + K.cy])


def triangulate(u_left: np.ndarray, u_right: np.ndarray, v: np.ndarray, K: StereoIntrinsics):
    """(N, 3) points in the rectified left camera frame (m) from stereo pixels (px)."""
    z = K.fx * K.baseline_m / (u_left - u_right)
    return np.column_stack([(u_left - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z])


def _meas(P: np.ndarray, K: StereoIntrinsics) -> np.ndarray:
    """(N, 3) points -> (N, 3) ``u_left, disparity, v`` px (the refinement's residual space)."""
    iz = 1.0 / P[:, 2]
    out = np.empty((P.shape[0], 3))
    out[:, 0] = K.fx * P[:, 0] * iz + K.cx
    out[:, 1] = K.fx * K.baseline_m * iz
    out[:, 2] = K.fy * P[:, 1] * iz + K.cy
    return out


def _meas_jacobian_entries(P: np.ndarray, K: StereoIntrinsics):
    """The five non-zeros (each (N,)) of d(u_left, disparity, v) / d(x, y, z) at points
    ``P`` (N, 3): ``a`` = du/dx, ``b`` = du/dz, ``c`` = d disparity/dz, ``d`` = dv/dy,
    ``e`` = dv/dz."""
    iz = 1.0 / P[:, 2]
    iz2 = iz * iz
    a, d = K.fx * iz, K.fy * iz
    b, c, e = -K.fx * P[:, 0] * iz2, -K.fx * K.baseline_m * iz2, -K.fy * P[:, 1] * iz2
    return a, b, c, d, e


def _meas_jacobian(P: np.ndarray, K: StereoIntrinsics) -> np.ndarray:
    """(N, 3, 3) d(u_left, disparity, v) / d(x, y, z)."""
    a, b, c, d, e = _meas_jacobian_entries(P, K)
    J = np.zeros((P.shape[0], 3, 3))
    J[:, 0, 0], J[:, 0, 2], J[:, 1, 2], J[:, 2, 1], J[:, 2, 2] = a, b, c, d, e
    return J


def _hess_grad(Z: np.ndarray, w: np.ndarray, r: np.ndarray, K: StereoIntrinsics):
    """``J^T W J`` (N, 3, 3) and ``J^T W r`` (N, 3) of the ``(u_left, disparity, v)``
    observations of points ``Z`` (N, 3) with per-row weights ``w`` and residuals ``r``
    (N, 3), ``J`` = :func:`_meas_jacobian` (five non-zeros), and the disparity row's
    ``d/dz`` (N,), ``c`` of :func:`_meas_jacobian_entries`."""
    a, b, c, d, e = _meas_jacobian_entries(Z, K)
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    H = np.empty((Z.shape[0], 3, 3))
    H[:, 0, 0] = w0 * a * a
    H[:, 0, 1] = H[:, 1, 0] = 0.0
    H[:, 0, 2] = H[:, 2, 0] = w0 * a * b
    H[:, 1, 1] = w2 * d * d
    H[:, 1, 2] = H[:, 2, 1] = w2 * d * e
    H[:, 2, 2] = w0 * b * b + w1 * c * c + w2 * e * e
    wr = w * r
    g = np.column_stack([a * wr[:, 0], d * wr[:, 2], b * wr[:, 0] + c * wr[:, 1] + e * wr[:, 2]])
    return H, g, c


def _meas_leverage(Z: np.ndarray, C: np.ndarray, K: StereoIntrinsics) -> np.ndarray:
    """``diag(J C J^T)`` (N, 3) for the ``(u_left, disparity, v)`` Jacobian ``J`` at points
    ``Z`` (N, 3) and their covariances ``C`` (N, 3, 3)."""
    a, b, c, d, e = _meas_jacobian_entries(Z, K)
    c22 = C[:, 2, 2]
    return np.column_stack(
        [
            a * a * C[:, 0, 0] + 2.0 * a * b * C[:, 0, 2] + b * b * c22,
            c * c * c22,
            d * d * C[:, 1, 1] + 2.0 * d * e * C[:, 1, 2] + e * e * c22,
        ]
    )


@dataclass(frozen=True)
class TwoViewResult:
    """Outcome of :func:`refine_two_view`.

    ``T_ref_cur`` (4x4) maps points of the current left camera into the reference one;
    ``cov_6x6`` is its covariance in GTSAM ``Pose3`` tangent order ``[rot, trans]`` (right
    perturbation); ``inliers`` flags the points kept; ``points_ref`` their refined positions;
    ``rms_px`` the RMS of the inlier residuals (u, disparity, v); ``mean_reproj_px`` the mean
    left-image reprojection error; ``sigmas_px`` the estimated noise of the six observation
    groups ``(ref u, ref disparity, ref v, cur u, cur disparity, cur v)``; ``sigma_px`` the
    RMS of the current frame's u and v noise; ``disparity_offset_px`` the disparity offset
    used (estimated when asked: then ``disparity_offset_sigma_px`` is its standard deviation
    and ``offset_gain`` (6,) the pose's change per px of offset at the solution,
    ``d xi / d delta`` with the points re-solved: the pose for another offset ``delta'`` is
    ``T_ref_cur Exp(offset_gain (delta' - delta))`` to first order).
    """

    T_ref_cur: np.ndarray
    cov_6x6: np.ndarray
    inliers: np.ndarray
    points_ref: np.ndarray
    rms_px: float
    mean_reproj_px: float
    sigma_px: float
    iterations: int
    converged: bool
    sigmas_px: tuple[float, ...] = (float("nan"),) * 6
    disparity_offset_px: float = 0.0
    disparity_offset_sigma_px: float = float("nan")
    offset_gain: np.ndarray | None = None


class _Problem:
    """Residuals, weights and normal equations of the two-view problem.

    The "pose" block is ``xi`` (6) or, with ``estimate_offset``, ``[xi, delta]`` (7): delta
    is a disparity offset added to every measured disparity (true = measured + delta), with
    a Gaussian prior ``(delta0, 1 / prior_iv)``. The current offset is ``self.delta``.
    """

    def __init__(
        self, m_ref, m_cur, valid_cur, K, huber_px, delta=0.0, estimate_offset=False, prior_iv=0.0
    ):
        self.m_ref, self.m_cur, self.K, self.huber_px = m_ref, m_cur, K, huber_px
        self.valid_cur = valid_cur
        self.m_cur0 = np.nan_to_num(m_cur)
        self.delta = self.delta0 = float(delta)
        self.est = bool(estimate_offset)
        self.prior_iv = float(prior_iv)
        self.dim = 7 if self.est else 6

    def residuals(self, T, X, delta=None):
        d = self.delta if delta is None else delta
        off = np.array([0.0, d, 0.0])
        P = (X - T[:3, 3]) @ T[:3, :3]  # R^T (X - t)
        r_ref = _meas(X, self.K) - (self.m_ref + off)
        r_cur = np.where(self.valid_cur, _meas(P, self.K) - (self.m_cur0 + off), 0.0)
        return P, r_ref, r_cur

    def huber(self, r, mask):
        n = np.sqrt(np.where(mask, r * r, 0.0).sum(axis=1))
        return np.where(n <= self.huber_px, 1.0, self.huber_px / np.maximum(n, 1e-12))

    def masks(self, active):
        return np.broadcast_to(active[:, None], self.valid_cur.shape), self.valid_cur & active[
            :, None
        ]

    def weights(self, r_ref, r_cur, active, iv):
        """Per-row weights (N, 3): Huber weight of the observation times its group's 1/var."""
        a_ref, a_cur = self.masks(active)
        w_ref = self.huber(r_ref, a_ref)[:, None] * a_ref * np.asarray(iv[:3])
        w_cur = self.huber(r_cur, a_cur)[:, None] * a_cur * np.asarray(iv[3:])
        return w_ref, w_cur

    def cost(self, T, X, active, iv, delta=None):
        d = self.delta if delta is None else delta
        _, r_ref, r_cur = self.residuals(T, X, d)
        a_ref, a_cur = self.masks(active)
        out = 0.5 * self.prior_iv * (d - self.delta0) ** 2 if self.est else 0.0
        for r, mask, ivr in (
            (r_ref, a_ref, np.asarray(iv[:3])),
            (r_cur, a_cur, np.asarray(iv[3:])),
        ):
            rr = np.where(mask, r * r, 0.0)
            n2 = rr.sum(axis=1)
            n = np.sqrt(n2)
            rho_over_n2 = np.where(
                n <= self.huber_px,
                0.5,
                self.huber_px * (n - 0.5 * self.huber_px) / np.maximum(n2, 1e-24),
            )
            out += float(rho_over_n2 @ (rr @ ivr))
        return out

    def jacobians(self, T, X, P, active):
        """J_ref_X, J_cur_X (N,3,3), J_cur_p (N,3,dim) and J_ref_p (N,3,dim) or None: the
        full Jacobians, which the solve no longer forms (:meth:`normal_equations` and the
        leverages work from 3x3 blocks); tests/test_vo.py checks them against numerical
        derivatives and the block formulas against their products."""
        a_ref, a_cur = self.masks(active)
        J_ref_X = _meas_jacobian(X, self.K)
        Jp = _meas_jacobian(P, self.K) * a_cur[:, :, None]
        J_cur_X = Jp @ T[:3, :3].T
        J_cur_xi = np.concatenate([Jp @ _skew(P), -Jp], axis=2)  # (N,3,6)
        if not self.est:
            return J_ref_X, J_cur_X, J_cur_xi, None
        n = X.shape[0]
        d_cur = np.zeros((n, 3, 1))
        d_cur[:, 1, 0] = -a_cur[:, 1].astype(float)
        J_ref_p = np.zeros((n, 3, 7))
        J_ref_p[:, 1, 6] = -a_ref[:, 1].astype(float)
        return J_ref_X, J_cur_X, np.concatenate([J_cur_xi, d_cur], axis=2), J_ref_p

    def normal_equations(self, T, X, active, iv):
        """H_pp (dim,dim), H_pX (N,dim,3), H_XX (N,3,3), g_p (dim,), g_X (N,3); inactive
        points get zero rows and identity H_XX blocks.

        Built from the 3x3 blocks ``J^T W J`` of each observation (:func:`_hess_grad`): the
        current frame's point and pose Jacobians are that block's ``J`` times ``R^T`` and
        ``[skew(P), -I]`` (the disparity offset's column a constant on the disparity row),
        so no (N, 3, dim) Jacobian is formed (the same sums as the products of the full
        Jacobians, to rounding; 1.3x faster on KITTI's 500 points)."""
        P, r_ref, r_cur = self.residuals(T, X)
        w_ref, w_cur = self.weights(r_ref, r_cur, active, iv)
        H_ref, g_ref, c_ref = _hess_grad(X, w_ref, r_ref, self.K)
        H_cur, g_cur, c_cur = _hess_grad(P, w_cur, r_cur, self.K)
        R = T[:3, :3]
        Q = H_cur @ R.T  # J_P^T W J_X of the current frame
        H_XX = H_ref + R @ Q
        H_XX[~active] = np.eye(3)
        g_X = g_ref + g_cur @ R.T
        S = _skew(P)
        M = S @ H_cur
        H_pX = np.empty((X.shape[0], self.dim, 3))
        H_pX[:, :3] = -(S @ Q)
        H_pX[:, 3:6] = -Q
        H_pp = np.empty((self.dim, self.dim))
        cross = M.sum(axis=0)
        H_pp[:3, :3] = -(M @ S).sum(axis=0)
        H_pp[:3, 3:6] = cross
        H_pp[3:6, :3] = cross.T
        H_pp[3:6, 3:6] = H_cur.sum(axis=0)
        g_p = np.empty(self.dim)
        i, j = [1, 2, 0], [2, 0, 1]  # -sum P x g (np.cross is slow on small stacks)
        g_p[:3] = (P[:, j] * g_cur[:, i]).sum(axis=0) - (P[:, i] * g_cur[:, j]).sum(axis=0)
        g_p[3:6] = -g_cur.sum(axis=0)
        if self.est:  # every measured disparity depends on the offset (d/d delta = -1)
            wc, wr = w_cur[:, 1], w_ref[:, 1]
            k = wc * c_cur  # the disparity row of J_P (0, 0, c) against [skew(P), -I]
            H_pX[:, 6, :] = -k[:, None] * R[:, 2][None, :]
            H_pX[:, 6, 2] -= wr * c_ref
            row = np.array([(k * P[:, 1]).sum(), -(k * P[:, 0]).sum(), 0.0, 0.0, 0.0, k.sum()])
            H_pp[6, :6] = row
            H_pp[:6, 6] = row
            H_pp[6, 6] = wc.sum() + wr.sum() + self.prior_iv
            g_p[6] = -(wc * r_cur[:, 1]).sum() - (wr * r_ref[:, 1]).sum()
            g_p[6] += self.prior_iv * (self.delta - self.delta0)
        return H_pp, H_pX, H_XX, g_p, g_X

    def information(self, T, X, active, iv):
        """The undamped Schur-reduced information of the pose block (dim, dim)."""
        H_pp, H_pX, H_XX, _, _ = self.normal_equations(T, X, active, iv)
        S = _schur(H_pp, H_pX, _inv3(H_XX))
        return 0.5 * (S + S.T)

    def variance_components(self, T, X, active, iv):
        """Per group ``(ref u, ref d, ref v, cur u, cur d, cur v)``: Huber-weighted squared
        residuals (px^2) and redundancy (count minus the sum of leverages ``w J Sigma J^T``,
        Foerstner)."""
        P, r_ref, r_cur = self.residuals(T, X)
        a_ref, a_cur = self.masks(active)
        h_ref = self.huber(r_ref, a_ref)[:, None] * a_ref
        h_cur = self.huber(r_cur, a_cur)[:, None] * a_cur
        w_ref, w_cur = self.weights(r_ref, r_cur, active, iv)
        H_pp, H_pX, H_XX, _, _ = self.normal_equations(T, X, active, iv)
        Hi = _inv3(H_XX)
        S_inv = np.linalg.inv(_schur(H_pp, H_pX, Hi))
        B = H_pX @ Hi  # (N,dim,3)
        S_pX = -S_inv @ B  # joint covariance blocks of (pose, point)
        S_XX = Hi - B.transpose(0, 2, 1) @ S_pX  # Hi + B^T S_inv B
        # leverages w_k J_k Sigma J_k^T of each observation row k, through the covariance
        # of the point in each camera: X (reference) and P = R^T (X - t) (current frame),
        # dP = L dxi + R^T dX with L = [skew(P), -I]; J = J_meas(point) d(point) plus, on
        # the disparity row, -d delta when the offset is estimated
        R = T[:3, :3]
        n = X.shape[0]
        L = np.concatenate([_skew(P), np.broadcast_to(-np.eye(3), (n, 3, 3))], axis=2)
        LpX = L @ S_pX[:, :6, :] @ R  # Cov(L dxi, R^T dX)
        C_cur = L @ S_inv[:6, :6] @ L.transpose(0, 2, 1) + LpX + LpX.transpose(0, 2, 1)
        C_cur += R.T @ S_XX @ R
        lev_ref = _meas_leverage(X, S_XX, self.K)
        lev_cur = _meas_leverage(P, C_cur, self.K)
        if self.est:
            dd = S_inv[6, 6]
            c_ref = _meas_jacobian_entries(X, self.K)[2]  # d disparity / d z
            c_cur = _meas_jacobian_entries(P, self.K)[2]
            x_d = S_pX[:, 6, :]  # Cov(dX, d delta)
            p_d = L @ S_inv[:6, 6] + x_d @ R  # Cov(dP, d delta)
            lev_ref[:, 1] += dd - 2.0 * c_ref * x_d[:, 2]
            lev_cur[:, 1] += dd - 2.0 * c_cur * p_d[:, 2]
        lev_ref *= w_ref
        lev_cur *= w_cur
        out = []
        for h, r, lev, mask in ((h_ref, r_ref, lev_ref, a_ref), (h_cur, r_cur, lev_cur, a_cur)):
            c = h * r * r
            for k in range(3):
                out.append((float(c[:, k].sum()), float(mask[:, k].sum() - lev[:, k].sum())))
        return out


def refine_two_view(
    z_ref: np.ndarray,
    z_cur: np.ndarray,
    X0: np.ndarray,
    T0: np.ndarray,
    K: StereoIntrinsics,
    *,
    huber_px: float = 1.0,
    outlier_px: float = 2.0,
    max_iterations: int = 8,
    sigma_floor_px: float = 0.05,
    disparity_sigma_floor_px: float = 0.05,
    disparity_inflation: float = 1.0,
    sigmas_px: tuple[float, ...] | None = None,
    sigmas_init_px: tuple[float, ...] | None = None,
    gate_sigma: float = 0.0,
    disparity_offset_px: float = 0.0,
    estimate_disparity_offset: bool = False,
    disparity_offset_prior_sigma_px: float = 1.0,
) -> TwoViewResult:
    """Refine ``T_ref_cur`` and the points on the stereo reprojection error of both frames.

    Residuals are taken in ``(u_left, disparity, v)``: a tracking error moves a point's left
    and right positions together, so the image position and the disparity are the
    independent measurements. The observations form six variance groups (u, disparity and v,
    in the reference and in the current frame); unless ``sigmas_px`` fixes them,
    each group's variance is estimated from its Huber-weighted residuals and its redundancy
    (variance component estimation), the problem is re-weighted and the pose covariance is
    the inverse Schur-reduced information of the weighted problem.

    Args:
        z_ref: (N, 3) ``u_left, u_right, v`` px in the reference frame (all finite).
        z_cur: (N, 3) the same in the current frame; ``u_right`` NaN where there is no right match.
        X0: (N, 3) initial points in the reference left camera frame (m).
        T0: 4x4 initial ``T_ref_cur`` (e.g. from PnP).
        K: rectified intrinsics.
        huber_px: Huber threshold on the per-observation residual norm.
        outlier_px: after convergence, points with an observation residual norm above this are
            dropped and the problem is solved again.
        max_iterations: Levenberg-Marquardt iterations per solve.
        sigma_floor_px: lower bound of the image-position groups' noise.
        disparity_sigma_floor_px: lower bound of the disparity groups' noise.
        disparity_inflation: factor on the disparity noise estimated from the residuals. A
            point's stereo-matching error largely repeats in both frames (same texture, same
            matcher bias: correlation rho), which the residuals cannot see: they show about
            ``sqrt(1 - rho)`` of it, so the factor is ``1 / sqrt(1 - rho)``.
        sigmas_px: fixed noise (px) of the six groups ``(ref u, ref d, ref v, cur u, cur d,
            cur v)`` (skips the estimation).
        gate_sigma: when positive, after the noise estimation points with an observation
            whose noise-normalised residual norm exceeds this are dropped and the problem is
            solved again (4.0 is the 99.9 % chi-square bound of a 3-dof observation): features
            that slide (occlusion T-junctions, edges) stay under a loose pixel threshold but
            not under the measured noise.
        sigmas_init_px: starting values of the estimated noise (e.g. the previous frame's
            ``sigmas_px``); with them one estimation round is done and the covariance is
            taken at the solution of the warm-started weights (re-solving with the updated
            weights changed the KITTI drift by under 0.01 % and the simulated NEES by 1 %).
        disparity_offset_px: offset added to every measured disparity of both frames (true
            disparity = measured + offset: a stereo calibration error that makes far points
            look farther). With ``estimate_disparity_offset`` it is the prior mean of an
            offset estimated jointly with the pose (7th unknown, prior standard deviation
            ``disparity_offset_prior_sigma_px``; observable because a wrong offset distorts
            near and far points differently under the motion); the pose covariance is then
            marginal over the offset.

    Returns:
        TwoViewResult (the covariance is NaN when fewer than 6 points remain).
    """
    z_ref = np.asarray(z_ref, float)
    z_cur = np.asarray(z_cur, float)
    m_ref = np.column_stack([z_ref[:, 0], z_ref[:, 0] - z_ref[:, 1], z_ref[:, 2]])
    m_cur = np.column_stack([z_cur[:, 0], z_cur[:, 0] - z_cur[:, 1], z_cur[:, 2]])
    X = np.asarray(X0, float).copy()
    T = np.asarray(T0, float).copy()
    n = X.shape[0]
    valid_cur = np.ones((n, 3), bool)
    valid_cur[:, 1] = np.isfinite(m_cur[:, 1])
    pb = _Problem(
        m_ref,
        m_cur,
        valid_cur,
        K,
        huber_px,
        delta=disparity_offset_px,
        estimate_offset=estimate_disparity_offset,
        prior_iv=1.0 / max(disparity_offset_prior_sigma_px, 1e-6) ** 2,
    )
    active = np.ones(n, bool)
    total_iter = 0
    converged = False
    start = sigmas_px if sigmas_px is not None else sigmas_init_px
    iv = (1.0,) * 6 if start is None else tuple(1.0 / s**2 for s in start)
    nan = float("nan")
    for _round in range(3):
        T, X, it, converged = _lm(pb, T, X, active, max_iterations, iv)
        total_iter += it
        P, r_ref, r_cur = pb.residuals(T, X)
        err = np.maximum(np.linalg.norm(r_ref, axis=1), np.linalg.norm(r_cur, axis=1))
        bad = active & ((err > outlier_px) | ~np.isfinite(err) | (P[:, 2] <= 0) | (X[:, 2] <= 0))
        if not bad.any():
            break
        active &= ~bad
        if active.sum() < 6:
            break
    if active.sum() < 6:
        return TwoViewResult(T, np.full((6, 6), nan), active, X, nan, nan, nan, total_iter, False)
    floors = (sigma_floor_px, disparity_sigma_floor_px, sigma_floor_px) * 2
    gain = (1.0, disparity_inflation**2, 1.0) * 2

    def variances(T, X, active, iv):
        comps = pb.variance_components(T, X, active, iv)
        return tuple(
            1.0 / max(g * c / r if r > 0.5 else fl**2, fl**2)
            for (c, r), fl, g in zip(comps, floors, gain, strict=True)
        )

    if sigmas_px is None:  # variance components, then the re-weighted solution
        # the leverages depend on the weights: two rounds from unit weights, one from a start
        for _vce in range(1 if sigmas_init_px is not None else 2):
            iv = variances(T, X, active, iv)
            if sigmas_init_px is None:  # warm-started weights barely move the solution
                T, X, it, converged = _lm(pb, T, X, active, max(3, max_iterations // 2), iv)
                total_iter += it
    if gate_sigma > 0:  # drop observations far outside the measured noise, then re-solve
        for _gate in range(2):
            _, r_ref, r_cur = pb.residuals(T, X)
            a_ref, a_cur = pb.masks(active)
            n_ref = np.sqrt((np.where(a_ref, r_ref * r_ref, 0.0) * np.asarray(iv[:3])).sum(1))
            n_cur = np.sqrt((np.where(a_cur, r_cur * r_cur, 0.0) * np.asarray(iv[3:])).sum(1))
            bad = active & ((n_ref > gate_sigma) | (n_cur > gate_sigma))
            if not bad.any() or (active & ~bad).sum() < 6:
                break
            active &= ~bad
            T, X, it, converged = _lm(pb, T, X, active, max(3, max_iterations // 2), iv)
            total_iter += it
            if sigmas_px is None:
                iv = variances(T, X, active, iv)
    try:
        cov_p = np.linalg.inv(pb.information(T, X, active, iv))
    except np.linalg.LinAlgError:
        cov_p = np.full((pb.dim, pb.dim), nan)
    cov = 0.5 * (cov_p[:6, :6] + cov_p[:6, :6].T)
    d_sigma = float(np.sqrt(cov_p[6, 6])) if pb.est and cov_p[6, 6] >= 0 else nan
    # the pose's conditional mean given the offset moves by cov[xi, delta] / var[delta] per px
    # (independent of the offset's prior: conditioning on delta removes it)
    gain = cov_p[:6, 6] / cov_p[6, 6] if pb.est and cov_p[6, 6] > 0 else None
    a = active
    _, r_ref, r_cur = pb.residuals(T, X)
    sq = np.concatenate([(r_ref[a] ** 2).ravel(), (r_cur[a][valid_cur[a]] ** 2).ravel()])
    reproj = np.concatenate(
        [np.linalg.norm(r_ref[a][:, [0, 2]], axis=1), np.linalg.norm(r_cur[a][:, [0, 2]], axis=1)]
    )
    sig = tuple(float(1.0 / math.sqrt(x)) for x in iv)
    return TwoViewResult(
        T_ref_cur=T,
        cov_6x6=cov,
        inliers=a.copy(),
        points_ref=X,
        rms_px=float(np.sqrt(sq.mean())),
        mean_reproj_px=float(reproj.mean()),
        sigma_px=float(np.sqrt(0.5 * (sig[3] ** 2 + sig[5] ** 2))),
        iterations=total_iter,
        converged=converged,
        sigmas_px=sig,  # type: ignore[arg-type]
        disparity_offset_px=float(pb.delta),
        disparity_offset_sigma_px=d_sigma,
        offset_gain=gain,
    )


def _schur(H_pp, H_pX, H_XX_inv):
    """S = H_pp - sum_n H_pX_n H_XX_n^-1 H_pX_n^T as one matrix product."""
    M = H_pX @ H_XX_inv  # (N,dim,3)
    n, p = H_pX.shape[0], H_pX.shape[1]
    return (
        H_pp - M.transpose(1, 0, 2).reshape(p, 3 * n) @ H_pX.transpose(1, 0, 2).reshape(p, 3 * n).T
    )


def _lm(pb: _Problem, T, X, active, max_iterations, iv):
    """Levenberg-Marquardt on (pose, points) with the points eliminated (Schur complement).

    Returns the pose, the points, the iteration count and a convergence flag.
    """
    lam = 1e-4
    eye3 = np.eye(3)
    c = pb.cost(T, X, active, iv)
    converged = False
    it = 0
    while it < max_iterations:
        it += 1
        H_pp, H_pX, H_XX, g_p, g_X = pb.normal_equations(T, X, active, iv)
        improved = False
        for _ in range(8):
            Hd = H_XX + lam * (np.diagonal(H_XX, axis1=1, axis2=2)[:, :, None] * eye3 + 1e-9 * eye3)
            Hd_inv = _inv3(Hd)
            Sd = _schur(H_pp + lam * np.diag(np.diag(H_pp)), H_pX, Hd_inv)
            bd = g_p - (H_pX @ (Hd_inv @ g_X[:, :, None])).sum(axis=0)[:, 0]
            try:
                dp = -np.linalg.solve(Sd, bd)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            rhs = g_X + (H_pX.transpose(0, 2, 1) @ dp)
            dX = -(Hd_inv @ rhs[:, :, None])[:, :, 0]
            dX[~active] = 0.0
            T_new = T @ se3_exp(dp[:6])
            X_new = X + dX
            d_new = pb.delta + dp[6] if pb.est else pb.delta
            c_new = pb.cost(T_new, X_new, active, iv, d_new)
            if np.isfinite(c_new) and c_new <= c:
                rel = (c - c_new) / max(c, 1e-12)
                T, X, c = T_new, X_new, c_new
                pb.delta = d_new
                lam = max(lam / 10.0, 1e-7)
                improved = True
                if rel < REL_TOL or np.abs(dp).max() < 1e-7:
                    converged = True
                break
            lam *= 10.0
        if not improved:
            converged = True  # no descent direction left: at a minimum within tolerance
            break
        if converged:
            break
    return T, X, it, converged
