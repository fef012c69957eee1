"""The analytic answer: for candidate sets, the ARR classes ``jfdi table`` reports with those
sensors installed, and the minimal sets that reach what every candidate together reaches.

Each set examined is derived (:func:`jfdi.derive_arrs`, the relations realised and their
cancellations by the derivation). The derivations are bounded by :data:`MAX_SETS`: within it
the search is exhaustive, beyond it complete up to a size and then a descent
(:func:`search`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

from .._bondgraph.arrs import derive_arrs
from .._bondgraph.graph import BondGraph
from .._bondgraph.signatures import arr_cancellations
from .._errors import JfdiInputError, ModelError
from .candidates import Candidate, with_sensors

# Candidate sets derived per placement (each an ARR derivation, about a second on the DC
# motor): deterministic, like the derivation's own budget.
MAX_SETS = 256


@dataclasses.dataclass(frozen=True)
class SetResult:
    """One candidate set's analytic answer: ``sensors`` (candidate names, in candidate
    order), ``cost``, the ARR ``classes`` (parameters with equal ARR signatures; those in no
    ARR one group), the ``detectable`` parameters (in some ARR), ``cancellations``
    {parameter: why it drops from relations its equations hold} and ``problem`` (the
    derivation's refusal, or ``None``)."""

    sensors: tuple[str, ...]
    cost: float
    classes: tuple[frozenset[str], ...]
    detectable: frozenset[str]
    cancellations: dict[str, str]
    problem: str | None = None

    def to_json(self) -> dict:
        out = {
            "sensors": list(self.sensors),
            "cost": self.cost,
            "classes": [sorted(c) for c in self.classes],
            "detectable": sorted(self.detectable),
            "cancellations": dict(sorted(self.cancellations.items())),
        }
        if self.problem is not None:
            out["problem"] = self.problem
        return out


def evaluate(graph: BondGraph, sensors: list[Candidate]) -> SetResult:
    """The ARR classes of ``graph`` with ``sensors`` installed."""
    names = tuple(c.name for c in sensors)
    cost = math.fsum(c.cost for c in sensors)
    params = frozenset(p for p, e in graph.elements.items() if e.value is not None)
    try:
        arrset = derive_arrs(with_sensors(graph, sensors))
    except ModelError as e:  # the derivation's own budget: this set is not realised
        return SetResult(names, cost, (params,), frozenset(), {}, problem=str(e))
    detectable = frozenset().union(*(a.parameters for a in arrset.arrs))
    classes = arrset.classes if arrset.arrs else (params,)
    return SetResult(names, cost, tuple(classes), detectable, arr_cancellations(arrset))


def _refines(fine, coarse) -> bool:
    """Every class of ``fine`` lies inside one class of ``coarse``."""
    return all(any(c <= d for d in coarse) for c in fine)


@dataclasses.dataclass(frozen=True)
class Search:
    """``best``: every candidate installed; ``isolation``/``detection``: the minimal sets
    reaching its classes/its detectable parameters (by size, then cost); ``examined``: the
    sets derived; ``complete_to``: the largest size searched completely; ``method``:
    ``"exhaustive"`` or ``"descent"`` (see :func:`search`)."""

    best: SetResult
    isolation: tuple[SetResult, ...]
    detection: tuple[SetResult, ...]
    examined: int
    max_sensors: int
    complete_to: int = 0
    method: str = "exhaustive"


def count_sets(n: int, k: int) -> int:
    """Sets of 0..k of n candidates (with the all-candidates set)."""
    return sum(math.comb(n, i) for i in range(min(n, k) + 1)) + (1 if k < n else 0)


class _Sets:
    """The search's state: what is derived (each set once), what was found."""

    def __init__(self, graph: BondGraph, candidates: list[Candidate]):
        self.graph, self.candidates = graph, candidates
        self.best = evaluate(graph, candidates)
        self.examined = 1
        self.isolation: list[SetResult] = []
        self.detection: list[SetResult] = []

    def get(self, chosen) -> SetResult:
        if len(chosen) == len(self.candidates):
            return self.best
        self.examined += 1
        return evaluate(self.graph, list(chosen))

    def reaches(self, got: SetResult) -> tuple[bool, bool]:
        """(detection, isolation): whether ``got`` reaches the best of each."""
        det = got.problem is None and got.detectable >= self.best.detectable
        return det, det and _refines(got.classes, self.best.classes)

    def consider(self, chosen) -> None:
        names = {c.name for c in chosen}
        if any(set(m.sensors) <= names for m in self.isolation):
            return  # a superset of a sufficient set is not minimal
        got = self.get(chosen)
        det, iso = self.reaches(got)
        if det and not any(set(m.sensors) <= names for m in self.detection):
            self.detection.append(got)
        if iso:
            self.isolation.append(got)

    def descend(self, which: int, k: int) -> None:
        """From every candidate installed, drop one sensor at a time (the dearest first)
        while the rest still reaches the best answer (``which``: 0 detection, 1 isolation):
        a set none of whose sensors can be dropped, at most ``n`` derivations."""
        found = (self.detection, self.isolation)[which]
        if found:
            return
        current, kept = list(self.candidates), self.best
        for c in sorted(self.candidates, key=lambda c: (-c.cost, c.name)):
            trial = [x for x in current if x is not c]
            got = self.get(trial)
            if self.reaches(got)[which]:
                current, kept = trial, got
        if len(current) <= k:
            found.append(kept)


def search(
    graph: BondGraph, candidates: list[Candidate], max_sensors: int | None, source: str
) -> Search:
    """The minimal candidate sets.

    Where every set of at most ``max_sensors`` fits the budget :data:`MAX_SETS`, the search
    is exhaustive: all of them, by size, then cost, supersets of a set already reaching the
    best isolation skipped. Otherwise every size that fits the budget is searched completely
    (``complete_to``); where that finds no set reaching the best answer, a descent from every
    candidate installed (dropping one sensor at a time, the dearest first, while the rest
    still reaches it) gives one set from which no sensor can be dropped (``method``
    "descent"): minimal, but not necessarily the cheapest, nor the only one.
    """
    n = len(candidates)
    k = n if max_sensors is None else min(max_sensors, n)
    exhaustive = count_sets(n, k) <= MAX_SETS
    if not exhaustive and 2 * n + 1 > MAX_SETS:
        raise JfdiInputError(
            f"{source}: {n} candidates: even a descent needs {2 * n + 1} derivations, over the "
            f"placement budget of {MAX_SETS}; give fewer candidates"
        )
    work = _Sets(graph, candidates)
    if work.best.problem is not None:
        raise JfdiInputError(f"{source}: with every candidate installed: {work.best.problem}")
    complete = -1
    for size in range(k + 1):
        sets = sorted(
            itertools.combinations(candidates, size),
            key=lambda s: (math.fsum(c.cost for c in s), [c.name for c in s]),
        )
        if not exhaustive and work.examined + len(sets) > MAX_SETS - 2 * n:
            break  # keep 2n derivations for the descents
        for chosen in sets:
            work.consider(chosen)
        complete = size
    if not exhaustive:
        work.descend(1, k)
        work.descend(0, k)
    method = "exhaustive" if exhaustive else "descent"
    return Search(
        work.best,
        tuple(work.isolation),
        tuple(work.detection),
        work.examined,
        k,
        complete,
        method,
    )
