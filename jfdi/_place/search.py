"""The analytic answer: for candidate sets, the ARR classes ``jfdi table`` reports with those
sensors installed, and the minimal sets that reach what every candidate together reaches.

The search is exhaustive: every set of at most ``max_sensors`` candidates, by size, then cost,
is derived (:func:`jfdi.derive_arrs`, the relations realised and their cancellations by the
derivation), except supersets of a set already found to reach the best isolation (they cannot
be minimal). The derivations are bounded by :data:`MAX_SETS`; a search that would need more is
refused up front with the count, before anything is derived.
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
    sets derived."""

    best: SetResult
    isolation: tuple[SetResult, ...]
    detection: tuple[SetResult, ...]
    examined: int
    max_sensors: int


def count_sets(n: int, k: int) -> int:
    """Sets of 0..k of n candidates (with the all-candidates set)."""
    return sum(math.comb(n, i) for i in range(min(n, k) + 1)) + (1 if k < n else 0)


def search(
    graph: BondGraph, candidates: list[Candidate], max_sensors: int | None, source: str
) -> Search:
    """Every minimal candidate set (see the module docstring)."""
    n = len(candidates)
    k = n if max_sensors is None else min(max_sensors, n)
    need = count_sets(n, k)
    if need > MAX_SETS:
        raise JfdiInputError(
            f"{source}: {n} candidates up to {k} sensors are {need} sets to derive, over "
            f"the placement budget of {MAX_SETS}; give --max-sensors or fewer candidates"
        )
    best = evaluate(graph, candidates)
    if best.problem is not None:
        raise JfdiInputError(f"{source}: with every candidate installed: {best.problem}")
    examined = 1
    isolation: list[SetResult] = []
    detection: list[SetResult] = []
    for size in range(k + 1):
        sets = sorted(
            itertools.combinations(candidates, size),
            key=lambda s: (math.fsum(c.cost for c in s), [c.name for c in s]),
        )
        for chosen in sets:
            names = {c.name for c in chosen}
            if any(set(m.sensors) <= names for m in isolation):
                continue  # a superset of a sufficient set is not minimal
            got = best if size == n else evaluate(graph, list(chosen))
            examined += size != n
            if got.problem is not None or not got.detectable >= best.detectable:
                continue
            if not any(set(m.sensors) <= names for m in detection):
                detection.append(got)
            if _refines(got.classes, best.classes):
                isolation.append(got)
    return Search(best, tuple(isolation), tuple(detection), examined, k)
