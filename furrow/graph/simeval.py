"""Judge a smoothed run against a simulator's ground truth (furrow.sim): slip per keyframe
and per patch, calibration, terrain-boundary lag, and VO frames dropped in blocks.

The ground truth must carry ``slip`` and the extras ``speed`` (m/s over ground) and
``distance`` (m travelled) per sample, as furrow.sim writes them; the wheel travel it implies
is the integral of speed / (1 - slip) (paper Eq. 22).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from furrow.config import FurrowConfig
from furrow.errors import DataError
from furrow.estimation.wheel import theoretical_speed
from furrow.graph.inputs import RelativeMotions
from furrow.graph.lie import exp_so3, interpolate_poses
from furrow.graph.metrics import patch_windows, smoothed_patch_slip
from furrow.graph.result import SmoothedRun
from furrow.streams import Run

__all__ = [
    "drop_frames_in_blocks",
    "gap_travel_errors",
    "hindsight_smoothed_naive",
    "lost_spans",
    "path_length_errors",
    "slip_figures",
    "true_travel",
    "vo_from_truth",
]


def true_travel(run: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns, true distance m, true wheel travel m) cumulative along the ground truth.

    Raises:
        DataError: the ground truth lacks slip, speed or distance.
    """
    gt = run.ground_truth
    if gt is None or gt.slip is None or not {"speed", "distance"} <= set(gt.extra):
        raise DataError(
            f"run {run.name!r}: the ground truth needs slip, speed and distance (furrow.sim)"
        )
    t = gt.t_ns
    vt = gt.extra["speed"] / np.maximum(1.0 - gt.slip, 1e-3)
    ts = (t - t[0]) * 1e-9
    cum_w = np.concatenate([[0.0], np.cumsum(0.5 * (vt[1:] + vt[:-1]) * np.diff(ts))])
    return t, np.asarray(gt.extra["distance"], np.float64), cum_w


def lost_spans(vo: RelativeMotions, lost: np.ndarray) -> list[tuple[int, int]]:
    """[t0, t1] (ns) of each run of consecutive ``lost`` VO steps (a mask), merged where they
    touch."""
    idx = np.flatnonzero(lost)
    idx = idx[np.argsort(vo.t0_ns[idx])]
    spans: list[list[int]] = []
    for a, b in zip(vo.t0_ns[idx], vo.t1_ns[idx], strict=True):
        if spans and a <= spans[-1][1]:
            spans[-1][1] = max(spans[-1][1], int(b))
        else:
            spans.append([int(a), int(b)])
    return [(a, b) for a, b in spans]


