"""Lucas-Kanade tracks refined under the local affine warp of the ground (issue 26).

Pyramidal LK (:func:`furrow.estimation.stereo_frontend.track_klt`) fits one shift to its
window. Tracked from the keyframe, the ground's image expands (the vehicle drives towards it)
and shears over the window, so the window's template is not a shifted copy of the frame's
image: LK returns the motion at the window's texture centroid, and beyond that first-order
term (:func:`furrow.estimation.stereo_frontend.window_bias`) the template's change of scale
biases the shift again. On the simulated ploughed run (seed 1, 6 s, tracks against the
renderer's true flow) the tracks came out short by 0.33 % of their flow raw, 0.14 % after the
first-order correction, and 0.03-0.05 % when the frame was sampled under the true local
affine warp (or the true per-pixel flow); with the frame's tracks replaced by their truth the
refinement's scale error went from -0.39 % to +0.01 % (its disparities from their truth:
-0.36 % / -0.42 %), so the short tracks were the VO's scale error there. Tracked frame to
frame, or with keyframes 0.1 m apart (smaller expansion), the error was about half; with a
15 px window larger; LK's convergence threshold and pyramid made no difference. The full
ploughed run (seed 1, offset at its truth): -0.249 % -> -0.014 %.

:func:`refine_affine` takes LK's result, fits the flow's local affine gradient ``J`` over
each point's nearest tracked neighbours (a plane in space moves affinely, to first order)
and solves for the shift again by Gauss-Newton on the window sampled at ``p + (I + J) o``
(``o`` the window's offsets), with exact bilinear interpolation and the frame's gradient taken
from the template's through the warp (the normal matrix is formed once). Tracks whose fit
does not hold, or whose refinement moves them more than :data:`AFFINE_MAX_SHIFT_PX`, come
back as not refined and the VO drops them: kept, they carried LK's whole bias (6 s of
ploughed, offset at its truth: refinement alone -0.26 %, with the drop 0.00 %; the drop with
the first-order correction instead -0.30 %).
"""

from __future__ import annotations

import numpy as np

__all__ = ["AFFINE_NEIGHBOURS", "local_flow_gradient", "refine_affine"]

AFFINE_NEIGHBOURS = 12
"""Tracks in the local affine fit of the flow (the point itself included)."""
AFFINE_MAX_GRADIENT = 1.0
"""Flow gradients (px/px) beyond this are not trusted (a depth edge, a wrong track)."""
AFFINE_MAX_SPREAD_PX = 1.0
"""RMS residual of the neighbours' affine fit (px) at and beyond which the fit is not used."""
AFFINE_OUTLIER_PX = 1.0
"""Neighbours whose residual from the first fit exceeds this (px) are left out of the second."""
AFFINE_MIN_KEPT = 6
"""Fewest neighbours (the point included) a fit must keep to be used."""
AFFINE_MAX_SHIFT_PX = 1.0
"""Refinements moving a track by more than this (px) from LK's result are not taken."""
AFFINE_ITERATIONS = 8
AFFINE_EPS_PX = 1e-4


