"""The terrain classifier: one-vs-one linear SVMs over named feature sets (paper Section 6).

Each sub-model is a scikit-learn ``Pipeline`` of a ``StandardScaler`` and a
``OneVsOneClassifier(SVC(kernel="linear"))``: one binary linear SVM per pair of classes,
trained on that pair's patches only (the paper's one-vs-one coding design), predicting by
their votes. Class scores are calibrated probabilities: ``CalibratedClassifierCV`` (sigmoid,
internal 5-fold, ``ensemble=False``) on the per-class vote/confidence values of the same
pipeline. The predicted label stays the vote of the pairwise learners, as in the paper, so a
score can rarely rank another class first. A sub-model with fewer than 5 patches in some
class gets no calibration; its scores are the one-hot vote.

The policy for flagged patches (a patch without some feature set: no colour at night, a VO
gap, too few samples) sits around the pipelines, because a scikit-learn step cannot drop or
re-route rows:

- ``"route"`` (default): a sub-model is trained for every combination of the requested sets;
  each patch is classified by the model of the largest combination it has, never by imputing
  the missing values. Training uses, for each sub-model, every patch that has its sets.
- ``"drop"``: only the full combination is trained and only patches with every set are
  classified; the others get no label.

Fusion of several sets (``fusion="stack"``, the default): a sub-model of two or more sets is
not trusted to beat its members. Its members (the sub-model of each of its sets alone, and the
joint SVM on all their columns) are cross-validated grouped by run (``StratifiedGroupKFold``);
a multinomial logistic regression on their out-of-fold per-class decision values (the stacker)
gives the combination's probabilities. The stacker's own out-of-fold accuracy (the same folds,
nested) and each member's are set against the joint SVM's: a candidate that beats it by more
than :data:`MARGIN_SE` standard errors (over runs) classifies the combination's patches, the
best such one; else the joint SVM does. So a modality that transfers badly between the training
runs gets a small weight or none, and the fusion does not fall below its best member as far as
those runs can tell. That takes :data:`MIN_RUNS_PER_CLASS_FOR_STACK` runs of every class: with
fewer, the grouped folds train on one condition per class, and the joint SVM classifies alone,
as with ``fusion="concat"`` (the paper's). Measured on the far-range bench's parcels runs: with
the demo's one run per class, folds within a run chose the paper's proprio set, the one that
transfers worst; with two runs per class (out and back under two suns) leaving one out made
colour look useless and the stack chose proprio alone again; both times the joint SVM was
better on parcels.

Training balance (``balance_runs``): each patch weighs n_c / (R_c n_cr) (n_c patches and R_c
runs of its class c, n_cr of them in its run), so every run of a class weighs the same and the
class keeps its total; the SVMs, the calibration and the stacker take these sample weights.

Rejection (``reject_below``): a patch whose predicted class has a calibrated probability below
the threshold is labelled :data:`UNKNOWN` (its scores are kept).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd
import sklearn
from sklearn.calibration import CalibratedClassifierCV
from sklearn.linear_model import LogisticRegression
from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold
from sklearn.multiclass import OneVsOneClassifier
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from furrow.classify.sets import parse_feature_sets, set_combinations, spec_name
from furrow.config import ClassifierConfig
from furrow.errors import ClassifierError, DataError
from furrow.features.table import set_available, set_columns
from furrow.metrics.classifier import UNKNOWN

__all__ = [
    "UNKNOWN",
    "Pool",
    "Stack",
    "pool_weights",
    "pooled_log_proba",
    "SubModel",
    "TerrainClassifier",
    "make_svm_pipeline",
    "run_weights",
]

log = logging.getLogger(__name__)

MIN_PER_CLASS_FOR_SCORES = 5  # Platt scaling runs an internal 5-fold CV


def make_svm_pipeline(
    C: float = 1.0,  # noqa: N803 (the SVM's name for it)
    class_weight: str | None = None,
    weighted: bool = False,
) -> Pipeline:
    """StandardScaler -> linear SVMs in one-vs-one coding: ``OneVsOneClassifier`` trains one
    binary ``SVC(kernel="linear")`` per class pair on that pair's patches only and predicts by
    their votes; ``class_weight="balanced"`` reweights each pair for unbalanced data.
    ``weighted``: the SVMs take ``sample_weight`` through scikit-learn's metadata routing
    (build and fit it inside ``sklearn.config_context(enable_metadata_routing=True)``)."""
    svc = SVC(kernel="linear", C=C, class_weight=class_weight)
    scale = StandardScaler()
    if weighted:
        svc = svc.set_fit_request(sample_weight=True)
        scale = scale.set_fit_request(sample_weight=False)
    return Pipeline([("scale", scale), ("svm", OneVsOneClassifier(svc))])


def run_weights(labels: np.ndarray, runs: np.ndarray) -> np.ndarray:
    """(N,) sample weights n_c / (R_c n_cr) that give every run of a class the same weight
    and keep each class's total (n_c patches and R_c runs of class c, n_cr in the run)."""
    df = pd.DataFrame({"c": np.asarray(labels, object), "r": np.asarray(runs, object)})
    n_cr = df.groupby(["c", "r"])["c"].transform("size").to_numpy(np.float64)
    n_c = df.groupby("c")["c"].transform("size").to_numpy(np.float64)
    r_c = df.groupby("c")["r"].transform("nunique").to_numpy(np.float64)
    return n_c / (r_c * n_cr)


