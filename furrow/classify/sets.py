"""Feature-set selection by name: ``colour``, ``geometric``, ``proprio``, their ``*_ext``
extensions, ``proprio_dist`` (vibration per metre), ``all`` and any ``+`` combination
(``colour+proprio``, ``geometric+proprio_ext``)."""

from __future__ import annotations

from itertools import combinations

from furrow.errors import ClassifierError
from furrow.features.table import FEATURE_SETS

__all__ = ["ALL_SETS", "parse_feature_sets", "set_combinations", "spec_name"]

ALL_SETS = ("colour", "geometric", "proprio")
"""What ``all`` means: the paper's three sets (its ablation's last row)."""


def parse_feature_sets(spec: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """The feature sets named by ``spec`` (``"colour+proprio"``, ``"all"``, or a list), in
    canonical order, deduplicated; a set is dropped when another named set holds all its
    columns (``proprio+proprio_ext`` is ``proprio_ext``, ``proprio+proprio_dist`` is
    ``proprio_dist``).

    Raises:
        ClassifierError: an unknown name, or an empty spec.
    """
    parts = spec.split("+") if isinstance(spec, str) else list(spec)
    names: list[str] = []
    for raw in parts:
        p = raw.strip().lower().replace("color", "colour")
        if p == "geometry":
            p = "geometric"
        if not p:
            continue
        if p == "all":
            names += list(ALL_SETS)
        elif p in FEATURE_SETS:
            names.append(p)
        else:
            known = ", ".join([*FEATURE_SETS, "all"])
            raise ClassifierError(
                f"unknown feature set {raw.strip()!r} in {spec!r}; known: {known}"
            )
    if not names:
        raise ClassifierError(f"no feature set in {spec!r}; name one of {', '.join(FEATURE_SETS)}")
    chosen = set(names)
    for n in list(chosen):
        cols = set(FEATURE_SETS[n])
        if any(m != n and cols < set(FEATURE_SETS[m]) for m in chosen):
            chosen.discard(n)
    return tuple(n for n in FEATURE_SETS if n in chosen)


def spec_name(sets: tuple[str, ...] | list[str]) -> str:
    """``("colour", "proprio")`` -> ``"colour+proprio"``."""
    return "+".join(sets)


def set_combinations(sets: tuple[str, ...]) -> list[tuple[str, ...]]:
    """Every non-empty sub-combination of ``sets``, largest first (the sub-models a patch
    missing some modality is routed to)."""
    out: list[tuple[str, ...]] = []
    for k in range(len(sets), 0, -1):
        out += list(combinations(sets, k))
    return out