def local_flow_gradient(
    uv: np.ndarray, flow: np.ndarray, k: int = AFFINE_NEIGHBOURS, *, robust: bool = True
):
    """Per point, the gradient ``J`` (N, 2, 2) (``J[i, a, b] = d flow_a / d x_b``) of an
    affine fit of ``flow`` (N, 2) over its ``k`` nearest points in ``uv`` (N, 2) px, and
    an ok mask (gradient within :data:`AFFINE_MAX_GRADIENT`, RMS residual of the kept
    neighbours below :data:`AFFINE_MAX_SPREAD_PX`, at least :data:`AFFINE_MIN_KEPT` kept).
    The one local fit of the flow furrow's VO makes (the tracks here, the stereo matches'
    disparities in :func:`furrow.estimation.stereo_frontend.window_bias`).

    With ``robust`` the fit is made twice: the second time without the neighbours whose
    residual exceeds :data:`AFFINE_OUTLIER_PX` or three times the median residual (a wrong
    track among the neighbours; with the plain fit 7 % of the ploughed run's tracks lost their
    correction and kept LK's bias, -0.29 % instead of -0.08 % scale error on its keyframe
    steps)."""
    from scipy.spatial import cKDTree

    n = uv.shape[0]
    if n < k:
        return np.zeros((n, 2, 2)), np.zeros(n, bool)
    uv = np.asarray(uv, np.float64)
    flow = np.asarray(flow, np.float64)
    _, nb = cKDTree(uv).query(uv, k=k)
    U = uv[nb, 0] - uv[:, None, 0]
    V = uv[nb, 1] - uv[:, None, 1]
    Y = flow[nb]  # (N, k, 2)
    w = np.ones(U.shape)
    for _ in range(2 if robust else 1):
        coef = _weighted_affine_fit(U, V, Y, w)
        fit = U[..., None] * coef[:, None, 0] + V[..., None] * coef[:, None, 1] + coef[:, None, 2]
        res = np.linalg.norm(Y - fit, axis=2)  # (N, k)
        if robust:
            thr = np.maximum(3.0 * np.median(res, axis=1, keepdims=True), 1e-3)
            w = ((res <= thr) & (res <= AFFINE_OUTLIER_PX)).astype(float)
    kept = w.sum(axis=1)
    spread = np.sqrt((w * res * res).sum(axis=1) / np.maximum(kept, 1.0))
    J = coef[:, :2, :].transpose(0, 2, 1)
    ok = (
        (np.abs(J).max(axis=(1, 2)) <= AFFINE_MAX_GRADIENT)
        & (spread < AFFINE_MAX_SPREAD_PX)
        & (kept >= AFFINE_MIN_KEPT)
    )
    return J, ok