def _decision(pipe: Pipeline, X: np.ndarray, classes: list[str]) -> np.ndarray:
    """(N, len(classes)) the OvO per-class decision values of ``pipe`` in ``classes`` order;
    a class the pipeline was not trained on gets the row's lowest value minus one."""
    d = np.asarray(pipe.decision_function(X), np.float64)
    own = [str(c) for c in pipe.classes_]
    if d.ndim == 1:  # two classes: the second's signed distance
        d = np.column_stack([-d, d])
    out = np.empty((len(X), len(classes)))
    fill = d.min(axis=1) - 1.0
    for k, c in enumerate(classes):
        out[:, k] = d[:, own.index(c)] if c in own else fill
    return out


def _calibrator(pipeline: Pipeline, random_state: int) -> CalibratedClassifierCV:
    """Sigmoid (Platt) calibration of the pipeline's per-class decision values on internal
    5-fold predictions; ``ensemble=False`` keeps one pipeline fitted on all the data."""
    folds = StratifiedKFold(MIN_PER_CLASS_FOR_SCORES, shuffle=True, random_state=random_state)
    return CalibratedClassifierCV(pipeline, method="sigmoid", cv=folds, ensemble=False)


@dataclass
class Stack:
    """The pooled model of a combination of two or more feature sets (module docstring).

    ``members``: the combinations pooled (each set alone, then the joint one);
    ``stacker``: the logistic regression on their concatenated decision values (None when
    ``chosen`` is a member); ``chosen``: ``"stack"`` or the name of the member that classifies
    (the joint one, the combination's own name, unless another is significantly better);
    ``cv_accuracy``: the grouped out-of-fold accuracy of each candidate;
    ``protocol``: ``"grouped"`` (the only one: without two runs per class there is no
    stack)."""

    members: list[tuple[str, ...]]
    stacker: LogisticRegression | None
    chosen: str
    cv_accuracy: dict[str, float]
    protocol: str


@dataclass
class Pool:
    """The late fusion of a combination of two or more feature sets (``fusion="late"``,
    module docstring): log p(c | x) = sum_m w_m log p_m(c | x) + const over its members'
    calibrated probabilities p_m.

    ``members``: the combinations pooled (each set alone, then the joint one); ``weights``:
    w_m, chosen on grouped-by-run out-of-fold probabilities (:func:`pool_weights`);
    ``cv_accuracy`` and ``cv_log_loss``: out of fold, each member alone and ``"pool"``;
    ``protocol``: ``"grouped"``."""

    members: list[tuple[str, ...]]
    weights: list[float]
    cv_accuracy: dict[str, float]
    cv_log_loss: dict[str, float]
    protocol: str


@dataclass
class SubModel:
    """One fitted pipeline for one combination of feature sets."""

    sets: tuple[str, ...]
    columns: list[str]
    pipeline: Pipeline
    calibrator: CalibratedClassifierCV | None
    classes: list[str]
    n_train: int

    @property
    def name(self) -> str:
        return spec_name(self.sets)


FUSIONS = ("late", "stack", "concat")

MIN_RUNS_PER_CLASS_FOR_POOL = 2
"""Runs a class needs for the late fusion to judge the members on it: each grouped fold then
keeps a run of the class on either side, so each member is judged on runs under a light and a
direction it did not see. Classes with fewer stay on the training side of every fold; at least
two classes must be judged, else the joint SVM classifies."""

