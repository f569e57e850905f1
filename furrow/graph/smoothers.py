"""Smoothers: batch optimisation of the whole run, and a fixed-lag mode for very long runs.

Both drive Gauss-Newton from Python: GTSAM linearises the native factors
(``graph.linearize(values)``), the wheel-slip block appends its numpy Jacobians as
JacobianFactors, GTSAM solves (``GaussianFactorGraph.optimize()``) and retracts
(``values.retract(delta)``); a step that raises the cost is halved until it does not. Every
stage is linear in the number of keyframes (../shared/PITFALLS.md: a Python CustomFactor inside
GTSAM's C++ optimisers would be O(N^2)).

The fixed-lag smoother optimises windows of 2 x ``graph.fixed_lag_s``; it retires the oldest
keyframes once each has at least ``fixed_lag_s`` of future in the window, marginalising them
into a prior (a ``LinearContainerFactor``, as GTSAM's BatchFixedLagSmoother does). Both return
the same :class:`~furrow.graph.result.SmoothedRun`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from furrow.config import FurrowConfig
from furrow.errors import ConfigError, EstimationError
from furrow.graph.builder import GraphProblem, slip_walk_sigmas
from furrow.graph.factors import WheelSlipBlock, extract_state
from furrow.graph.gnssbias import GnssBiasBlock
from furrow.graph.keys import RADIUS_KEY, Z_BIAS, Z_DIM, Z_SLIP, pose_key, slip_key
from furrow.graph.result import SmoothedRun, forward_speed_m_s
from furrow.graph.voscale import (
    VO_SCALE_KEY,
    CombinedBlock,
    VODrift,
    VOScaleBlock,
    scale_posterior_std,
)

__all__ = [
    "SolveStats",
    "batch_smooth",
    "fixed_lag_smooth",
    "gauss_newton",
    "smooth",
    "time_ordering",
]

log = logging.getLogger(__name__)


@dataclass
class SolveStats:
    """How one optimisation went (errors are GTSAM's 0.5 * sum of squared whitened residuals)."""

    iterations: int
    initial_error: float
    final_error: float
    seconds: float
    converged: bool


def time_ordering(
    kf: np.ndarray, after: dict[int, list[int]] | None = None, tail: tuple[int, ...] = ()
) -> gtsam.Ordering:
    """Elimination ordering Z_0, X_0, Z_1, X_1, ... (the run is a chain in time: this keeps
    every clique to two keyframes); ``after`` puts extra keys right after keyframe k's, and
    ``tail`` keys (run-wide variables: the VO scale) go last."""
    order = gtsam.Ordering()
    for k in kf:
        order.push_back(slip_key(int(k)))
        order.push_back(pose_key(int(k)))
        for extra in (after or {}).get(int(k), ()):
            order.push_back(extra)
    for key in tail:
        order.push_back(key)
    return order


def solver_stats(st, t0: float) -> dict:
    """The Gauss-Newton run's figures for ``SmoothedRun.stats``: iterations, errors, whether
    it converged, its time and the covariance pass's (since ``t0``, perf_counter)."""
    return {
        "iterations": st.iterations,
        "initial_error": st.initial_error,
        "final_error": st.final_error,
        "converged": st.converged,
        "optimise_s": st.seconds,
        "marginals_s": time.perf_counter() - t0,
    }


def gauss_newton(
    graph: gtsam.NonlinearFactorGraph,
    block: WheelSlipBlock,
    values: gtsam.Values,
    kf: np.ndarray,
    max_iterations: int = 30,
    relative_tolerance: float = 1e-7,
    ordering: gtsam.Ordering | None = None,
) -> tuple[gtsam.Values, SolveStats]:
    """Minimise native + wheel-slip error from ``values`` (keyframes ``kf``) by Gauss-Newton
    with step halving.

    Each iteration: GTSAM linearises the native factors, the block appends its numpy
    Jacobians (evaluated when the previous step was judged), GTSAM eliminates sequentially
    in ``ordering`` (default :func:`time_ordering`) and retracts.

    Raises:
        EstimationError: the linear system is singular (a variable nothing constrains).
    """
    t0 = time.perf_counter()
    order = time_ordering(kf) if ordering is None else ordering
    e_wheel, lin = block.evaluate(values, kf)
    err = graph.error(values) + e_wheel
    e0 = err
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007
        gfg = graph.linearize(values)
        if lin is not None:
            block.push_linear(gfg, lin)
        try:
            delta = gfg.eliminateSequential(order).optimize()
        except RuntimeError as ex:
            raise EstimationError(
                f"graph: the linear system is singular ({str(ex).splitlines()[0]}); "
                "a keyframe has no constraint: check the wheel data covers the run"
            ) from None
        alpha, new_err, cand, cand_lin = 1.0, math.inf, values, lin
        for _ in range(10):
            cand = values.retract(delta if alpha == 1.0 else delta.scale(alpha))
            e_wheel, cand_lin = block.evaluate(cand, kf)
            new_err = graph.error(cand) + e_wheel
            if new_err <= err:
                break
            alpha *= 0.5
        if not new_err <= err:
            converged = True  # no descent left along the GN direction: at the minimum
            break
        rel = (err - new_err) / max(err, 1e-300)
        values, err, lin = cand, new_err, cand_lin
        if rel < relative_tolerance:
            converged = True
            break
    return values, SolveStats(it, e0, err, time.perf_counter() - t0, converged)


def _linear_system(
    graph: gtsam.NonlinearFactorGraph, block: WheelSlipBlock, values: gtsam.Values, kf: np.ndarray
) -> gtsam.GaussianFactorGraph:
    gfg = graph.linearize(values)
    block.linearize_into(gfg, values, kf)
    return gfg


def _selected_inverse(
    bn: gtsam.GaussianBayesNet, tail: tuple[int, ...] = ()
) -> dict[tuple[int, int], np.ndarray]:
    """Covariance blocks of a Bayes net with one frontal variable per conditional, on the
    pattern of its square-root information R (Takahashi's recursion, last variable first):

        Sigma_fP = -R^-1 S Sigma_PP,   Sigma_ff = R^-1 R^-T - Sigma_fP (R^-1 S)^T

    with P the conditional's parents (a clique of later variables, so Sigma_PP is known).
    The ``tail`` keys (eliminated last: the run's latent constants) also get their
    cross-covariance with every variable, parent or not: x_f = R^-1 (d - S x_P) + noise that
    is independent of every later variable, so Sigma_ft = -R^-1 S Sigma_Pt.
    Used instead of gtsam.Marginals, whose COLAMD-ordered Cholesky can report a long run
    without GNSS (metres of absolute uncertainty next to micro-radian steps) as indeterminate,
    while the time-ordered elimination of the smoother stays well conditioned.
    """
    sig: dict[tuple[int, int], np.ndarray] = {}
    dims: dict[int, int] = {}
    done_tail: list[int] = []
    for i in reversed(range(bn.size())):
        c = bn.at(i)
        keys = list(c.keys())
        f, parents = keys[0], keys[1:]
        R = np.asarray(c.R())
        if R.shape[0] != R.shape[1]:
            raise EstimationError("graph: a conditional has more than one frontal variable")
        model = c.get_model()
        w = None if model is None else 1.0 / np.asarray(model.sigmas())
        if w is not None and not np.allclose(w, 1.0):
            R = w[:, None] * R
        Rinv = np.linalg.inv(R)
        dims[f] = R.shape[1]
        if not parents:
            sig[(f, f)] = Rinv @ Rinv.T
            G = np.zeros((dims[f], 0))
        else:
            S = np.asarray(c.S())
            if w is not None and not np.allclose(w, 1.0):
                S = w[:, None] * S
            G = Rinv @ S
            offs = np.cumsum([0] + [dims[p] for p in parents])
            SPP = np.empty((offs[-1], offs[-1]))
            for a, pa in enumerate(parents):
                for b, pb in enumerate(parents):
                    SPP[offs[a] : offs[a + 1], offs[b] : offs[b + 1]] = sig[(pa, pb)]
            S_fP = -G @ SPP
            sig[(f, f)] = Rinv @ Rinv.T - S_fP @ G.T
            for a, pa in enumerate(parents):
                blk = S_fP[:, offs[a] : offs[a + 1]]
                sig[(f, pa)] = blk
                sig[(pa, f)] = blk.T
        for t in done_tail:
            if (f, t) not in sig:
                blk = (
                    -G @ np.vstack([sig[(p, t)] for p in parents])
                    if parents
                    else np.zeros((dims[f], dims[t]))
                )
                sig[(f, t)] = blk
                sig[(t, f)] = blk.T
        if f in tail:
            done_tail.append(f)
    return sig


@dataclass(frozen=True)
class TailPosterior:
    """The run's latent constants (tail keys) in the posterior: ``cov`` (d, d) their joint
    covariance, and ``slip_cov`` (N, d) each keyframe's slip's covariance with them. The
    systematic part of any linear combination w of slips is sqrt(g C^-1 g^T), g = w slip_cov:
    what its variance would lose if the constants were known exactly."""

    keys: tuple[int, ...]
    cov: np.ndarray
    slip_cov: np.ndarray

    def sys_std(self, w: np.ndarray) -> float:
        """Systematic standard deviation of sum_k w_k S_k over all keyframes."""
        return self.sys_std_of(np.asarray(w, np.float64) @ self.slip_cov)

    def sys_std_of(self, g: np.ndarray) -> float:
        """sqrt(g C^-1 g^T) for a combination's covariance ``g`` (d,) with the constants."""
        return math.sqrt(max(float(g @ np.linalg.solve(self.cov, g)), 0.0))

    def keyframe_sys_std(self) -> np.ndarray:
        """(N,) systematic standard deviation of each keyframe's slip."""
        X = np.linalg.solve(self.cov, self.slip_cov.T).T
        return np.sqrt(np.maximum(np.einsum("nd,nd->n", self.slip_cov, X), 0.0))


def _posterior(
    gfg: gtsam.GaussianFactorGraph,
    kf: np.ndarray,
    want: np.ndarray,
    poses: bool,
    weights: np.ndarray | None = None,
    tail: tuple[int, ...] = (),
    after: dict[int, list[int]] | None = None,
) -> tuple[np.ndarray, np.ndarray | None, float | None, TailPosterior | None]:
    """Slip sigma (and pose covariance) at keyframes ``want``, Var(sum_k w_k S_k) over ``kf``
    when ``weights`` are given, and the tail constants' posterior, from one time-ordered
    sequential elimination.

    The weighted variance is w^T H^-1 w = ||R^-T w||^2 (GTSAM's transpose back-substitution).
    """
    bn = gfg.eliminateSequential(time_ordering(kf, after, tail=tail))
    sig = _selected_inverse(bn, tail)
    std = np.sqrt(np.maximum([sig[(slip_key(k), slip_key(k))][0, 0] for k in want], 0.0))
    cov = np.stack([sig[(pose_key(k), pose_key(k))] for k in want]) if poses else None
    var = None
    if weights is not None:
        gx = gtsam.VectorValues()
        zero6 = np.zeros(6)
        for k, wk in zip(kf, weights, strict=True):
            e = np.zeros(Z_DIM)
            e[Z_SLIP] = wk
            gx.insert(slip_key(int(k)), e)
            gx.insert(pose_key(int(k)), zero6)
        for key in (*tail, *(x for v in (after or {}).values() for x in v)):
            gx.insert(key, np.zeros(sig[(key, key)].shape[0]))
        var = float(bn.backSubstituteTranspose(gx).squaredNorm())
    post = None
    if tail and len(want):
        C = np.block([[sig[(a, b)] for b in tail] for a in tail])
        slip_cov = np.stack(
            [np.concatenate([sig[(slip_key(int(k)), t)][Z_SLIP] for t in tail]) for k in want]
        )
        post = TailPosterior(tuple(tail), 0.5 * (C + C.T), slip_cov)
    return std, cov, var, post


def constants_prior_factor(problem: GraphProblem, tail: tuple[int, ...]) -> gtsam.NonlinearFactor:
    """The prior of the latent constants in ``tail`` (RADIUS_KEY: [rho_L, rho_R],
    VO_SCALE_KEY: [lambda]) from the problem's joint prior (calibration or uncalibrated): one
    linear factor U (x - mean), U^T U the prior information of the keys present (the others
    marginalised out), as a LinearContainerFactor at the mean. lambda is the departure from
    its prior mean (the VO steps carry the mean already), so its mean here is 0."""
    cols = {RADIUS_KEY: [0, 1], VO_SCALE_KEY: [2]}
    idx = [i for t in tail for i in cols[t]]
    mean = np.append(problem.constants_mean[:2], 0.0)[idx]
    C = problem.constants_cov[np.ix_(idx, idx)]
    U = np.linalg.cholesky(np.linalg.inv(0.5 * (C + C.T))).T
    lin = gtsam.Values()
    blocks, o = [], 0
    for t in tail:
        d = len(cols[t])
        blocks.append((t, U[:, o : o + d]))
        lin.insert(t, np.array(mean[o : o + d]))
        o += d
    unit = gtsam.noiseModel.Unit.Create(len(idx))
    b = np.zeros(len(idx))
    if len(blocks) == 1:
        jf = gtsam.JacobianFactor(blocks[0][0], blocks[0][1], b, unit)
    else:
        jf = gtsam.JacobianFactor(blocks[0][0], blocks[0][1], blocks[1][0], blocks[1][1], b, unit)
    return gtsam.LinearContainerFactor(jf, lin)


class SlipPosterior:
    """The linearised system at a batch optimum, kept to answer how uncertain a weighted sum
    of slips is (a patch's mean slip), which the per-keyframe sigmas cannot tell: neighbouring
    keyframes' slips are correlated through the VO steps and the random walk.
    """

    def __init__(
        self,
        gfg: gtsam.GaussianFactorGraph,
        kf: np.ndarray,
        tail: tuple[int, ...] = (),
        constants: TailPosterior | None = None,
        after: dict[int, list[int]] | None = None,
    ):
        self._gfg = gfg
        self._kf = np.asarray(kf, np.int64)
        self._tail = tuple(tail)
        self.constants = constants
        self._after = {k: list(v) for k, v in (after or {}).items()}

    def weighted_sum_sys_std(self, combos: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """Systematic standard deviation of sum_k w_k S_k for each ``(keyframe indices,
        weights)``: the part the run's latent constants (rolling radii, VO scale) carry
        (:class:`TailPosterior`); 0 without them, NaN for an empty combination."""
        out = np.full(len(combos), np.nan)
        c = self.constants
        for i, (idx, w) in enumerate(combos):
            idx = np.asarray(idx, np.int64)
            if idx.size == 0:
                continue
            if c is None:
                out[i] = 0.0
                continue
            rows = c.slip_cov[np.searchsorted(self._kf, idx)]
            out[i] = c.sys_std_of(np.asarray(w, np.float64) @ rows)
        return out

    def weighted_sum_std(self, combos: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """Standard deviation of sum_k w_k S_k for each ``(keyframe indices, weights)``.

        Exact: each sum becomes a chain of 1-d variables C_k = C_(k-1) + w_k S_k + e_k
        (linear factors, e_k ~ N(0, s^2) with s far below the slip's sigma) ordered right after
        its keyframe; one sequential elimination in time order for all of them, and the
        selected inverse gives Var(C_last) = Var(sum w S) + m s^2, from which the m links'
        s^2 is taken off. An empty combination gives NaN.
        """
        g = gtsam.GaussianFactorGraph()
        g.push_back(self._gfg)
        # each link adds its own variance, taken off at the end; a sigma far below the slip's
        # but not so small that the elimination's QR mixes scales 1e9 apart
        s_link = 1e-5
        tight = gtsam.noiseModel.Isotropic.Sigma(1, s_link)
        after: dict[int, list[int]] = {k: list(v) for k, v in self._after.items()}
        last: list[tuple[int, int] | None] = []
        counter = 0
        e_slip = np.zeros((1, Z_DIM))
        e_slip[0, Z_SLIP] = 1.0
        for idx, w in combos:
            idx = np.asarray(idx, np.int64)
            w = np.asarray(w, np.float64)
            if idx.size == 0:
                last.append(None)
                continue
            order = np.argsort(idx)
            prev = None
            for k, wk in zip(idx[order], w[order], strict=True):
                c = gtsam.Symbol("c", counter).key()
                counter += 1
                if prev is None:
                    f = gtsam.JacobianFactor(
                        c, np.eye(1), slip_key(int(k)), -wk * e_slip, np.zeros(1), tight
                    )
                else:
                    f = gtsam.JacobianFactor(
                        c,
                        np.eye(1),
                        prev,
                        -np.eye(1),
                        slip_key(int(k)),
                        -wk * e_slip,
                        np.zeros(1),
                        tight,
                    )
                g.push_back(f)
                after.setdefault(int(k), []).append(c)
                prev = c
            last.append((prev, idx.size))
        sig = _selected_inverse(g.eliminateSequential(time_ordering(self._kf, after, self._tail)))
        out = np.full(len(last), np.nan)
        for i, cm in enumerate(last):
            if cm is not None:
                out[i] = math.sqrt(max(sig[(cm[0], cm[0])][0, 0] - cm[1] * s_link**2, 0.0))
        return out


def _weighted_slip_variance(
    gfg: gtsam.GaussianFactorGraph, kf: np.ndarray, weights: np.ndarray
) -> float:
    """Var(sum_k w_k S_k) (see :func:`_posterior`)."""
    var = _posterior(gfg, kf, kf[:0], False, weights)[2]
    assert var is not None
    return var


def _travel_weights(problem: GraphProblem, kf: np.ndarray) -> tuple[np.ndarray, float]:
    """Per-keyframe weights W_k / sum W (the slip of the last keyframe has no interval)."""
    w = np.zeros(kf.size)
    m = problem.wheel_mask(int(kf[0]), int(kf[-1]) + 1)
    i0 = problem.wheel.i0[m]
    w[np.searchsorted(kf, i0)] = np.abs(problem.wheel.travel_m[m])
    return w, float(w.sum())


def start_at(dead_reckoning: np.ndarray, T_world_first: np.ndarray) -> np.ndarray:
    """A dead-reckoned trajectory (N, 4, 4) moved rigidly so that its first pose is
    ``T_world_first`` (the fused first pose): every trajectory of one run then shares the fused
    world frame, and each keeps its own relative motion."""
    A = T_world_first @ np.linalg.inv(dead_reckoning[0])
    return A @ dead_reckoning


def _result(
    problem: GraphProblem,
    poses: np.ndarray,
    z: np.ndarray,
    slip_std: np.ndarray,
    cov: np.ndarray | None,
    tr: float,
    tr_std: float | None,
    smoother: str,
    stats: dict,
    slip_std_sys: np.ndarray | None = None,
    tr_std_sys: float | None = None,
) -> SmoothedRun:
    travel = np.zeros(len(problem))
    travel[problem.wheel.i0] = problem.wheel.travel_m
    rho = problem.constants_mean[:2]  # held at the prior mean (consider parameters)
    slip = z[:, Z_SLIP]
    sys = np.zeros(len(problem)) if slip_std_sys is None else np.asarray(slip_std_sys)
    stat = np.sqrt(np.maximum(slip_std**2 - sys**2, 0.0))
    tr_sys = 0.0 if tr_std_sys is None else float(tr_std_sys)
    tr_stat = None if tr_std is None else math.sqrt(max(tr_std**2 - tr_sys**2, 0.0))
    wheel_only, vo_only = (
        None if D is None else start_at(D, poses[0]) for D in (problem.wheel_only, problem.vo_only)
    )
    return SmoothedRun(
        t_ns=problem.t_ns.copy(),
        T_world_body=poses,
        speed_m_s=forward_speed_m_s(problem.t_ns, poses),
        slip=z[:, Z_SLIP].copy(),
        slip_std=slip_std,
        gyro_bias_rad_s=z[:, Z_BIAS].copy(),
        pose_cov_6x6=cov,
        wheel_travel_m=travel,
        travel_reduction=tr,
        travel_reduction_std=tr_std,
        wheel_only=wheel_only,
        vo_only=vo_only,
        smoother=smoother,
        stats={**problem.info, **stats},
        latent_z=z.copy(),
        slip_std_stat=stat,
        slip_std_sys=sys,
        slip_eq22=1.0 - (1.0 - slip) * (1.0 + float(np.mean(rho))),
        travel_reduction_std_stat=tr_stat,
        travel_reduction_std_sys=None if tr_std is None else tr_sys,
        calibrated=problem.calibrated,
    )


def gnss_bias_block(problem: GraphProblem, gc) -> GnssBiasBlock | None:
    """The GNSS bias block of ``problem`` under ``graph.gnss_bias`` (``auto``: the class of
    the problem's receiver), or None (off, or no fixes in the graph)."""
    receiver = problem.gnss_receiver
    proc = gc.gnss_bias_process(None if receiver is None else receiver.name)
    if proc is None or problem.gnss_index.size == 0:
        return None
    h, v, tau = proc
    return GnssBiasBlock(
        problem.gnss_index,
        problem.gnss_position_enu_m,
        problem.gnss_cov_3x3,
        problem.gnss_lever_arm_m,
        problem.t_ns,
        np.array([h, h, v]),
        tau,
        gc.robust_kernel,
        gc.robust_quantile,
    )


def batch_smooth(problem: GraphProblem, config: FurrowConfig | None = None) -> SmoothedRun:
    """Optimise the whole run at once and compute the marginals the config asks for.

    Raises:
        EstimationError: the system is singular.
    """
    gc = (config or FurrowConfig()).graph
    kf = np.arange(len(problem))
    # --- optimise: the constants a single run cannot observe stay at their prior mean (the
    # rolling radii always: a run's travel reduction and its r0 are degenerate; the VO scale
    # unless GNSS observes it). Optimised with only a weak prior they are biased: every
    # translation residual shrinks with the scale (on a synthetic run without GNSS lambda went
    # to -7 % against a 1 % prior), so they are Schmidt "consider" parameters instead, in the
    # covariances below.
    opt = problem.with_fixed_radius()
    values0 = opt.values()
    lam_key: tuple[int, ...] = ()
    # the GNSS bias state (graph.gnss_bias): the fixes go through its numpy block instead of
    # the native GNSS factors
    bias = gnss_bias_block(problem, gc)
    after = bias.after() if bias is not None else None
    if bias is not None:
        bias.insert_initial(values0)
    # the VO's tilt drift (graph.vo_tilt_drift): each node eliminated right after the last
    # keyframe its steps touch
    drift = _vo_drift(problem, gc)
    if drift is not None:
        for key in drift.keys:
            values0.insert(key, np.zeros(2))
        after = {k: list(v) for k, v in (after or {}).items()}
        for k, keys in drift.after().items():
            after.setdefault(k, []).extend(keys)
    graph, block = _graph_and_block(opt, problem.estimate_vo_scale, bias, drift)
    scale_obs: dict = {}
    if problem.vo_scale is not None and problem.estimate_vo_scale:
        values0.insert(VO_SCALE_KEY, np.array([problem.initial_vo_scale]))
        lam_key = (VO_SCALE_KEY,)
        prior_lam = _vo_scale_prior(problem)
        graph.add(prior_lam)
        # how much of lambda the fixes observe (graph.vo_scale_min_information): below the
        # threshold it stays at its prior mean, a consider parameter as without GNSS
        scale_obs = _scale_observability(
            opt, graph, block, prior_lam, drift, values0, kf, after, lam_key
        )
        share = scale_obs["vo_scale_fixes_share"]
        if gc.vo_scale == "with_gnss" and share < gc.vo_scale_min_information:
            graph, block = _graph_and_block(opt, False, bias, drift)
            values0.erase(VO_SCALE_KEY)
            lam_key = ()
    values, st = gauss_newton(
        graph,
        block,
        values0,
        kf,
        gc.max_iterations,
        gc.relative_tolerance,
        time_ordering(kf, after, tail=lam_key),
    )
    poses, z = extract_state(values)
    dlam = float(values.atVector(VO_SCALE_KEY)[0]) if lam_key else 0.0
    slip = z[:, Z_SLIP]
    t0 = time.perf_counter()
    std = np.full(kf.size, np.nan)
    cov = None
    tr_std = None
    tr_sys = None
    sys = None
    w, wsum = _travel_weights(problem, kf)
    tr = float(w @ slip / wsum) if wsum > 0 else float("nan")
    posterior = None
    tail_post = None
    if gc.covariances != "none":
        # --- covariances with the constants in, at their prior (or estimate)
        tail: tuple[int, ...] = ()
        vals = gtsam.Values(values)
        if problem.latent_radius:
            tail += (RADIUS_KEY,)
            vals.insert(RADIUS_KEY, problem.constants_mean[:2].copy())
        if problem.vo_scale is not None:
            tail += (VO_SCALE_KEY,)
            if not lam_key:
                vals.insert(VO_SCALE_KEY, np.zeros(1))
        graph_c, block_c = _graph_and_block(problem, True, bias, drift)
        if tail:
            graph_c.add(constants_prior_factor(problem, tail))
        gfg = _linear_system(graph_c, block_c, vals, kf)
        std, cov, var, tail_post = _posterior(
            gfg,
            kf,
            kf,
            gc.covariances == "slip+pose",
            w / wsum if wsum > 0 else None,
            tail,
            after,
        )
        if var is not None:
            tr_std = math.sqrt(max(var, 0.0))
        if tail_post is not None:
            sys = tail_post.keyframe_sys_std()
            if wsum > 0:
                tr_sys = tail_post.sys_std(w / wsum)
        posterior = SlipPosterior(gfg, kf, tail, tail_post, after)

    stats = solver_stats(st, t0)
    lam = float(problem.constants_mean[2]) + dlam if problem.vo_scale is not None else None
    stats.update(_constants_stats(problem, lam, dlam if lam_key else None, tail_post))
    stats.update(scale_obs)
    if drift is not None:
        b = np.degrees(drift.values(values))
        stats["vo_tilt_drift_deg_per_m"] = [float(x) for x in b.mean(axis=0)]
        stats["vo_tilt_drift_range_deg_per_m"] = [
            [float(x) for x in b.min(0)],
            [float(x) for x in b.max(0)],
        ]
    if bias is not None:
        b = bias.biases(values)
        stats["gnss_bias_rms_h_m"] = float(np.sqrt(np.mean(np.sum(b[:, :2] ** 2, axis=1))))
        stats["gnss_bias_rms_v_m"] = float(np.sqrt(np.mean(b[:, 2] ** 2)))
    log.info(
        "batch: %d iterations, cost %.4g -> %.4g in %.2f s",
        st.iterations,
        st.initial_error,
        st.final_error,
        st.seconds,
    )
    res = _result(problem, poses, z, std, cov, tr, tr_std, "batch", stats, sys, tr_sys)
    res.slip_posterior = posterior
    return res


def _scale_observability(
    opt: GraphProblem,
    graph: gtsam.NonlinearFactorGraph,
    block: CombinedBlock,
    prior_lam: gtsam.NonlinearFactor,
    drift: VODrift | None,
    values: gtsam.Values,
    kf: np.ndarray,
    after: dict[int, list[int]] | None,
    lam_key: tuple[int, ...],
) -> dict[str, float]:
    """What the fixes observe of the VO scale lambda: its posterior sigma in the linearised
    system at ``values`` with everything (``graph`` and ``block``) and without the fixes (the
    same system less the GNSS factors or the GNSS bias block), and the fixes' share of its
    posterior information, 1 - (sigma_all / sigma_without_fixes)^2. Without the fixes the
    wheels still "observe" lambda in the graph (their per-step travel noise counts as white,
    and the VO noise in the slip shrinks with the scale: 76 % of the prior's information on
    furrow.sim's parcels, none of it real), so the share is taken against that, not the
    prior."""
    gfg = graph.linearize(values)
    block.linearize_into(gfg, values, kf)
    post = scale_posterior_std(gfg, time_ordering(kf, after, tail=lam_key))
    g_nf = opt.graph(exclude=("vo", "gnss"))
    g_nf.add(prior_lam)
    for f in () if drift is None else drift.factors():
        g_nf.add(f)
    vo = [b for b in block.blocks if isinstance(b, VOScaleBlock)]
    b_nf = CombinedBlock(WheelSlipBlock(opt.wheel), *vo)
    gfg_nf = g_nf.linearize(values)
    b_nf.linearize_into(gfg_nf, values, kf)
    after_nf = drift.after() if drift is not None else None
    post_nf = scale_posterior_std(gfg_nf, time_ordering(kf, after_nf, tail=lam_key))
    prior_sd = float(prior_lam.noiseModel().sigmas()[0])
    return {
        "vo_scale_prior_std": prior_sd,
        "vo_scale_data_std": post,
        "vo_scale_without_fixes_std": post_nf,
        "vo_scale_fixes_share": max(0.0, 1.0 - (post / post_nf) ** 2),
    }


def _graph_and_block(
    problem: GraphProblem,
    vo_in_block: bool,
    bias: GnssBiasBlock | None,
    drift: VODrift | None = None,
) -> tuple[gtsam.NonlinearFactorGraph, CombinedBlock]:
    """The native factors of ``problem`` and the numpy blocks beside them: the wheel-slip
    block always; with ``vo_in_block`` (and VO-scale steps) or the VO tilt ``drift`` (its
    nodes' prior and random walk go into the graph) the VO factors leave the native graph for
    the block that scales them and carries the drift; with the GNSS ``bias`` block the fixes
    leave it for that block."""
    scale = vo_in_block and problem.vo_scale is not None
    steps = problem.vo_steps if problem.vo_steps is not None else problem.vo_scale
    vo = None
    if steps is not None and (scale or drift is not None):
        vo = VOScaleBlock(steps, scale=scale, drift=drift)
    exclude = (*(("vo",) if vo is not None else ()), *(("gnss",) if bias is not None else ()))
    graph = problem.graph(exclude=exclude)
    for f in () if drift is None else drift.factors():
        graph.add(f)
    return graph, CombinedBlock(WheelSlipBlock(problem.wheel), vo, bias)


def _vo_drift(problem: GraphProblem, gc) -> VODrift | None:
    """The VO's tilt drift (graph.vo_tilt_drift_*), or None (off; rtk without an RTK
    receiver's fixes in the graph; with_gnss without fixes; no VO steps)."""
    s = gc.vo_tilt_drift_sigma_deg_per_m
    steps = problem.vo_steps if problem.vo_steps is not None else problem.vo_scale
    if gc.vo_tilt_drift == "off" or steps is None or len(steps) == 0:
        return None
    if gc.vo_tilt_drift == "with_gnss" and problem.gnss_index.size == 0:
        return None
    rtk = problem.gnss_receiver is not None and problem.gnss_receiver.name == "rtk"
    if gc.vo_tilt_drift == "rtk" and not (rtk and problem.gnss_index.size > 0):
        return None
    return VODrift.of(steps, math.radians(s), math.radians(gc.vo_tilt_drift_walk_deg_per_m_sqrt_m))


def _vo_scale_prior(problem: GraphProblem) -> gtsam.NonlinearFactor:
    """Prior of lambda's departure from its prior mean while the radii are held at theirs:
    the conditional N(0, C_ll - C_lr C_rr^-1 C_rl) of the joint prior."""
    C = problem.constants_cov
    var = float(C[2, 2] - C[2, :2] @ np.linalg.solve(C[:2, :2], C[:2, 2]))
    return gtsam.PriorFactorVector(
        VO_SCALE_KEY, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, math.sqrt(max(var, 1e-16)))
    )


def _constants_stats(
    problem: GraphProblem,
    vo_scale: float | None,
    vo_scale_departure: float | None,
    post: TailPosterior | None,
) -> dict:
    """The latent constants for ``SmoothedRun.stats``: the rolling-radius scales (held at
    their prior mean) and the VO scale (estimated when ``vo_scale_departure`` is given), with
    their posterior sigmas (the prior's without a posterior)."""
    out: dict = {}
    C = problem.constants_cov
    std = {"rho": np.sqrt(np.diag(C)[:2]), "lambda": math.sqrt(C[2, 2])}
    if post is not None:
        o = 0
        for key in post.keys:
            d = 2 if key == RADIUS_KEY else 1
            s_ = np.sqrt(np.maximum(np.diag(post.cov)[o : o + d], 0.0))
            if key == RADIUS_KEY:
                std["rho"] = s_
            else:
                std["lambda"] = float(s_[0])
            o += d
    out["rolling_radius_scale"] = [float(v) for v in problem.constants_mean[:2]]
    out["rolling_radius_scale_std"] = [float(v) for v in std["rho"]]
    if vo_scale is not None:
        out["vo_scale"] = vo_scale
        out["vo_scale_std"] = std["lambda"]
        out["vo_scale_estimated"] = vo_scale_departure is not None
        if vo_scale_departure is not None:
            out["vo_scale_departure"] = vo_scale_departure
    return out


def fixed_lag_smooth(problem: GraphProblem, config: FurrowConfig | None = None) -> SmoothedRun:
    """Fixed-lag smoothing: each keyframe's estimate uses at least ``graph.fixed_lag_s`` of
    future data; memory and time per step are bounded by the window.

    Raises:
        EstimationError: a window's system is singular.
    """
    gc = (config or FurrowConfig()).graph
    if gnss_bias_block(problem, gc) is not None:
        raise ConfigError(
            "graph.gnss_bias needs graph.smoother: batch (the fixed-lag windows do not carry "
            "the GNSS bias); set graph.smoother: batch, or graph.gnss_bias: auto or off "
            "(white fixes under the fixed-lag smoother)"
        )
    problem = problem.with_fixed_radius()
    n = len(problem)
    t = problem.t_ns
    lag_ns = int(gc.fixed_lag_s * 1e9)
    poses = problem.initial_poses.copy()
    z = problem.initial_z.copy()
    std = np.full(n, np.nan)
    want_cov = gc.covariances == "slip+pose"
    cov = np.full((n, 6, 6), np.nan) if want_cov else None
    priors: list[gtsam.NonlinearFactor] = []
    w_all, wsum_all = _travel_weights(problem, np.arange(n))
    tr_var = 0.0
    iters = 0
    windows = 0
    t_start = time.perf_counter()
    lo = 0
    while lo < n:
        hi = int(np.searchsorted(t, t[lo] + 2 * lag_ns, side="right"))
        hi = min(max(hi, lo + 2), n)
        kf = np.arange(lo, hi)
        graph = problem.graph(lo, hi)
        for f in priors:
            graph.add(f)
        block = WheelSlipBlock(problem.wheel.subset(problem.wheel_mask(lo, hi)))
        values, st = gauss_newton(
            graph,
            block,
            problem.values(poses, z, lo, hi),
            kf,
            gc.max_iterations,
            gc.relative_tolerance,
        )
        iters += st.iterations
        windows += 1
        P, zw = extract_state(values)
        poses[lo:hi], z[lo:hi] = P, zw
        if hi == n:
            mid = n
        else:
            mid = int(np.searchsorted(t, t[hi - 1] - lag_ns, side="right"))
            mid = min(max(mid, lo + 1), hi - 1)
        retire = np.arange(lo, mid)
        if gc.covariances != "none":
            gfg = _linear_system(graph, block, values, kf)
            w = None
            if wsum_all > 0:
                w = np.zeros(kf.size)
                w[: retire.size] = w_all[retire] / wsum_all
            s_std, c, var, _ = _posterior(gfg, kf, retire, want_cov, w)
            std[retire] = s_std
            if cov is not None and c is not None:
                cov[retire] = c
            if var is not None:
                tr_var += var
        if hi == n:
            break
        priors = _marginalise(problem, graph, block, values, kf, lo, mid, hi, priors)
        lo = mid
    tr = float(w_all @ z[:, 0] / wsum_all) if wsum_all > 0 else float("nan")
    tr_std = math.sqrt(tr_var) if gc.covariances != "none" and wsum_all > 0 else None
    # the rolling radii are held at their prior mean: their prior sigma (and the VO's scale
    # prior, when VO alone carries the speed) is the systematic part, added in quadrature
    C = problem.constants_cov
    sys_var = 0.25 * float(C[:2, :2].sum())
    if problem.info.get("vo_factors", 0) and not problem.info.get("gnss_factors", 0):
        sys_var += float(C[2, 2])
    sys_k = np.full(n, math.sqrt(sys_var))
    std = np.sqrt(std**2 + sys_var)
    tr_sys = math.sqrt(sys_var)
    if tr_std is not None:
        tr_std = math.sqrt(tr_std**2 + sys_var)
    stats = {
        "iterations": iters,
        "windows": windows,
        "optimise_s": time.perf_counter() - t_start,
        "travel_reduction_std_note": "sum of per-window variances (ignores cross-window terms)",
    }
    stats.update(_constants_stats(problem, None, None, None))
    return _result(problem, poses, z, std, cov, tr, tr_std, "fixed_lag", stats, sys_k, tr_sys)


def _marginalise(
    problem: GraphProblem,
    graph: gtsam.NonlinearFactorGraph,
    block: WheelSlipBlock,
    values: gtsam.Values,
    kf: np.ndarray,
    lo: int,
    mid: int,
    hi: int,
    priors: list[gtsam.NonlinearFactor],
) -> list[gtsam.NonlinearFactor]:
    """Marginalise keyframes [lo, mid) out of the window [lo, hi): linearise every factor that
    touches them at the current estimate, eliminate them, and wrap what is left (a Gaussian on
    the separator) as LinearContainerFactors for the next window."""
    old = gtsam.NonlinearFactorGraph()
    sel = (problem.span[:, 0] >= lo) & (problem.span[:, 0] < mid) & (problem.span[:, 1] < hi)
    for i in np.flatnonzero(sel):
        old.add(problem.factors[i])
    for f in priors:
        old.add(f)
    gfg = old.linearize(values)
    wm = problem.wheel_mask(lo, hi) & (problem.wheel.i0 < mid)
    WheelSlipBlock(problem.wheel.subset(wm)).linearize_into(gfg, values, kf)
    order = gtsam.Ordering()
    for k in range(lo, mid):
        order.push_back(pose_key(k))
        order.push_back(slip_key(k))
    _, remaining = gfg.eliminatePartialSequential(order)
    out: list[gtsam.NonlinearFactor] = []
    for i in range(remaining.size()):
        f = remaining.at(i)
        if f is None:
            continue
        lin = gtsam.Values()
        for key in f.keys():
            sym = gtsam.Symbol(key)
            if sym.chr() == ord("x"):
                lin.insert(key, values.atPose3(key))
            else:
                lin.insert(key, values.atVector(key))
        out.append(gtsam.LinearContainerFactor(f, lin))
    return out


def level_adaptive_slip_sigmas(
    problem: GraphProblem, slip: np.ndarray, config: FurrowConfig | None = None
) -> np.ndarray:
    """(N - 1,) slip random-walk sigmas that follow the slip's local level.

    The slip's variability scales with its level: soil strength varies by tens of percent
    within a field, and travel reduction with it, so firm ground at 0.2 % slip wanders by
    hundredths of a percent where soft tilled soil at 8 % wanders by a percent. And at a
    terrain boundary it jumps. From a first pass's slip, per keyframe:

    - level L_k: travel-weighted mean of |slip| within w = ``slip_level_window_m`` of travel
      on each side;
    - jump J_k: |mean slip over the w after k - mean slip over the w before k|;
    - q_k = sqrt((rel L_k)^2 + (gain J_k)^2 / w) per sqrt(m), clipped to
      [``slip_level_sigma_min_per_sqrt_m``, ``slip_random_walk_sigma_per_sqrt_m``];

    and sigma_k = q_k sqrt(travel_k) per step (q averaged over the step's two keyframes). The
    jump term is the walk that would make the observed change within one window likely, so a
    boundary is followed as fast as with the run-wide walk while firm ground pools.
    """
    gc = (config or FurrowConfig()).graph
    n = len(problem)
    d = np.abs(np.asarray(problem.slip_walk_travel_m, np.float64))
    s = np.abs(np.asarray(slip, np.float64))
    if s.shape != (n,):
        raise EstimationError(f"graph: {s.shape} slips for {n} keyframes")
    pos = np.concatenate([[0.0], np.cumsum(d)])  # travel at each keyframe
    w = np.concatenate([d, [0.0]])  # each keyframe's slip holds over its step
    cw = np.concatenate([[0.0], np.cumsum(w)])
    cs = np.concatenate([[0.0], np.cumsum(w * s)])
    lo = np.searchsorted(pos, pos - gc.slip_level_window_m, side="left")
    hi = np.searchsorted(pos, pos + gc.slip_level_window_m, side="right")

    def mean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        span = cw[b] - cw[a]
        return np.where(span > 1e-9, (cs[b] - cs[a]) / np.maximum(span, 1e-12), s)

    level = mean(lo, hi)
    q_level = gc.slip_level_relative_sigma_per_sqrt_m * level
    mid = np.arange(n)
    # a terrain boundary: the slip after a point differs from the slip before it
    jump = np.abs(mean(mid, hi) - mean(lo, mid))
    q_jump = gc.slip_level_jump_gain * jump / math.sqrt(gc.slip_level_window_m)
    qk = np.sqrt(q_level**2 + q_jump**2)
    q = np.clip(
        0.5 * (qk[:-1] + qk[1:]),
        gc.slip_level_sigma_min_per_sqrt_m,
        max(gc.slip_random_walk_sigma_per_sqrt_m, gc.slip_level_sigma_min_per_sqrt_m),
    )
    return slip_walk_sigmas(q, d)


def smooth(problem: GraphProblem, config: FurrowConfig | None = None) -> SmoothedRun:
    """Run the smoother the config names (``graph.smoother``: batch or fixed_lag).

    With ``graph.slip_process = "level_adaptive"`` (the default) a first pass with the
    run-wide random walk (two iterations, no covariances) gives the slip's local level, then
    ``graph.slip_level_passes`` passes, each warm-started from the one before, use
    :func:`level_adaptive_slip_sigmas` of the slip before them; the last is the reported one.
    """
    cfg = config or FurrowConfig()
    once = fixed_lag_smooth if cfg.graph.smoother == "fixed_lag" else batch_smooth
    if cfg.graph.slip_process == "random_walk":
        return once(problem, cfg)
    t0 = time.perf_counter()
    # a pass whose slip only gives the next pass its level needs no converged optimum and no
    # covariances: on the simulated runs two iterations give the same next-pass slip as
    # thirty; the reported (last) pass iterates to convergence
    level_cfg = cfg.model_copy(deep=True)
    level_cfg.graph.covariances = "none"
    level_cfg.graph.max_iterations = min(cfg.graph.max_iterations, 2)
    first = res = once(problem, level_cfg)
    for i in range(cfg.graph.slip_level_passes):
        sig = level_adaptive_slip_sigmas(problem, res.slip, cfg)
        level = problem.with_slip_walk(sig, cfg.graph.slip_random_walk_kernel)
        res = once(
            level.warm_started(res.T_world_body, res.latent_z, res.stats.get("vo_scale_departure")),
            cfg if i == cfg.graph.slip_level_passes - 1 else level_cfg,
        )
    res.stats["first_pass_s"] = float(first.stats.get("optimise_s", 0.0))
    res.stats["first_pass_iterations"] = first.stats.get("iterations")
    res.stats["slip_level_passes"] = cfg.graph.slip_level_passes
    res.stats["smooth_s"] = time.perf_counter() - t0
    return res
