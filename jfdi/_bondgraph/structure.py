"""The structural model of a bond graph with detectors: its relations as equations, the
variables each involves, and its minimal structurally overdetermined (MSO) subsets.

Every element, junction and detector gives its relations (``expr = 0``, sympy) in the bond
variables: a 1-junction's common flow, a 0-junction's common effort, the other bond variables,
each storage's state x and rate dx, the sources' values u and the detectors' readings y (the
last two known). A storage's rate and state are linked by a differential constraint dx = d/dt x,
which an ARR may use either way (integral or derivative causality: "mixed causality").

MSO sets (Krysander, Åslund & Nyberg 2008) are the minimal equation sets with one more
equation than unknowns: each gives one analytical redundancy relation, and together they
isolate as much as the structure allows. Found here by the basic recursive algorithm on the
Dulmage–Mendelsohn overdetermined part (the models are small).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import sympy as sp

from . import symbols as S
from .elements import DETECTORS, JUNCTIONS, SOURCES, STORAGES

if TYPE_CHECKING:
    from .graph import BondGraph


@dataclasses.dataclass(frozen=True)
class Equation:
    """One relation: ``expr = 0`` (``None`` for a differential constraint ``pair``)."""

    name: str
    kind: str  # "junction", "element", "sensor" or "differential"
    element: str  # the element, junction or detector it comes from
    expr: sp.Expr | None
    unknowns: frozenset
    params: frozenset[str]
    pair: tuple | None = None  # (x, dx) of a differential constraint


@dataclasses.dataclass(frozen=True)
class StructuralModel:
    """A bond graph's equations and its symbols.

    ``inputs``/``readings``: source / detector name → symbol (known signals); ``params``:
    parameter name → symbol; ``states``: state name → (x, dx) symbols; ``meaning``: each
    unknown symbol → ``("e" | "f", power bond index)``, ``("x", state)`` or ``("dx", state)``
    (what it stands for, to evaluate it on the model).
    """

    equations: tuple[Equation, ...]
    inputs: dict[str, sp.Symbol]
    readings: dict[str, sp.Symbol]
    params: dict[str, sp.Symbol]
    states: dict[str, tuple[sp.Symbol, sp.Symbol]]
    meaning: dict[sp.Symbol, tuple]

    def index(self, name: str) -> int:
        return next(i for i, e in enumerate(self.equations) if e.name == name)


class _Merge:
    """Union–find over symbols: the identities of junctions, sources and storages (a
    1-junction's bonds share one flow, …). Known symbols and named ones win."""

    def __init__(self):
        self.parent: dict = {}
        self.rank: dict = {}

    def add(self, s, rank):
        self.parent.setdefault(s, s)
        self.rank[s] = min(rank, self.rank.get(s, rank))

    def find(self, s):
        while self.parent[s] != s:
            self.parent[s] = self.parent[self.parent[s]]
            s = self.parent[s]
        return s

    def union(self, a, b):
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return
        if (self.rank[rb], str(rb)) < (self.rank[ra], str(ra)):
            ra, rb = rb, ra
        self.parent[rb] = ra


def structural_model(bg: BondGraph) -> StructuralModel:
    """The equations of ``bg`` (with its detectors), identities merged away."""
    power = [b for b in bg.bonds if not ({b.source, b.target} & set(bg.detectors))]
    index = {b.index: i for i, b in enumerate(power)}
    bonds_of = {n: [b for b in power if n in (b.source, b.target)] for n in bg.elements}
    m = _Merge()
    e = {b.index: S.symbol(S.EFFORT, index[b.index]) for b in power}
    f = {b.index: S.symbol(S.FLOW, index[b.index]) for b in power}
    meaning = {}
    for b in power:
        m.add(e[b.index], 4)
        m.add(f[b.index], 4)
        meaning[e[b.index]] = ("e", index[b.index])
        meaning[f[b.index]] = ("f", index[b.index])
    inputs, readings, params, states = {}, {}, {}, {}
    for n, el in bg.elements.items():
        if el.value is not None:
            params[n] = S.symbol(S.PARAMETER, n, positive=el.type not in ("TF", "GY"))
        if el.type in SOURCES:
            inputs[n] = S.symbol(S.INPUT, n)
            m.add(inputs[n], 0)
            (b,) = bonds_of[n]
            m.union(inputs[n], e[b.index] if el.type == "Se" else f[b.index])
        elif el.type in STORAGES:
            x, dx = S.symbol(S.STATE, el.state), S.symbol(S.RATE, el.state)
            m.add(x, 1)
            m.add(dx, 1)
            meaning[x], meaning[dx] = ("x", el.state), ("dx", el.state)
            states[el.state] = (x, dx)
            (b,) = bonds_of[n]
            m.union(dx, e[b.index] if el.type == "I" else f[b.index])
        elif el.type in DETECTORS:
            readings[n] = S.symbol(S.READING, n)
        elif el.type in JUNCTIONS:
            common = f if el.type == "1" else e
            c = S.symbol(S.JUNCTION_FLOW if el.type == "1" else S.JUNCTION_EFFORT, n)
            m.add(c, 2)
            for b in bonds_of[n]:
                m.union(c, common[b.index])
            meaning[c] = meaning[common[bonds_of[n][0].index]]

    def s(sym):
        return m.find(sym)

    eqs: list[Equation] = []
    known = set(inputs.values()) | set(readings.values())

    def add(name, kind, element, expr, ps=()):
        expr = expr.subs({v: s(v) for v in expr.free_symbols if v in m.parent})
        unknowns = frozenset(v for v in expr.free_symbols if v in m.parent and v not in known)
        eqs.append(Equation(name, kind, element, expr, unknowns, frozenset(ps)))

    for n, el in bg.elements.items():
        bs = bonds_of[n]
        if el.type in STORAGES:
            x, dx = states[el.state]
            (b,) = bs
            co = f[b.index] if el.type == "I" else e[b.index]
            add(n, "element", n, x - params[n] * co, [n])
            eqs.append(
                Equation(
                    f"d/dt {el.state}",
                    "differential",
                    n,
                    None,
                    frozenset({x, s(dx)}),
                    frozenset(),
                    (x, s(dx)),
                )
            )
        elif el.type == "R":
            (b,) = bs
            add(n, "element", n, e[b.index] - params[n] * f[b.index], [n])
        elif el.type in ("TF", "GY"):
            b1 = next(b for b in bs if b.target == n)
            b2 = next(b for b in bs if b.source == n)
            mod = params[n]
            if el.modulated_by is not None:
                mod = mod * states[el.modulated_by][0]
            if el.type == "TF":
                add(f"{n}.e", "element", n, e[b1.index] - mod * e[b2.index], [n])
                add(f"{n}.f", "element", n, f[b2.index] - mod * f[b1.index], [n])
            else:
                add(f"{n}.1", "element", n, e[b1.index] - mod * f[b2.index], [n])
                add(f"{n}.2", "element", n, e[b2.index] - mod * f[b1.index], [n])
        elif el.type in JUNCTIONS:
            summed = e if el.type == "1" else f
            total = sum((summed[b.index] if b.target == n else -summed[b.index]) for b in bs)
            add(n, "junction", n, sp.expand(total))
    ctx = (bonds_of, e, f, m, meaning, readings, params, states)
    _sensor_equations(bg, ctx, s, eqs, add)
    return StructuralModel(tuple(eqs), inputs, readings, params, states, _merged(meaning, s))


def _sensor_equations(bg: BondGraph, ctx, s, eqs: list, add) -> None:
    """Each detector's equation (reading = its junction's common variable, or that
    variable's rate with a differential constraint and the differentiated relation of the
    storage whose co-energy it is)."""
    bonds_of, e, f, m, meaning, readings, params, states = ctx
    derivative_of: dict = {}
    for n, el in bg.detectors.items():
        junction, _ = bg.detector_site(n)
        (b0, *_) = bonds_of[junction]
        var = s(f[b0.index] if bg.elements[junction].type == "1" else e[b0.index])
        if getattr(el, "derivative", False):
            if var not in derivative_of:
                dv = S.symbol(S.READ_RATE, var.name)
                m.add(dv, 3)
                meaning[dv] = ("d",) + meaning.get(var, ("?",))
                derivative_of[var] = dv
                eqs.append(
                    Equation(
                        f"d/dt {S.display(var)}",
                        "differential",
                        junction,
                        None,
                        frozenset({var, dv}),
                        frozenset(),
                        (var, dv),
                    )
                )
                # The storage whose co-energy the detector reads, differentiated: its rate
                # is θ times the reading (an accelerometer on a mass reads ṗ/m), so the
                # junction ARR can use the reading without integrating it.
                for b in bonds_of[junction]:
                    st = bg.elements[b.target if b.source == junction else b.source]
                    if st.type == ("I" if bg.elements[junction].type == "1" else "C"):
                        x, dx = states[st.state]
                        add(
                            f"d/dt {st.name}",
                            "element",
                            st.name,
                            s(dx) - params[st.name] * dv,
                            [st.name],
                        )
            var = derivative_of[var]
        add(n, "sensor", n, readings[n] - var)


def _merged(meaning: dict, find) -> dict:
    """Each merged symbol stands for what its representative stood for, or any member did."""
    out = {k: v for k, v in meaning.items() if find(k) == k}
    for k, v in meaning.items():
        out.setdefault(find(k), v)
    return out


# -- MSO sets ---------------------------------------------------------------------------


def _matching(eqs, inc):
    """A maximum matching equation → unknown (augmenting paths; the models are small)."""
    var_of: dict = {}
    eq_of: dict = {}

    def augment(q, seen):
        for v in inc[q]:
            if v in seen:
                continue
            seen.add(v)
            if v not in eq_of or augment(eq_of[v], seen):
                eq_of[v] = q
                var_of[q] = v
                return True
        return False

    for q in sorted(eqs):
        augment(q, set())
    return var_of, eq_of


def overdetermined(eqs, inc) -> frozenset[int]:
    """The structurally overdetermined part M⁺ of ``eqs`` (Dulmage–Mendelsohn): the
    equations reachable from an unmatched one by alternating paths."""
    var_of, eq_of = _matching(eqs, inc)
    free = [q for q in eqs if q not in var_of]
    seen, stack = set(free), list(free)
    while stack:
        for v in inc[stack.pop()]:
            q = eq_of.get(v)
            if q is not None and q not in seen:
                seen.add(q)
                stack.append(q)
    return frozenset(seen)


def redundancy(eqs, inc) -> int:
    return len(eqs) - len(set().union(*(inc[q] for q in eqs))) if eqs else 0


def mso_sets(sm: StructuralModel) -> list[frozenset[int]]:
    """Every MSO set of ``sm`` (equation indices), smallest first."""
    inc = {i: eq.unknowns for i, eq in enumerate(sm.equations)}
    top = overdetermined(frozenset(inc), inc)
    found: set[frozenset[int]] = set()
    seen: set[frozenset[int]] = set()

    def visit(part):
        if not part or part in seen:
            return
        seen.add(part)
        if redundancy(part, inc) == 1:
            found.add(part)
            return
        for q in sorted(part):
            visit(overdetermined(part - {q}, inc))

    visit(top)
    return sorted(found, key=lambda s: (len(s), sorted(s)))