MIN_RUNS_PER_CLASS_FOR_STACK = 3
"""Runs of every class a stack needs: with two, each grouped fold trains on one run per class,
the one-condition case in which a modality's transfer cannot be judged (on the demo's out-and-
back training runs under two suns, the stack preferred the proprio set to colour+proprio and
scored 23-62 % on parcels against the joint SVM's 42-73 %)."""

MARGIN_SE = 2.0
"""A candidate replaces the joint SVM only when its out-of-fold accuracy is higher by more than
this many standard errors of the difference, taken over runs (the patches of a run are not
independent)."""


def _significantly_better(right: dict[str, np.ndarray], joint: str, runs: np.ndarray) -> str:
    """The candidate (key of ``right``: each patch right or not, out of fold) whose gain over
    ``joint`` is largest among those more than :data:`MARGIN_SE` standard errors above it,
    the gain and its error over the per-run mean differences; else ``joint``."""
    chosen, best = joint, 0.0
    base = right[joint].astype(np.float64)
    for name, ok in right.items():
        if name == joint:
            continue
        d = pd.Series(ok.astype(np.float64) - base).groupby(np.asarray(runs)).mean()
        gain = float(d.mean())
        se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else np.inf
        if gain > MARGIN_SE * se and gain > best:
            chosen, best = name, gain
    return chosen


P_FLOOR = 1e-3
"""Probabilities are floored here before their logarithm: one member's calibrated zero
cannot veto a class the others are sure of."""

POOL_GRID_STEP = 0.1
"""Step of the weight grid :func:`pool_weights` searches (each w_m in 0..1); with four or
more members it is 0.25 (the grid grows as 1/step to the number of members)."""


