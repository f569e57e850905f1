"""Per-patch slip figures for judging the graph: estimated, naive and true travel reduction.

A patch is a stretch of ``patch_m`` travelled distance (the chassis length, 0.7 m); keyframe
interval k belongs to the patch its start lies in. Per patch:

- estimate: the wheel-travel-weighted mean of the smoothed S_k, sum W_k S_k / sum W_k;
- naive: 1 - d_vo / d_wheel with d_vo the summed VO step lengths and d_wheel the wheel travel
  (the paper's direct comparison of VO and encoder speed, Eq. 22);
- truth: 1 - d_true / d_wheel_true.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "PatchSlip",
    "PatchWindows",
    "boundary_lag_patches",
    "holdout_position_ate",
    "patch_ids",
    "patch_slip",
    "patch_windows",
    "smoothed_patch_slip",
]


def patch_ids(distance_m: np.ndarray, patch_m: float = 0.7) -> np.ndarray:
    """(N,) patch number of each keyframe from its travelled distance (m)."""
    d = np.asarray(distance_m, np.float64)
    return np.floor((d - d[0]) / patch_m).astype(np.int64)


def _per_patch(values: np.ndarray, weights: np.ndarray, ids: np.ndarray) -> np.ndarray:
    n = int(ids.max()) + 1
    num = np.bincount(ids, weights=values * weights, minlength=n)
    den = np.bincount(ids, weights=weights, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


@dataclass(frozen=True)
class PatchSlip:
    """Per-patch travel reduction: ``estimate``, ``naive`` (VO vs wheels), ``truth`` (P,),
    ``travel_m`` wheel travel per patch; NaN where a patch has no travel or no VO."""

    estimate: np.ndarray
    naive: np.ndarray
    truth: np.ndarray
    travel_m: np.ndarray

    def rmse(self, which: str = "estimate", min_travel_m: float = 0.0) -> float:
        """RMSE of ``"estimate"`` or ``"naive"`` against the truth over patches with both
        defined and at least ``min_travel_m`` of wheel travel."""
        x = getattr(self, which)
        ok = np.isfinite(x) & np.isfinite(self.truth) & (self.travel_m >= min_travel_m)
        ok &= np.isfinite(self.naive) & np.isfinite(self.estimate)
        return float(np.sqrt(np.mean((x[ok] - self.truth[ok]) ** 2)))


def patch_slip(
    ids: np.ndarray,
    wheel_travel_m: np.ndarray,
    slip_est: np.ndarray,
    true_step_m: np.ndarray,
    true_wheel_m: np.ndarray,
    vo_step_m: np.ndarray,
) -> PatchSlip:
    """Per-patch slip from per-interval arrays (index k = interval [k, k+1], N-1 of them):
    ``ids`` patch of each interval, wheel travel W_k (measured), smoothed S_k, true
    displacement and true wheel travel, VO step length (NaN where VO is missing)."""
    W = np.abs(np.asarray(wheel_travel_m, np.float64))
    ids = np.asarray(ids, np.int64)
    est = _per_patch(np.asarray(slip_est, np.float64), W, ids)
    n = est.size
    d_true = np.bincount(ids, weights=true_step_m, minlength=n)
    w_true = np.bincount(ids, weights=true_wheel_m, minlength=n)
    vo = np.asarray(vo_step_m, np.float64)
    has_vo = np.isfinite(vo)
    d_vo = np.bincount(ids, weights=np.where(has_vo, vo, 0.0), minlength=n)
    w_vo = np.bincount(ids, weights=np.where(has_vo, W, 0.0), minlength=n)
    full_vo = np.bincount(ids, weights=(~has_vo).astype(float), minlength=n) == 0
    with np.errstate(invalid="ignore", divide="ignore"):
        truth = 1.0 - d_true / w_true
        naive = np.where(full_vo, 1.0 - d_vo / w_vo, np.nan)
    travel = np.bincount(ids, weights=W, minlength=n)
    return PatchSlip(est, naive, truth, travel)


def boundary_lag_patches(
    slip_patch: np.ndarray, truth_patch: np.ndarray, boundary_patch: int, tol: float
) -> int | None:
    """Patches after a terrain boundary (at patch ``boundary_patch``) until the estimate is
    within ``tol`` of the new true level and stays there for 3 patches; None if never."""
    new = truth_patch[boundary_patch + 1]
    for j in range(boundary_patch, slip_patch.size - 3):
        if np.all(np.abs(slip_patch[j : j + 3] - new) <= tol):
            return j - boundary_patch
    return None


def holdout_position_ate(
    t_ns: np.ndarray,
    T_world_body: np.ndarray,
    t_ref_ns: np.ndarray,
    p_ref: np.ndarray,
    dims: int = 3,
) -> float:
    """RMSE (m) of a trajectory against reference positions (e.g. held-out GNSS fixes).

    The poses are interpolated at the reference times inside their span, aligned to the
    references by an SE(3) Umeyama fit on all three axes, and the error taken over the first
    ``dims`` axes (2 = horizontal).
    """
    from furrow.graph.lie import interpolate_poses
    from furrow.metrics.trajectory import umeyama

    inside = (t_ref_ns >= t_ns[0]) & (t_ref_ns <= t_ns[-1])
    P = interpolate_poses(t_ns, T_world_body, t_ref_ns[inside])[:, :3, 3]
    Q = np.asarray(p_ref, np.float64)[inside]
    R, t, _ = umeyama(P, Q)
    e = P @ R.T + t - Q
    return float(np.sqrt(np.mean(np.sum(e[:, :dims] ** 2, axis=1))))


@dataclass(frozen=True)
class PatchWindows:
    """Patches as time windows: patch j spans [t0_ns[j], t1_ns[j]] while the true travelled
    distance goes from j * patch_m to (j + 1) * patch_m."""

    t0_ns: np.ndarray
    t1_ns: np.ndarray
    patch_m: float

    def __len__(self) -> int:
        return int(self.t0_ns.size)


def patch_windows(t_ns: np.ndarray, distance_m: np.ndarray, patch_m: float = 0.7) -> PatchWindows:
    """Cut a run into patches of ``patch_m`` travelled distance (``distance_m`` increasing
    along ``t_ns``, e.g. the ground truth's distance)."""
    d = np.maximum.accumulate(np.asarray(distance_m, np.float64))
    edges = np.arange(d[0], d[-1], patch_m)
    t = np.asarray(t_ns, np.int64).astype(np.float64)
    # first time each edge is reached (distance is flat when the vehicle stops)
    idx = np.searchsorted(d, edges, side="left")
    te = t[np.minimum(idx, t.size - 1)].astype(np.int64)
    return PatchWindows(te[:-1], te[1:], patch_m)


def smoothed_patch_slip(
    windows: PatchWindows, t_ns: np.ndarray, slip: np.ndarray, travel_m: np.ndarray
) -> np.ndarray:
    """(P,) wheel-travel-weighted mean of the smoothed slip over each patch window; the slip
    S_k and travel W_k of interval [t_k, t_k+1] count for the part of it inside the window."""
    t = np.asarray(t_ns, np.int64)
    a, b = t[:-1].astype(np.float64), t[1:].astype(np.float64)
    out = np.full(len(windows), np.nan)
    rate = np.asarray(travel_m[:-1], np.float64) / np.maximum(b - a, 1.0)
    for j in range(len(windows)):
        lo, hi = float(windows.t0_ns[j]), float(windows.t1_ns[j])
        i0 = max(int(np.searchsorted(b, lo, side="right")), 0)
        i1 = int(np.searchsorted(a, hi, side="left"))
        if i1 <= i0:
            continue
        seg = slice(i0, i1)
        overlap = np.clip(np.minimum(b[seg], hi) - np.maximum(a[seg], lo), 0.0, None)
        w = np.abs(rate[seg]) * overlap
        if w.sum() > 0:
            out[j] = float(np.sum(w * slip[:-1][seg]) / w.sum())
    return out