def _weighted_affine_fit(U: np.ndarray, V: np.ndarray, Y: np.ndarray, w: np.ndarray):
    """(N, 3, 2) coefficients (rows d/du, d/dv, constant; columns the flow's u, v) of the
    weighted least-squares fits ``Y ~ [U, V, 1] coef`` over each point's neighbours (all
    (N, k); Y (N, k, 2)): the 3x3 normal equations (1e-6 on their diagonal) solved by their
    adjugate."""
    wU, wV = w * U, w * V
    a0, a1, a2 = (wU * U).sum(1) + 1e-6, (wU * V).sum(1), wU.sum(1)
    a3, a4, a5 = (wV * V).sum(1) + 1e-6, wV.sum(1), w.sum(1) + 1e-6
    b = np.stack(
        [
            np.einsum("nk,nkc->nc", wU, Y),
            np.einsum("nk,nkc->nc", wV, Y),
            np.einsum("nk,nkc->nc", w, Y),
        ],
        1,
    )
    # the adjugate of the symmetric [[a0 a1 a2] [a1 a3 a4] [a2 a4 a5]]
    c00, c01, c02 = a3 * a5 - a4 * a4, a2 * a4 - a1 * a5, a1 * a4 - a2 * a3
    c11, c12, c22 = a0 * a5 - a2 * a2, a1 * a2 - a0 * a4, a0 * a3 - a1 * a1
    idet = 1.0 / (a0 * c00 + a1 * c01 + a2 * c02)
    adj = np.stack(
        [np.stack([c00, c01, c02], 1), np.stack([c01, c11, c12], 1), np.stack([c02, c12, c22], 1)],
        1,
    )
    return (adj @ b) * idet[:, None, None]


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``img`` (H, W) or (H, W, C) at (x, y) (any shape; C channels last) as float32, exact
    bilinear weights, clamped inside (any dtype: the four neighbours are cast before they are
    mixed, so a uint8 frame is sampled without a float copy of it)."""
    h, w = img.shape[:2]
    x = np.clip(x, 0.0, w - 1.000001)
    y = np.clip(y, 0.0, h - 1.000001)
    x0 = x.astype(np.intp)
    y0 = y.astype(np.intp)
    fx = (x - x0).astype(np.float32)
    fy = (y - y0).astype(np.float32)
    i = y0 * w + x0
    f = img.reshape(h * w, -1) if img.ndim == 3 else img.ravel()
    if img.ndim == 3:
        fx, fy = fx[..., None], fy[..., None]
    f00, f01 = f[i].astype(np.float32), f[i + 1].astype(np.float32)
    f10, f11 = f[i + w].astype(np.float32), f[i + w + 1].astype(np.float32)
    top = f00 + (f01 - f00) * fx
    bot = f10 + (f11 - f10) * fx
    return top + (bot - top) * fy


def refine_affine(
    src_img: np.ndarray,
    dst_img: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    window_px: int,
    *,
    neighbours: int = AFFINE_NEIGHBOURS,
    iterations: int = AFFINE_ITERATIONS,
) -> tuple[np.ndarray, np.ndarray]:
    """Tracks ``dst`` (N, 2) px of ``src`` (N, 2) px (``src_img`` -> ``dst_img``, grey
    (H, W)) moved to where the window of side ``window_px`` matches under the local affine
    warp of the tracks' flow: minimises ``sum_o [I1(q + (I + J) o) - I0(src + o)]^2`` over
    ``q`` from ``dst``, ``J`` from :func:`local_flow_gradient`.

    Returns the refined positions (N, 2) float64 and a mask of the points refined (the
    others keep ``dst``: too few neighbours, a fit that does not hold, a flat window, or a
    refinement that moved more than :data:`AFFINE_MAX_SHIFT_PX`)."""
    src = np.asarray(src, float)
    out = np.asarray(dst, float).copy()
    n = src.shape[0]
    done = np.zeros(n, bool)
    J, ok = local_flow_gradient(src, out - src, neighbours)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out, done
    I1 = np.asarray(dst_img, np.float32)
    r = window_px // 2
    oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
    o = np.stack([ox.ravel(), oy.ravel()], -1).astype(float)  # (K, 2)
    # the template and its central-difference gradient from the window and a 1-px rim
    # sampled in the frame: bilinear sampling commutes with whole-pixel differences, so this
    # equals the image gradient interpolated (away from the border) without a gradient image
    s = src[idx]
    g = np.arange(-r - 1, r + 2, dtype=float)
    rim = _bilinear(
        np.asarray(src_img),
        s[:, None, None, 0] + g[None, None, :],
        s[:, None, None, 1] + g[None, :, None],
    )  # (M, 2r + 3, 2r + 3), rows y, columns x
    m = idx.size
    tmpl = rim[:, 1:-1, 1:-1].reshape(m, -1)
    tx = (0.5 * (rim[:, 1:-1, 2:] - rim[:, 1:-1, :-2])).reshape(m, -1)
    ty = (0.5 * (rim[:, 2:, 1:-1] - rim[:, :-2, 1:-1])).reshape(m, -1)
    # the frame's gradient at the warped window, from the template's: I1(q + A o) = T(o)
    # gives grad I1 = A^-T grad T (A = I + J), so the normal matrix is computed once
    A = np.eye(2)[None] + J[idx]
    Ainv = np.linalg.inv(A)
    Gx = Ainv[:, 0, 0, None] * tx + Ainv[:, 1, 0, None] * ty
    Gy = Ainv[:, 0, 1, None] * tx + Ainv[:, 1, 1, None] * ty
    a = (Gx * Gx).sum(1)
    b = (Gx * Gy).sum(1)
    c = (Gy * Gy).sum(1)
    det = a * c - b * b
    good = det > 1e-9 * np.maximum(a + c, 1e-12) ** 2
    det = np.where(good, det, 1.0)
    # the warped window's offsets (M, K): A o
    wx = A[:, 0, 0, None] * o[None, :, 0] + A[:, 0, 1, None] * o[None, :, 1]
    wy = A[:, 1, 0, None] * o[None, :, 0] + A[:, 1, 1, None] * o[None, :, 1]
    q0 = out[idx].copy()
    q = q0.copy()
    act = np.flatnonzero(good)
    for _ in range(iterations):
        if act.size == 0:
            break
        qa = q[act]
        e = _bilinear(I1, qa[:, None, 0] + wx[act], qa[:, None, 1] + wy[act])
        e -= tmpl[act]
        ex = (Gx[act] * e).sum(1)
        ey = (Gy[act] * e).sum(1)
        du = -(c[act] * ex - b[act] * ey) / det[act]
        dv = -(a[act] * ey - b[act] * ex) / det[act]
        q[act, 0] += du
        q[act, 1] += dv
        act = act[np.maximum(np.abs(du), np.abs(dv)) >= AFFINE_EPS_PX]
    good &= np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q - q0, axis=1) <= AFFINE_MAX_SHIFT_PX)
    out[idx[good]] = q[good]
    done[idx[good]] = True
    return out, done