def pooled_log_proba(logp: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(N, K) normalised log-probabilities of the weighted log-linear pool of (M, N, K)
    member log-probabilities: log p = sum_m w_m log p_m - log Z. All weights zero give the
    uniform distribution."""
    z = np.tensordot(np.asarray(weights, np.float64), logp, axes=1)
    z -= z.max(axis=1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=1, keepdims=True))


def pool_weights(
    logp: np.ndarray, y: np.ndarray, sample_weight: np.ndarray | None = None
) -> tuple[np.ndarray, dict[str, float], dict[str, float]]:
    """Weights of a log-linear pool of M members (:func:`pooled_log_proba`) from their
    out-of-fold log-probabilities ``logp`` (M, N, K) and the true class indices ``y`` (N,):
    the grid point (each w_m in 0..1, :data:`POOL_GRID_STEP`) with the lowest weighted log
    loss, a proper score, so a member that is confidently wrong on runs it did not see gets a
    small weight or none. Should the pool's weighted accuracy fall below that of its best
    member alone, that member alone is taken (weight 1, the others 0): out of fold the pool is
    never below its best member. Returns (weights, accuracy, log loss), the last two keyed by
    member index as a string and ``"pool"``."""
    m, n, _ = logp.shape
    sw = np.ones(n) if sample_weight is None else np.asarray(sample_weight, np.float64)
    sw = sw / sw.sum()
    step = POOL_GRID_STEP if m <= 3 else 0.25
    axis = np.round(np.arange(0.0, 1.0 + 1e-9, step), 6)
    grid = np.stack(np.meshgrid(*([axis] * m), indexing="ij"), -1).reshape(-1, m)
    grid = grid[grid.sum(axis=1) > 0]
    rows = np.arange(n)

    def loss_of(lp: np.ndarray) -> float:
        return float(-(sw * lp[rows, y]).sum())

    def score(w: np.ndarray) -> tuple[float, float]:
        lp = pooled_log_proba(logp, w)
        return loss_of(lp), float((sw * (lp.argmax(1) == y)).sum())

    best_w, best_ll = grid[0], np.inf
    for w in grid:  # the log loss alone: the accuracy only for the chosen point
        ll = loss_of(pooled_log_proba(logp, w))
        if ll < best_ll - 1e-12:
            best_w, best_ll = w, ll
    acc: dict[str, float] = {}
    loss: dict[str, float] = {}
    for k in range(m):
        loss[str(k)], acc[str(k)] = score(np.eye(m)[k])
    loss["pool"], acc["pool"] = score(best_w)
    k_best = max(range(m), key=lambda k: acc[str(k)])
    if acc["pool"] < acc[str(k_best)]:
        best_w = np.eye(m)[k_best]
        loss["pool"], acc["pool"] = loss[str(k_best)], acc[str(k_best)]
    return best_w, acc, loss


def _floored_log(p: np.ndarray) -> np.ndarray:
    """log of probabilities floored at :data:`P_FLOOR` and renormalised per row."""
    q = np.maximum(np.asarray(p, np.float64), P_FLOOR)
    return np.log(q / q.sum(axis=1, keepdims=True))


def _sw(w: np.ndarray | None, rows: np.ndarray | None) -> dict:
    if w is None:
        return {}
    return {"sample_weight": w if rows is None else w[rows]}


class TerrainClassifier:
    """Terrain classifier over the named feature sets of FeatureTables.

    Args:
        features: feature-set spec, e.g. ``"colour+proprio"``, ``"proprio_ext"``, ``"all"``.
        C: SVM regularisation (larger fits the training patches harder).
        class_weight: None, or ``"balanced"`` for unbalanced training data.
        flagged: ``"route"`` or ``"drop"``, the policy for patches missing a set (see the
            module docstring).
        random_state: seed of the score calibration's and the stacking's folds.
        balance_runs: weigh every run of a class the same (module docstring).
        fusion: ``"stack"`` or ``"concat"`` for two or more sets (module docstring).
        reject_below: label :data:`UNKNOWN` under this probability of the predicted class.
        n_splits: folds of the stacking's grouped cross-validation.
    """

    def __init__(
        self,
        features: str = "colour+proprio",
        C: float = 1.0,  # noqa: N803
        class_weight: str | None = None,
        flagged: str = "route",
        random_state: int = 0,
        balance_runs: bool = True,
        fusion: str = "stack",
        reject_below: float | None = None,
        n_splits: int = 5,
    ) -> None:
        if flagged not in ("route", "drop"):
            raise ClassifierError(f"flagged policy must be 'route' or 'drop', got {flagged!r}")
        if fusion not in FUSIONS:
            raise ClassifierError(f"fusion must be one of {', '.join(FUSIONS)}, got {fusion!r}")
        if reject_below is not None and not 0 < reject_below < 1:
            raise ClassifierError(f"reject_below must lie in (0, 1), got {reject_below}")
        self.features = features
        self.sets = parse_feature_sets(features)
        self.C = C
        self.class_weight = class_weight
        self.flagged = flagged
        self.random_state = random_state
        self.balance_runs = balance_runs
        self.fusion = fusion
        self.reject_below = reject_below
        self.n_splits = n_splits
        self.columns_: dict[str, list[str]] = {}
        self.classes_: list[str] = []
        self.submodels_: dict[tuple[str, ...], SubModel] = {}
        self.stacks_: dict[tuple[str, ...], Stack] = {}
        self.pools_: dict[tuple[str, ...], Pool] = {}
        self.members_: dict[tuple[str, ...], SubModel] = {}
        """Sub-models only stacks use (a set alone under the ``drop`` policy)."""

    @classmethod
    def from_config(cls, cfg: ClassifierConfig, features: str | None = None) -> TerrainClassifier:
        """A classifier with the settings of ``cfg`` (``features`` overrides ``cfg.features``)."""
        return cls(
            features=features or cfg.features,
            C=cfg.C,
            class_weight=cfg.class_weight,
            flagged=cfg.flagged,
            random_state=cfg.random_state,
            balance_runs=cfg.balance_runs,
            fusion=cfg.fusion,
            reject_below=cfg.reject_below,
            n_splits=cfg.n_splits,
        )

    # ------------------------------------------------------------------ training
    @property
    def feature_names(self) -> list[str]:
        """Every feature column of the full model, in order (each once)."""
        return list(dict.fromkeys(c for s in self.sets for c in self.columns_.get(s, [])))

    @property
    def is_fitted(self) -> bool:
        return bool(self.submodels_)

    def fit(self, table: pd.DataFrame) -> TerrainClassifier:
        """Train on the labelled rows of ``table`` (rows with ``label`` None are ignored).

        Raises:
            ClassifierError: the table lacks a requested feature set, has fewer than two
                classes, or no patch has every requested set.
        """
        if "label" not in table.columns:
            raise ClassifierError("the feature table has no 'label' column; give labelled runs")
        try:
            self.columns_ = {s: set_columns(table, s) for s in self.sets}
        except DataError as err:
            raise ClassifierError(f"cannot train on {self.features!r}: {err}") from None
        labelled = table["label"].notna().to_numpy()
        y_all = table["label"].astype(str).to_numpy()
        avail = {s: set_available(table, s, self.columns_[s]) for s in self.sets}
        classes = sorted(set(y_all[labelled]))
        if len(classes) < 2:
            raise ClassifierError(
                f"training needs at least two terrain classes, the labelled patches have "
                f"{len(classes)} ({', '.join(classes) or 'none'})"
            )
        if UNKNOWN in classes:
            raise ClassifierError(
                f"a terrain class is named {UNKNOWN!r}, the label of rejected patches; rename it"
            )
        self.classes_ = classes
        runs_all = (
            table["run"].astype(str).to_numpy() if "run" in table else np.zeros(len(table), str)
        )
        combos = set_combinations(self.sets) if self.flagged == "route" else [self.sets]
        pooled = self.fusion in ("stack", "late")
        extra = [(s,) for s in self.sets if (s,) not in combos] * pooled
        self.submodels_, self.stacks_, self.pools_, self.members_ = {}, {}, {}, {}
        for combo in [*combos, *extra]:  # extra: members of a stack that route to no patch
            rows = labelled & np.logical_and.reduce([avail[s] for s in combo])
            w = self._weights(y_all[rows], runs_all[rows])
            sub = self._fit_one(combo, table.loc[rows], y_all[rows], w)
            if sub is not None:
                (self.submodels_ if combo in combos else self.members_)[combo] = sub
        if self.fusion == "stack":
            for combo in [c for c in combos if len(c) > 1 and c in self.submodels_]:
                rows = labelled & np.logical_and.reduce([avail[s] for s in combo])
                stack = self._fit_stack(combo, table.loc[rows], y_all[rows], runs_all[rows])
                if stack is not None:
                    self.stacks_[combo] = stack
        # late fusion: the full combination only (patches missing a set: the joint SVMs)
        if self.fusion == "late" and len(self.sets) > 1 and self.sets in self.submodels_:
            rows = labelled & np.logical_and.reduce([avail[s] for s in self.sets])
            pool = self._fit_pool(self.sets, table.loc[rows], y_all[rows], runs_all[rows])
            if pool is not None:
                self.pools_[self.sets] = pool
        if self.sets not in self.submodels_:
            n_full = int((labelled & np.logical_and.reduce([avail[s] for s in self.sets])).sum())
            raise ClassifierError(
                f"only {n_full} labelled patch(es) have every set of {self.features!r}, too few "
                "to train; choose sets the runs have, or check their valid_* flags"
            )
        log.info(
            "trained %s on %d patches, classes %s, %d sub-model(s)",
            self.features,
            int(labelled.sum()),
            ", ".join(classes),
            len(self.submodels_),
        )
        return self

    def _weights(self, y: np.ndarray, runs: np.ndarray) -> np.ndarray | None:
        if not self.balance_runs or len(set(runs)) < 2:
            return None
        return run_weights(y, runs)

    def _fit_one(
        self,
        combo: tuple[str, ...],
        rows: pd.DataFrame,
        y: np.ndarray,
        weights: np.ndarray | None = None,
    ) -> SubModel | None:
        cols = list(dict.fromkeys(c for s in combo for c in self.columns_[s]))
        counts = pd.Series(y).value_counts()
        if len(counts) < 2:
            log.debug("sub-model %s skipped: %d class(es) in its patches", combo, len(counts))
            return None
        X = rows[cols].to_numpy(dtype=np.float64)
        kw = {} if weights is None else {"sample_weight": weights}
        calib = None
        with warnings.catch_warnings(), sklearn.config_context(enable_metadata_routing=True):
            warnings.simplefilter("ignore", category=UserWarning)
            pipe = make_svm_pipeline(self.C, self.class_weight, weighted=weights is not None)
            if int(counts.min()) >= MIN_PER_CLASS_FOR_SCORES:
                calib = _calibrator(pipe, self.random_state).fit(X, y, **kw)
                pipe = calib.calibrated_classifiers_[0].estimator
            else:
                pipe.fit(X, y, **kw)
        return SubModel(combo, cols, pipe, calib, [str(c) for c in pipe.classes_], len(y))

    def _folds(self, y: np.ndarray, runs: np.ndarray) -> list | None:
        """The stacking's folds, grouped by run; None unless every class has
        :data:`MIN_RUNS_PER_CLASS_FOR_STACK` runs (folds within a run cannot tell which
        modality transfers to a new run: on the demo's one run per class they preferred the
        set that transfers worst)."""
        per_class = pd.Series(runs).groupby(pd.Series(y)).nunique()
        if int(per_class.min()) < MIN_RUNS_PER_CLASS_FOR_STACK:
            return None
        n = min(self.n_splits, len(set(runs)))
        cv = StratifiedGroupKFold(n, shuffle=True, random_state=self.random_state)
        return list(cv.split(np.zeros(len(y)), y, groups=runs))

    def _fit_stack(
        self, combo: tuple[str, ...], rows: pd.DataFrame, y: np.ndarray, runs: np.ndarray
    ) -> Stack | None:
        """The stack of ``combo`` (module docstring) on its patches ``rows``, or None when
        they are too few to cross-validate (the joint sub-model then classifies alone)."""
        members = [(s,) for s in combo if self._sub((s,)) is not None] + [combo]
        if len(members) < 2 or int(pd.Series(y).value_counts().min()) < 2:
            return None
        folds, protocol = self._folds(y, runs), "grouped"
        if folds is None:
            log.info(
                "%s: a class has fewer than %d runs, too few for a grouped CV to weigh the "
                "sets by: the joint SVM classifies (fusion concat)",
                spec_name(combo),
                MIN_RUNS_PER_CLASS_FOR_STACK,
            )
            return None
        classes = self.classes_
        w_all = self._weights(y, runs)
        Z = np.zeros((len(y), len(members) * len(classes)))
        folds = [(tr, te) for tr, te in folds if len(set(y[tr])) >= 2]
        done = np.zeros(len(y), bool)
        for _, te in folds:
            done[te] = True
        if not done.any():
            return None
        for tr, te in folds:
            for m, combo_m in enumerate(members):
                cols = self._sub(combo_m).columns
                X = rows[cols].to_numpy(np.float64)
                w = self._weights(y[tr], runs[tr])
                kw = {} if w is None else {"sample_weight": w}
                with (
                    warnings.catch_warnings(),
                    sklearn.config_context(enable_metadata_routing=True),
                ):
                    warnings.simplefilter("ignore", category=UserWarning)
                    pipe = make_svm_pipeline(self.C, self.class_weight, weighted=w is not None)
                    pipe.fit(X[tr], y[tr], **kw)
                Z[te, m * len(classes) : (m + 1) * len(classes)] = _decision(pipe, X[te], classes)
        k = len(classes)
        w_done = None if w_all is None else w_all[done]
        right: dict[str, np.ndarray] = {}
        for m, combo_m in enumerate(members):
            pred = np.asarray(classes, object)[Z[done, m * k : (m + 1) * k].argmax(axis=1)]
            right[spec_name(combo_m)] = pred == y[done]
        # the stacker's own out-of-fold accuracy, on the same folds (nested)
        pred = np.empty(len(y), object)
        for tr, te in folds:
            tr = tr[done[tr]]
            lr = self._stacker().fit(Z[tr], y[tr], **_sw(w_all, tr))
            pred[te] = lr.predict(Z[te])
        right["stack"] = pred[done] == y[done]
        acc = {n: float(np.average(r, weights=w_done)) for n, r in right.items()}
        chosen = _significantly_better(right, spec_name(combo), runs[done])
        stacker = None
        if chosen == "stack":
            fit_rows = np.flatnonzero(done)
            stacker = self._stacker().fit(Z[fit_rows], y[fit_rows], **_sw(w_all, fit_rows))
        log.info(
            "%s: %s out-of-fold accuracy %s; classified by %s",
            spec_name(combo),
            protocol,
            ", ".join(f"{n} {100 * a:.1f} %" for n, a in acc.items()),
            {"stack": "the stack", spec_name(combo): "the joint SVM"}.get(
                chosen, f"{chosen} alone"
            ),
        )
        return Stack(members, stacker, chosen, acc, protocol)

    def _fit_pool(
        self, combo: tuple[str, ...], rows: pd.DataFrame, y: np.ndarray, runs: np.ndarray
    ) -> Pool | None:
        """The late fusion of ``combo`` (:class:`Pool`) on its patches ``rows``: every member
        refitted, calibration included, on the training side of each grouped-by-run fold and
        its probabilities taken on the other side; the weights from those
        (:func:`pool_weights`). None (the joint SVM classifies alone) when a class has fewer
        than :data:`MIN_RUNS_PER_CLASS_FOR_POOL` runs."""
        members = [(s,) for s in combo if self._sub((s,)) is not None] + [combo]
        per_class = pd.Series(runs).groupby(pd.Series(y)).nunique()
        judged = per_class[per_class >= MIN_RUNS_PER_CLASS_FOR_POOL]
        if len(members) < 2 or len(judged) < 2:
            log.info(
                "%s: fewer than two classes have %d runs, too few to weigh the sets by a "
                "grouped CV: the joint SVM classifies",
                spec_name(combo),
                MIN_RUNS_PER_CLASS_FOR_POOL,
            )
            return None
        # classes with one run stay on the training side of every fold, unjudged
        ev = np.flatnonzero(np.isin(y, judged.index.to_numpy()))
        always = np.flatnonzero(~np.isin(y, judged.index.to_numpy()))
        n = min(self.n_splits, int(judged.min()))
        cv = StratifiedGroupKFold(n, shuffle=True, random_state=self.random_state)
        folds = [
            (np.sort(np.r_[ev[tr], always]), ev[te])
            for tr, te in cv.split(np.zeros(len(ev)), y[ev], groups=runs[ev])
        ]
        classes = self.classes_
        logp = np.stack([self._oof_log_proba(m, rows, y, runs, folds) for m in members])
        y_idx = np.array([classes.index(c) for c in y[ev]])
        w_ev = self._weights(y[ev], runs[ev])
        weights, acc, loss = pool_weights(logp[:, ev], y_idx, w_ev)
        names = [spec_name(m) for m in members]
        acc = {names[int(k)] if k != "pool" else k: v for k, v in acc.items()}
        loss = {names[int(k)] if k != "pool" else k: v for k, v in loss.items()}
        log.info(
            "%s: late fusion, weights %s; grouped out-of-fold accuracy %s",
            spec_name(combo),
            ", ".join(f"{nm} {wt:.1f}" for nm, wt in zip(names, weights, strict=True)),
            ", ".join(f"{nm} {100 * a:.1f} %" for nm, a in acc.items()),
        )
        return Pool(members, [float(v) for v in weights], acc, loss, "grouped")

    def _oof_log_proba(
        self,
        combo: tuple[str, ...],
        rows: pd.DataFrame,
        y: np.ndarray,
        runs: np.ndarray,
        folds: list[tuple[np.ndarray, np.ndarray]],
    ) -> np.ndarray:
        """(N, K) out-of-fold log-probabilities of the sub-model of ``combo`` on ``rows``,
        refitted (calibration included) on each fold's training side; uniform where no fold
        predicts."""
        k = len(self.classes_)
        out = np.full((len(y), k), np.log(1.0 / k))
        for tr, te in folds:
            if len(set(y[tr])) < 2:
                continue
            sub = self._fit_one(combo, rows.iloc[tr], y[tr], self._weights(y[tr], runs[tr]))
            out[te] = _floored_log(self._predict_sub(sub, rows.iloc[te])[1])
        return out

    def _sub(self, combo: tuple[str, ...]) -> SubModel | None:
        return self.submodels_.get(combo) or getattr(self, "members_", {}).get(combo)

    def _stacker(self) -> LogisticRegression:
        return LogisticRegression(C=1.0, solver="newton-cholesky", max_iter=200)

    # ---------------------------------------------------------------- prediction
    def check_table(self, table: pd.DataFrame) -> list[tuple[str, ...]]:
        """The feature sets of the model that ``table`` has columns for.

        Raises:
            ClassifierError: the model is not fitted; the table has none of its sets, or part
                of a set only (the data were extracted differently: name what is missing);
                or, with the ``drop`` policy, lacks any set.
        """
        if not self.is_fitted:
            raise ClassifierError("the classifier is not trained; call fit() or load a model")
        present, absent = [], []
        for s in self.sets:
            cols = self.columns_[s]
            missing = [c for c in cols if c not in table.columns]
            if not missing:
                present.append(s)
            elif len(missing) == len(cols):
                absent.append(s)
            else:
                raise ClassifierError(
                    f"the model's {s!r} features do not match the data: it lacks "
                    f"{', '.join(missing[:5])}{', ...' if len(missing) > 5 else ''}; extract "
                    "features with the settings the model was trained with, or retrain"
                )
        if not present or (absent and self.flagged == "drop"):
            raise ClassifierError(
                f"the data lack the model's feature set(s) {', '.join(absent)} (the model uses "
                f"{self.features}; their columns are absent): extract them, or train a model on "
                "the sets the data have"
            )
        if absent:
            log.warning("data have no %s features: routing to sub-models", ", ".join(absent))
        return present

    def predict(self, table: pd.DataFrame) -> pd.DataFrame:
        """Label and class scores for every row of ``table`` (same index):
        ``predicted_label`` (None when no sub-model applies), ``predicted_by`` (the feature
        sets of the sub-model used, e.g. ``"proprio"``; ``""`` when none) and one
        ``score_<class>`` column per class (calibrated probabilities summing to 1; NaN when
        unclassified). With ``reject_below``, a patch whose predicted class scores under it
        is labelled :data:`UNKNOWN` (its scores are kept).

        Raises:
            ClassifierError: see :meth:`check_table`.
        """
        present = self.check_table(table)
        n = len(table)
        avail = {s: set_available(table, s, self.columns_[s]) for s in present}
        label = np.full(n, None, dtype=object)
        used = np.full(n, "", dtype=object)
        scores = np.full((n, len(self.classes_)), np.nan)
        todo = np.ones(n, dtype=bool)
        for combo, sub in self.submodels_.items():
            if not all(s in avail for s in combo):
                continue
            rows = todo & np.logical_and.reduce([avail[s] for s in combo])
            if not rows.any():
                continue
            label[rows], scores[rows] = self._predict_combo(combo, table.loc[rows])
            used[rows] = sub.name
            todo &= ~rows
        thr = getattr(self, "reject_below", None)
        if thr is not None:
            done = np.flatnonzero(label != None)  # noqa: E711 (an object array)
            idx = np.array([self.classes_.index(c) for c in label[done]], dtype=np.int64)
            p = scores[done, idx] if done.size else np.zeros(0)
            label[done[p < thr]] = UNKNOWN
        out = pd.DataFrame(
            {
                "predicted_label": pd.Series(label, dtype=object, index=table.index),
                "predicted_by": pd.Series(used, dtype=object, index=table.index),
            }
        )
        for k, c in enumerate(self.classes_):
            out[f"score_{c}"] = scores[:, k]
        return out

    def _predict_combo(
        self, combo: tuple[str, ...], rows: pd.DataFrame
    ) -> tuple[np.ndarray, np.ndarray]:
        """Labels (object) and class scores (n, C) of ``rows`` (which have every set of
        ``combo``) by the combination's stack when it has one, else its sub-model."""
        pool = getattr(self, "pools_", {}).get(combo)
        if pool is not None:
            live = [(m, w) for m, w in zip(pool.members, pool.weights, strict=True) if w > 0]
            if len(live) == 1 and live[0][1] == 1.0:  # one member alone: its own vote
                return self._predict_sub(self._sub(live[0][0]), rows)
            logp = [_floored_log(self._predict_sub(self._sub(m), rows)[1]) for m, _ in live]
            p = np.exp(pooled_log_proba(np.stack(logp), np.array([w for _, w in live])))
            return np.asarray(self.classes_, object)[p.argmax(axis=1)], p
        stack = getattr(self, "stacks_", {}).get(combo)
        if stack is not None and stack.chosen != "stack":
            combo = next(m for m in stack.members if spec_name(m) == stack.chosen)
        elif stack is not None:
            subs = [self._sub(m) for m in stack.members]
            Z = np.concatenate(
                [
                    _decision(m.pipeline, rows[m.columns].to_numpy(np.float64), self.classes_)
                    for m in subs
                ],
                axis=1,
            )
            p = np.zeros((len(rows), len(self.classes_)))
            own = [str(c) for c in stack.stacker.classes_]
            p[:, [self.classes_.index(c) for c in own]] = stack.stacker.predict_proba(Z)
            return np.asarray(self.classes_, object)[p.argmax(axis=1)], p
        return self._predict_sub(self._sub(combo), rows)

    def _predict_sub(self, sub: SubModel, rows: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
        X = rows[sub.columns].to_numpy(dtype=np.float64)
        label = sub.pipeline.predict(X).astype(str).astype(object)
        return label, self._scores(sub, X, label)

    def _scores(self, sub: SubModel, X: np.ndarray, pred: np.ndarray) -> np.ndarray:
        out = np.zeros((len(X), len(self.classes_)))
        idx = [self.classes_.index(c) for c in sub.classes]
        if sub.calibrator is not None:
            out[:, idx] = sub.calibrator.predict_proba(X)
        else:  # too few patches to calibrate: the vote, as a one-hot score
            for k, c in enumerate(self.classes_):
                out[:, k] = pred == c
        return out

    def __repr__(self) -> str:
        state = f"{len(self.submodels_)} sub-models" if self.is_fitted else "not fitted"
        return (
            f"TerrainClassifier({self.features!r}, C={self.C}, flagged={self.flagged!r}, {state})"
        )