def _covered(vo: RelativeMotions, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Windows [a, b] inside one chain of consecutive valid VO steps."""
    ok = np.zeros(a.size, bool)
    for s, e in lost_spans(vo, vo.valid):
        ok |= (a >= s) & (b <= e)
    return ok


def _vo_positions_by_travel(
    res: SmoothedRun, vo: RelativeMotions, speed: Any, *queries: np.ndarray
) -> list[np.ndarray]:
    """VO-only positions at the query times, interpolated between VO frames in proportion to
    the wheel travel (not to time): a vehicle that stops or speeds up inside a VO step moves
    with its wheels, so the naive estimate is not charged for a time-interpolation error."""
    nodes = np.unique(vo.subset(vo.valid).times_ns())
    nodes = nodes[(nodes >= res.t_ns[0]) & (nodes <= res.t_ns[-1])]
    P = interpolate_poses(res.t_ns, res.vo_only, nodes)[:, :3, 3]
    w_nodes = speed.travel_m(np.full(nodes.size, nodes[0]), nodes)
    out = []
    for q in queries:
        j = np.clip(np.searchsorted(nodes, q, side="right") - 1, 0, max(nodes.size - 2, 0))
        w_q = speed.travel_m(np.full(q.size, nodes[0]), q)
        span = w_nodes[j + 1] - w_nodes[j]
        t_frac = (q - nodes[j]) / np.maximum(nodes[j + 1] - nodes[j], 1)
        frac = np.where(span > 1e-6, (w_q - w_nodes[j]) / np.where(span > 1e-6, span, 1.0), t_frac)
        frac = np.clip(frac, 0.0, 1.0)
        out.append(P[j] + frac[:, None] * (P[j + 1] - P[j]))
    return out


def slip_figures(
    res: SmoothedRun, run: Run, vo: RelativeMotions, config: FurrowConfig | None = None
) -> dict[str, Any]:
    """Slip figures of ``res`` against the run's truth.

    - ``slip_rmse_keyframe`` and ``within_2sigma``: per keyframe interval (moving ones);
    - per patch (``patches.travel_m`` of true distance, covered by valid VO):
      ``patch_rmse_fused`` (travel-weighted smoothed slip), ``patch_rmse_naive``
      (1 - d_vo / d_wheel: VO-only displacement over measured wheel travel, the VO positions
      at the patch ends interpolated between VO frames by wheel travel), their ratio and
      the ratio of median absolute errors;
    - ``boundaries``: per terrain-label change, the step and the lag in patches until the
      per-patch estimate is within a quarter of the step of the new level for 3 patches.
    """
    cfg = config or FurrowConfig()
    t_gt, dist, cum_w = true_travel(run)
    tf = t_gt.astype(float)
    out: dict[str, Any] = {}
    d_k = np.interp(res.t_ns.astype(float), tf, dist)
    w_k = np.interp(res.t_ns.astype(float), tf, cum_w)
    dW = np.diff(w_k)
    moving = dW > 0.02 * np.median(dW[dW > 0])
    s_true = np.where(moving, 1.0 - np.diff(d_k) / np.where(moving, dW, 1.0), np.nan)
    e = res.slip[:-1] - s_true
    m = moving & np.isfinite(res.slip_std[:-1])
    out["slip_rmse_keyframe"] = float(np.sqrt(np.mean(e[m] ** 2)))
    out["within_2sigma"] = float(np.mean(np.abs(e[m]) <= 2 * res.slip_std[:-1][m]))

    win = patch_windows(t_gt, dist, cfg.patches.travel_m)
    n = len(win)
    speed = theoretical_speed(
        run,
        cfg.vehicle.wheel_radius_m,
        cfg.vehicle.track_m,
        samples=cfg.sensors.wheel_rate_samples,
    )
    W_meas = speed.travel_m(win.t0_ns, win.t1_ns)
    a, b = win.t0_ns.astype(float), win.t1_ns.astype(float)
    d_true = np.interp(b, tf, dist) - np.interp(a, tf, dist)
    truth = 1.0 - d_true / (np.interp(b, tf, cum_w) - np.interp(a, tf, cum_w))
    est = smoothed_patch_slip(win, res.t_ns, res.slip, res.wheel_travel_m)
    naive = np.full(n, np.nan)
    if res.vo_only is not None:
        p0, p1 = _vo_positions_by_travel(res, vo, speed, win.t0_ns, win.t1_ns)
        naive = 1.0 - np.linalg.norm(p1 - p0, axis=1) / W_meas
    ok = _covered(vo, win.t0_ns, win.t1_ns) & np.isfinite(est) & np.isfinite(naive)
    ok &= W_meas > 0.5 * win.patch_m
    out["patches"] = int(ok.sum())
    if ok.any():
        ef, en = np.abs(est[ok] - truth[ok]), np.abs(naive[ok] - truth[ok])
        out["patch_rmse_fused"] = float(np.sqrt(np.mean(ef**2)))
        out["patch_rmse_naive"] = float(np.sqrt(np.mean(en**2)))
        out["patch_ratio"] = out["patch_rmse_fused"] / out["patch_rmse_naive"]
        out["patch_median_ratio"] = float(np.median(ef) / np.median(en))
        w = int(np.argmax(en))
        out["patch_worst"] = {
            "patch": int(np.flatnonzero(ok)[w]),
            "truth": float(truth[ok][w]),
            "fused": float(est[ok][w]),
            "naive": float(naive[ok][w]),
        }
        out["true_slip_mean"] = float(np.mean(truth[ok]))
        out["true_slip_patch_std"] = float(np.std(truth[ok]))

    labels = run.ground_truth.labels
    lags = []
    if labels is not None:
        lab_p = labels[np.minimum(np.searchsorted(t_gt, win.t0_ns), t_gt.size - 1)]
        for j in np.flatnonzero(lab_p[1:] != lab_p[:-1]) + 1:
            before = np.nanmean(truth[max(j - 6, 0) : j])
            after = np.nanmean(truth[j + 1 : j + 7])
            step = after - before
            lag = None
            for i in range(j, min(j + 10, n - 3)):
                if np.all(np.abs(est[i : i + 3] - after) <= 0.25 * abs(step)):
                    lag = i - j
                    break
            lags.append({"patch": int(j), "step": float(step), "lag_patches": lag})
    out["boundaries"] = lags
    out["patch_truth"], out["patch_fused"], out["patch_naive"] = truth, est, naive
    return out


def hindsight_smoothed_naive(
    truth: np.ndarray,
    naive: np.ndarray,
    debias: bool = False,
    lambdas: np.ndarray | None = None,
) -> dict[str, float]:
    """How far smoothing the naive per-patch slip series can go, judged in hindsight.

    The series (patches in order, NaN dropped) is smoothed by x = (I + lambda D^T D)^-1 y, the
    MAP of a slip random walk across patches under white per-patch noise (lambda = noise
    variance / walk variance per patch; lambda = 0 is the naive series itself), and lambda is
    the one that minimises the RMSE against ``truth``: an oracle no estimator has, so its
    RMSE / naive RMSE (``ratio``) shows what pooling patches can at best remove when the
    errors are those of the naive estimate. With ``debias`` the naive series' mean error is
    subtracted first (also only known in hindsight: a VO scale error moves every patch).
    """
    from scipy.linalg import solveh_banded

    ok = np.isfinite(truth) & np.isfinite(naive)
    t, y = np.asarray(truth, np.float64)[ok], np.asarray(naive, np.float64)[ok]
    if t.size < 3:
        raise DataError(f"hindsight smoothing needs at least 3 patches with truth, got {t.size}")
    if debias:
        y = y - np.mean(y - t)
    base = float(np.sqrt(np.mean((np.asarray(naive)[ok] - t) ** 2)))
    lam_grid = np.geomspace(1e-3, 1e5, 161) if lambdas is None else np.asarray(lambdas)
    n = t.size
    best_rmse, best_lam = float(np.sqrt(np.mean((y - t) ** 2))), 0.0
    for lam in lam_grid:
        ab = np.zeros((2, n))  # upper banded form of I + lam D^T D
        ab[1] = 1.0 + lam * np.r_[1.0, np.full(n - 2, 2.0), 1.0]
        ab[0, 1:] = -lam
        x = solveh_banded(ab, y)
        e = float(np.sqrt(np.mean((x - t) ** 2)))
        if e < best_rmse:
            best_rmse, best_lam = e, float(lam)
    return {
        "ratio": best_rmse / base if base > 0 else float("nan"),
        "rmse": best_rmse,
        "lambda": best_lam,
    }


def path_length_errors(res: SmoothedRun, run: Run) -> dict[str, float]:
    """Relative error of the path length over the keyframes' span against the true distance
    travelled, for the fused and the VO-only trajectory: the VO's scale error, which moves the
    slip (1 - d / W) by as much unless an absolute reference (GNSS) corrects it."""
    t, dist, _ = true_travel(run)
    tf = t.astype(float)
    d_true = float(np.interp(res.t_ns[-1], tf, dist) - np.interp(res.t_ns[0], tf, dist))
    out = {}
    for name, T in (("fused", res.T_world_body), ("vo", res.vo_only)):
        if T is not None and d_true > 0:
            length = float(np.sum(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)))
            out[name] = length / d_true - 1.0
    return out


def gap_travel_errors(
    res: SmoothedRun, run: Run, spans: list[tuple[int, int]]
) -> dict[str, np.ndarray]:
    """Per VO gap [t0, t1]: ``estimate`` (m), the error of the smoothed displacement's length
    over the gap against the truth's; ``interpolated`` (m), the along-track error an
    estimator would make that knew the true slip at both ends of the gap and interpolated it
    linearly in wheel travel inside (sum of (S - S_lin) dW_true): what the slip's own
    variation inside an unobserved stretch costs; ``label`` the terrain at the gap's middle."""
    t, dist, cum_w = true_travel(run)
    tf = t.astype(float)
    slip = run.ground_truth.slip
    labels = run.ground_truth.labels
    est, interp, lab = [], [], []
    for a, b in spans:
        m = (t >= a) & (t <= b)
        if m.sum() < 3:
            continue
        P = interpolate_poses(res.t_ns, res.T_world_body, np.array([a, b], np.int64))[:, :3, 3]
        d_true = float(np.interp(b, tf, dist) - np.interp(a, tf, dist))
        est.append(float(np.linalg.norm(P[1] - P[0])) - d_true)
        w = cum_w[m] - cum_w[m][0]
        s = slip[m]
        s_lin = s[0] + (s[-1] - s[0]) * w / max(w[-1], 1e-9)
        interp.append(float(np.sum(0.5 * ((s - s_lin)[1:] + (s - s_lin)[:-1]) * np.diff(w))))
        lab.append(labels[m][m.sum() // 2] if labels is not None else "")
    return {"estimate": np.array(est), "interpolated": np.array(interp), "label": np.array(lab)}


def drop_frames_in_blocks(
    vo: RelativeMotions,
    block_s: float = 2.0,
    dropped_blocks: tuple[int, ...] = (1, 4, 7),
    period_blocks: int = 10,
    frame_hz: float = 8.5,
) -> tuple[RelativeMotions, np.ndarray]:
    """Drop camera frames in blocks of ``block_s`` (blocks ``dropped_blocks`` of every
    ``period_blocks``: 30 % by default) and invalidate every VO step spanning a dropped
    frame. Returns the new steps and a mask of the lost ones."""
    t_first = int(vo.t0_ns.min())
    frame_dt = int(round(1e9 / frame_hz))
    lost = np.zeros(len(vo), bool)
    for i in range(len(vo)):
        frames = np.arange(vo.t0_ns[i], vo.t1_ns[i] + 1, frame_dt)
        blk = np.floor((frames - t_first) * 1e-9 / block_s) % period_blocks
        lost[i] = bool(np.any(np.isin(blk, dropped_blocks)))
    lost &= vo.valid
    return vo.with_valid(vo.valid & ~lost), lost


def vo_from_truth(
    run: Run,
    config: FurrowConfig,
    rng: np.random.Generator,
    keyframe_m: float = 0.2,
    frame_hz: float = 8.5,
    rot_sigma_rad: float = 1e-4,
    trans_sigma_frac: float = 1e-3,
    trans_sigma_floor_m: float = 1e-4,
) -> RelativeMotions:
    """VO steps of the left camera made from the ground-truth poses with white noise, for
    tests that must not render images: a keyframe every ``keyframe_m`` of travel (or 1 s)
    among camera frames at ``frame_hz``; noise per axis ``rot_sigma_rad`` and
    ``trans_sigma_floor_m + trans_sigma_frac * step``, reported exactly as the covariance.
    The defaults are furrow's stereo VO on furrow.sim's images where it tracks (0.1 % of
    the step)."""
    gt = run.ground_truth
    from furrow.io.trajectory import Trajectory

    T = Trajectory(gt.t_ns, gt.position_xyz_m, gt.quat_wxyz).T_world_body
    cam_t = gt.t_ns[0] + np.arange(0, gt.t_ns[-1] - gt.t_ns[0], int(round(1e9 / frame_hz)))
    _, dist, _ = true_travel(run)
    d = np.interp(cam_t.astype(float), gt.t_ns.astype(float), dist)
    kf = [0]
    for i in range(1, cam_t.size):
        if d[i] - d[kf[-1]] >= keyframe_m or cam_t[i] - cam_t[kf[-1]] >= 1e9:
            kf.append(i)
    tk = cam_t[kf]
    Tk = interpolate_poses(gt.t_ns, T, tk)
    T_bc = config.sensors.T_body_cam()
    T_rel = np.linalg.inv(T_bc) @ np.linalg.inv(Tk[:-1]) @ Tk[1:] @ T_bc
    m = T_rel.shape[0]
    step = np.linalg.norm(T_rel[:, :3, 3], axis=1)
    sig = np.column_stack(
        [
            np.full((m, 3), rot_sigma_rad),
            np.repeat((trans_sigma_floor_m + trans_sigma_frac * step)[:, None], 3, 1),
        ]
    )
    xi = rng.normal(size=(m, 6)) * sig
    E = np.tile(np.eye(4), (m, 1, 1))
    E[:, :3, :3] = exp_so3(xi[:, :3])
    E[:, :3, 3] = xi[:, 3:]
    cov = np.zeros((m, 6, 6))
    cov[:, np.arange(6), np.arange(6)] = sig**2
    return RelativeMotions(tk[:-1], tk[1:], T_rel @ E, cov, np.ones(m, bool))
