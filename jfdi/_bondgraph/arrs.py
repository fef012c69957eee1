"""Analytical redundancy relations (ARRs) of a bond graph with detectors.

Each MSO set of the structural model (``structure.py``) is realised as one ARR: one of its
equations (the residual equation: a junction's sum where it has one) is evaluated with every
unknown of the others solved for, in sequence, from the detectors' readings, the sources and
the nominal parameters. A storage's state is either *derived* (solved algebraically, its rate
the time derivative of that solution: derivative causality) or *integrated* (its rate solved,
the state integrated from the model's initial value: integral causality, the way an
unmeasured field flux follows from its own circuit); the realisation with the fewest
integrated states that works is used (mixed causality).

The residual is then written for the time loop: r = g + Σ c_q·dq/dt over the known signals q.
A derivative whose coefficient depends on its own signal only integrates exactly,
∫ c(q)·dq/dt dt = ΔC(q), so the windowed residual ∫_{t_s}^t r dτ = ∫ g dτ + ΔΦ needs no
differentiation of noisy readings (the state residuals' integral form). A derivative that
does not integrate away is a *smoothed* derivative of the reading (a first-order filter,
see ``jfdi._residuals.arr``); an input's derivative is the source's own.

For each detector the ARR of its junction is the realisation of the smallest MSO that holds
the detector and its junction's sum, with that sum as the residual equation; further ARRs
(named after the detectors they combine) are added while they improve isolability, until the
set isolates what the set of every MSO does.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import random

import sympy as sp

from .._errors import ModelError
from .._memo import Memo
from . import symbols as S
from .graph import BondGraph, energy_signature
from .structure import StructuralModel, mso_sets, structural_model

D = S.derivative
smoothed = S.smoothed


@dataclasses.dataclass(frozen=True)
class ARR:
    """One analytical redundancy relation, realised.

    The windowed residual is ∫_{t_s}^t ``integrand`` dτ + ``potential``(t) − ``potential``(t_s),
    with each ``states`` entry ``(symbol, rate, shift, meaning)`` an integrated variable
    s = w + shift, w' = rate, from its initial value over the whole horizon.
    ``text`` is the relation in words; ``parameters`` the nominal
    parameters it depends on; ``structural`` the parameters of its MSO's equations."""

    name: str
    equations: tuple[str, ...]
    residual_equation: str
    text: str
    parameters: frozenset[str]
    structural: frozenset[str]
    integrand: sp.Expr
    potential: sp.Expr
    states: tuple[tuple[sp.Symbol, sp.Expr, sp.Expr, tuple], ...]
    smoothed: tuple[str, ...]  # readings whose smoothed derivative it uses
    input_rates: tuple[str, ...]  # sources whose derivative it uses

    @property
    def detectors(self) -> tuple[str, ...]:
        return tuple(sorted(s for s in self.equations if s in self._sensor_names))

    _sensor_names: frozenset = dataclasses.field(default=frozenset(), repr=False)


@dataclasses.dataclass(frozen=True)
class ArrSet:
    """The ARRs of a model: ``arrs`` (junction ARRs in detector order, then the others),
    ``unavailable`` {detector: reason}, ``classes`` (parameters with equal ARR signatures),
    and the structural model they come from."""

    arrs: tuple[ARR, ...]
    unavailable: dict[str, str]
    classes: tuple[frozenset[str], ...]
    parameters: tuple[str, ...]
    model: StructuralModel

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.arrs)

    def signatures(self) -> dict[str, frozenset[str]]:
        """{ARR name: parameters}."""
        return {a.name: a.parameters for a in self.arrs}


# -- realisation ------------------------------------------------------------------------


class BudgetExceeded(Exception):
    """The derivation tried more causalities than :data:`MAX_REALISATIONS`."""


# Causality choices tried per derivation (each a sequence of linear solves): deterministic,
# unlike a time limit. 12 storages and 6 detectors stay well within it (benchmarks/README.md).
MAX_REALISATIONS = 4000
# Up to this many storages in an MSO, every integrate/derive choice is tried; above, a greedy
# descent from "integrate all" (each step derives one more state while that does no worse).
EXHAUSTIVE_STATES = 6


@dataclasses.dataclass
class _Work:
    """What one derivation has done: causalities tried, and the nonlinear blocks met (the
    elements of each algebraic loop that only a nonlinear solve could realise). Handed down
    the derivation, not module state: derivations may run at once in threads (Dask)."""

    tried: int = 0
    nonlinear: list = dataclasses.field(default_factory=list)
    # realize() per (MSO, residual equation): the junction ARRs and the pool ask for the
    # same pairs, each an exhaustive causality search.
    realized: dict = dataclasses.field(default_factory=dict)

    def tick(self):
        self.tried += 1
        if self.tried > MAX_REALISATIONS:
            raise BudgetExceeded


def _branches(constant, coefficient) -> bool:
    """Whether ``coefficient·v + constant = 0`` splits into two branches: with no constant
    term and a coefficient that varies with the signals, it is ``v = 0`` *or*
    ``coefficient = 0``. A state-modulated TF gives it (e = TF·x·e₂ beside x = C·e: x·(1 −
    C·TF·e₂) = 0), and healthy data lie on the second branch while a linear solve takes the
    first. A constant coefficient leaves the one solution ``v = 0``."""
    if sp.expand(constant) != 0:
        return False
    return any(S.split(s)[0] != S.PARAMETER for s in sp.sympify(coefficient).free_symbols)


def _solve_one(x, v, work: _Work):
    """The solution of ``x = 0`` for ``v`` where ``x``'s numerator is linear in ``v`` with
    one branch, else ``None`` (a nonlinear relation or a branch choice: no causal solution
    is taken from it)."""
    a = sp.diff(x, v)
    if not a.has(v):
        if a == 0:
            return None
        num, a_ = x.xreplace({v: 0}), a
    else:
        num, _ = sp.fraction(sp.together(x))
        a_ = sp.diff(num, v)
        if a_ == 0 or a_.has(v):
            work.nonlinear.append((v,))
            return None
        num = num.xreplace({v: 0})
    if _branches(num, a_):
        work.nonlinear.append((v,))
        return None
    return -num / a_


def _solve_block(exprs: list, unknowns: list, work: _Work):
    """A block of equations (an algebraic loop) solved jointly by linear algebra where it is
    linear in its unknowns, else ``None``: a block made bilinear by a modulated TF/GY is
    not handed to ``sympy.solve`` (its Gröbner-basis path does not return in minutes); the
    causality that needs it is not taken, and another may realise the relation."""
    try:
        A, b = sp.linear_eq_to_matrix([sp.expand(x) for x in exprs], unknowns)
    except (sp.PolynomialError, ValueError):
        work.nonlinear.append(tuple(sorted(unknowns, key=str)))
        return None
    if all(sp.expand(c) == 0 for c in b) and _branches(0, A.det()):
        work.nonlinear.append(tuple(sorted(unknowns, key=str)))
        return None  # a homogeneous block: its unknowns are 0 *or* its determinant is
    try:
        return dict(zip(unknowns, A.LUsolve(b), strict=True))
    except (ValueError, ZeroDivisionError):
        return None


def _causal_order(eqs: list, unknowns: set):
    """A causal order of the just-determined system ``eqs`` (Equation list) in
    ``unknowns``: blocks ``[(equations, variables)]`` in solving order (Tarjan's strongly
    connected components of the matched dependency graph); ``None`` without a complete
    matching."""
    from .structure import _matching

    inc = {i: e.unknowns & unknowns for i, e in enumerate(eqs)}
    var_of, eq_of = _matching(list(inc), inc)
    if len(var_of) != len(eqs) or len(eq_of) != len(unknowns):
        return None
    deps = {i: [eq_of[v] for v in inc[i] if v != var_of[i]] for i in inc}
    index, low, on, stack, blocks = {}, {}, set(), [], []

    def strong(i):
        index[i] = low[i] = len(index)
        stack.append(i)
        on.add(i)
        for j in deps[i]:
            if j not in index:
                strong(j)
                low[i] = min(low[i], low[j])
            elif j in on:
                low[i] = min(low[i], index[j])
        if low[i] == index[i]:
            block = []
            while True:
                j = stack.pop()
                on.discard(j)
                block.append(j)
                if j == i:
                    break
            blocks.append(block)

    for i in sorted(inc):
        if i not in index:
            strong(i)
    return [([eqs[i] for i in blk], [var_of[i] for i in blk]) for blk in blocks], deps, var_of


def _solve_sequence(eqs: list, unknowns: set, held: set, derived: set, work: _Work):
    """Solve the just-determined ``eqs`` for ``unknowns`` in causal order. ``None`` when
    structurally singular, not unique, or a ``derived`` state's solution would need a
    ``held`` rate (its derivative would need a derivative of that rate)."""
    order = _causal_order(eqs, unknowns)
    if order is None:
        return None
    blocks, deps, var_of = order
    # Which equations each one depends on, transitively: a derived state must not sit
    # downstream of an equation holding a derived rate.
    pos = {id(e): i for i, e in enumerate(eqs)}
    for x in derived:
        start = [i for i, v in var_of.items() if v == x]
        seen, todo = set(start), list(start)
        while todo:
            for j in deps[todo.pop()]:
                if j not in seen:
                    seen.add(j)
                    todo.append(j)
        if any(eqs[i].expr.free_symbols & held for i in seen):
            return None
    del pos
    sol: dict = {}
    for beqs, bvars in blocks:
        exprs = [e.expr.xreplace(sol) for e in beqs]
        if len(bvars) == 1:
            val = _solve_one(exprs[0], bvars[0], work)
            if val is None:
                return None
            sol[bvars[0]] = val
        else:
            block = _solve_block(exprs, bvars, work)
            if block is None:
                return None
            sol |= block
    return sol


def _total_derivative(F, known: list, rates: dict):
    """d/dt F of known signals (their D symbols) and integrated variables (their rates)."""
    out = sum(sp.diff(F, q) * D(q) for q in known if F.has(q))
    out += sum(sp.diff(F, s) * h for s, h in rates.items() if F.has(s))
    return sp.expand(out)


def _realize_with(sm: StructuralModel, mso, r_idx, integrate: set, work: _Work):
    """One causality choice: the pairs in ``integrate`` integrated, the others derived.
    Returns (residual expr, {integrated symbol: rate}) or None."""
    eqs = [sm.equations[i] for i in sorted(mso) if i != r_idx]
    pairs = [e.pair for e in eqs if e.kind == "differential"]
    alg = [e for e in eqs if e.kind != "differential"]
    unknowns = set().union(*(sm.equations[i].unknowns for i in mso))
    integrated = {x for x, _ in pairs if x in integrate}
    derived = [(x, dx) for x, dx in pairs if x not in integrate]
    held = {dx for _, dx in derived}
    solve_for = unknowns - integrated - held
    if len(alg) != len(solve_for):
        return None
    sol = _solve_sequence(alg, solve_for, held, {x for x, _ in derived}, work)
    if sol is None:
        return None
    known = [*sm.readings.values(), *sm.inputs.values()]
    if any(dx not in sol for x, dx in pairs if x in integrate):
        return None  # an integrated state whose rate no other relation of the set gives
    rates = {x: sol[dx] for x, dx in pairs if x in integrate}
    # Derived rates: d/dt of the solved state. An integrated state's rate may itself hold a
    # derived rate, so the substitution runs to its fixed point (a chain ends within one
    # pass per derived rate; one that does not end is a cycle: no realisation).
    dsub = {}
    for x, dx in derived:
        # A solution that needs a derived rate would need its derivative: not supported.
        if x not in sol or sol[x].free_symbols & held:
            return None
        dsub[dx] = _total_derivative(sol[x], known, rates)
    for _ in range(len(dsub)):
        if not any(v.free_symbols & held for v in dsub.values()):
            break
        dsub = {k: sp.expand(v.xreplace(dsub)) for k, v in dsub.items()}
    rates = {s: sp.expand(h.xreplace(dsub)) for s, h in rates.items()}
    residual = sm.equations[r_idx].expr.xreplace(sol).xreplace(dsub)
    # Only parameters, known signals and their first derivatives, and the integrated
    # variables may remain: anything else is an unknown the realisation did not eliminate.
    allowed = set(sm.params.values()) | set(known) | {D(q) for q in known} | set(rates)
    if any(not (e.free_symbols <= allowed) for e in (residual, *rates.values())):
        return None
    if rates and _constant(residual, known, rates):
        return None
    return residual, rates


def _constant(residual, known: list, rates: dict) -> bool:
    """Whether the relation is constant along every trajectory of the readings: its time
    derivative (through the readings, their derivatives and the integrated variables) is
    identically zero. Integrating one reading twice (a speed and a momentum both from an
    accelerometer) gives such a relation, whatever the faults: no ARR."""
    dd = {D(q): sp.Symbol(f"{D(q).name}'") for q in known}
    terms = [sp.diff(residual, q) * D(q) for q in known if residual.has(q)]
    terms += [sp.diff(residual, d) * dd[d] for d in dd if residual.has(d)]
    terms += [sp.diff(residual, v) * h for v, h in rates.items() if residual.has(v)]
    # Zero at random points (a nonzero rational function vanishes on a set of measure
    # zero): exact cancellation leaves rounding only, relative to the terms' sizes.
    rng = random.Random(0)
    symbols = set().union(*(t.free_symbols for t in terms)) if terms else set()
    for _ in range(3):
        point = {v: sp.Float(rng.uniform(0.5, 2.0)) for v in symbols}
        values = [complex(t.xreplace(point).evalf()) for t in terms]
        if abs(sum(values)) > 1e-9 * max(1.0, sum(abs(v) for v in values)):
            return False
    return True


def _split(sm: StructuralModel, expr, params):
    """``expr = a + Σ c_q·dq/dt`` → (a with the non-integrable terms, Ψ = Σ ∫c_q dq,
    smoothed readings, input rates); ``(None, …)`` when a derivative enters nonlinearly."""
    signals = [*sm.readings.values(), *sm.inputs.values()]
    dsyms = [D(q) for q in signals if expr.has(D(q))]
    if not dsyms:
        return expr, sp.Integer(0), [], []
    if not expr.is_polynomial(*dsyms):  # a derivative in a denominator (a modulated TF/GY)
        return None, None, [], []
    poly = sp.Poly(expr, *dsyms)
    if poly.total_degree() > 1:
        return None, None, [], []
    a, shift, smooth, urate = poly.coeff_monomial(1), sp.Integer(0), [], []
    for q in signals:
        if not expr.has(D(q)):
            continue
        c = poly.coeff_monomial(D(q))
        if c.free_symbols <= {q} | params:
            shift += sp.integrate(c, q)
        elif q in sm.inputs.values():
            a += c * D(q)
            urate.append(S.split(q)[1])
        else:
            a += c * smoothed(q)
            smooth.append(S.split(q)[1])
    return sp.cancel(a), sp.cancel(shift), smooth, urate


def _integral_form(sm: StructuralModel, residual, rates):
    """(integrand, potential, smoothed readings, input rates, text expr) of a residual."""
    signals = [*sm.readings.values(), *sm.inputs.values()]
    params = set(sm.params.values())
    num, den = sp.fraction(sp.together(residual))
    movable = set(signals) | {D(q) for q in signals} | set(rates)
    # Signal denominators are multiplied out (a residual must not divide by a reading that
    # can be zero); parameter ones stay, so a junction ARR keeps its junction's units.
    pden, _ = den.as_independent(*movable, as_Mul=True)
    # A parameter factor common to every term scales the relation without making it
    # sensitive to that parameter's fault (J·(dw/dt − a) = 0 is a − dw/dt = 0): drop it.
    content, rest = sp.factor_terms(num).as_independent(*movable, as_Mul=True)
    num = sp.expand(rest if content.free_symbols else num)
    if num == 0:
        return None  # identically zero: the relation holds whatever the readings (no ARR)
    r = num / pden
    dsyms = [D(q) for q in signals if num.has(D(q))]
    integrand, potential = sp.cancel(num / pden), sp.Integer(0)
    used_smooth, used_rate = [], []
    if dsyms:
        if not num.is_polynomial(*dsyms):
            return None
        poly = sp.Poly(num, *dsyms)
        if poly.total_degree() > 1:
            return None
        integrand = sp.cancel(poly.coeff_monomial(1) / pden)
        for q in signals:
            if not num.has(D(q)):
                continue
            c = sp.cancel(poly.coeff_monomial(D(q)) / pden)
            if c.free_symbols <= {q} | params:
                potential += sp.integrate(c, q)
            elif q in sm.inputs.values():
                integrand += c * D(q)
                used_rate.append(S.split(q)[1])
            else:
                integrand += c * smoothed(q)
                used_smooth.append(S.split(q)[1])
    # An integrated variable driven by a derivative: s = w + Ψ(q) with Ψ the integral of
    # the derivative terms, w' the rest (the same integral form as the residual's).
    split = {}
    for v, h in rates.items():
        a, shift, smooth, urate = _split(sm, sp.expand(h), params)
        if a is None:
            return None
        split[v] = (a, shift)
        used_smooth += [n for n in smooth if n not in used_smooth]
        used_rate += [n for n in urate if n not in used_rate]
    return integrand, sp.cancel(potential), used_smooth, used_rate, r, split


def _candidates(sm: StructuralModel, mso):
    """Residual equations to try, junction sums first."""
    order = {"junction": 0, "element": 1, "sensor": 2}
    idx = [i for i in mso if sm.equations[i].kind != "differential"]
    return sorted(idx, key=lambda i: (order[sm.equations[i].kind], sm.equations[i].name))


def realize(sm: StructuralModel, mso, r_idx: int, work: _Work, most: int | None = None):
    """The ARR of MSO ``mso`` with residual equation ``r_idx``: of the causalities that
    realise it, one with the fewest smoothed derivatives, then the fewest integrated
    states; ``None`` when none does. With ``most``, a caller that already holds a relation
    smoothing nothing with ``most`` integrated states: causalities integrating more are not
    tried (the result is then that best one, or one the caller will not prefer)."""
    key = (frozenset(mso), r_idx)
    cached = work.realized.get(key)
    if cached is not None and (cached[2] is None or (most is not None and most <= cached[2])):
        got, met, _ = cached  # the nonlinear blocks it met are met again (a caller clears)
        work.nonlinear.extend(met)
        return got
    before = len(work.nonlinear)
    got = _shared_search(sm, mso, r_idx, work, most)
    work.realized[key] = got, work.nonlinear[before:], most
    return got


# Causality searches by their equations' content, shared by every derivation in the process:
# sensor placement derives up to 256 graphs whose candidate sets share most of their MSOs
# (the same equations, in the same order), and each search is sympy work. A hit charges the
# derivation the causalities the search tried and the nonlinear blocks it met, so a budget
# is spent, and a derivation fails, exactly as without the memo.
_SEARCHES = Memo(4096)


def _shared_search(sm: StructuralModel, mso, r_idx: int, work: _Work, most: int | None):
    order = sorted(mso)
    # What a search reads: the MSO's equations in index order, which of them is the
    # residual, and the cap. Symbols carry their kind in their names (reading, input,
    # parameter), so equal equations mean equal known signals and parameters.
    eqs = tuple(
        (e.kind, e.name, e.expr, e.unknowns, e.pair) for e in map(sm.equations.__getitem__, order)
    )
    key = (eqs, order.index(r_idx), most)
    hit = _SEARCHES.get(key)
    if hit is not None:
        got, tried, met = hit
        if tried:
            work.tried += tried - 1
            work.tick()  # past the budget here exactly where the search itself would be
        work.nonlinear.extend(met)
        return got
    tried, before = work.tried, len(work.nonlinear)
    got = _search(sm, mso, r_idx, work, most)
    _SEARCHES.put(key, (got, work.tried - tried, list(work.nonlinear[before:])))
    return got


def _search(sm: StructuralModel, mso, r_idx: int, work: _Work, most: int | None):
    pairs = [sm.equations[i].pair for i in sorted(mso) if sm.equations[i].kind == "differential"]
    states = [x for x, _ in pairs]

    def attempt(integrate):
        work.tick()
        got = _realize_with(sm, mso, r_idx, set(integrate), work)
        form = None if got is None else _integral_form(sm, *got)
        return None if form is None else ((got, form), (len(form[2]), len(integrate)))

    if len(states) > EXHAUSTIVE_STATES:
        return _descend(states, attempt)
    best, best_cost = None, None
    top = len(states) if most is None else min(most, len(states))
    for n in range(top + 1):
        for integrate in itertools.combinations(states, n):
            got = attempt(integrate)
            if got is not None and (best_cost is None or got[1] < best_cost):
                best, best_cost = got
                if best_cost[0] == 0:
                    return best  # nothing smoothed, fewest integrated: none does better
    return best


def _descend(states: list, attempt):
    """Greedy search over causalities: from every state integrated (integral causality, the
    bond graph's own, realises most relations), derive one more state at a time while the
    relation smooths no more; all states derived is tried too. O(k²) attempts for k states
    instead of 2^k; the result smooths least among those seen, not necessarily overall."""
    current = set(states)
    found = attempt(sorted(current, key=str))
    derived = attempt(())
    if found is None:
        return derived
    improved = True
    while improved and current:
        improved = False
        for x in sorted(current, key=str):
            got = attempt(sorted(current - {x}, key=str))
            if got is not None and got[1] <= found[1]:
                found, current, improved = got, current - {x}, True
                break
    if derived is not None and derived[1] < found[1]:
        found = derived
    return found[0]


# -- the ARR set ------------------------------------------------------------------------


def _text(sm: StructuralModel, where: str, expr) -> str:
    taken = frozenset([*sm.params, *sm.readings, *sm.inputs])
    names = {q: sp.Symbol(S.display(q, taken)) for q in expr.free_symbols}
    s = sp.sstr(sp.factor_terms(expr.xreplace(names)))
    return f"{where}: {s.replace('**', '^').replace('*', '·')} = 0"


def _used(sm, realised) -> set:
    """The parameter symbols a realised relation reads."""
    _, (integrand, potential, _, _, _, split) = realised
    params = set(sm.params.values())
    used = set()
    for ex in (integrand, potential, *(x for pair in split.values() for x in pair)):
        used |= ex.free_symbols & params
    return used


def _rank(sm, realised) -> tuple[int, int, int]:
    """(smoothed, integrated, parameters read): a pool relation's preference, lowest first."""
    (_, rates), (_, _, smooth, _, _, _) = realised
    return len(smooth), len(rates), len(_used(sm, realised))


def _make(sm, name, mso, r_idx, realised, relation) -> ARR:
    (residual, rates), (integrand, potential, smooth, urates, r, split) = realised
    used = _used(sm, realised)
    eq = [sm.equations[i] for i in sorted(mso)]
    states = tuple((s, *split[s], sm.meaning.get(s, ("?",))) for s in sorted(rates, key=str))
    parameters = frozenset(S.split(p)[1] for p in used)
    for *_, meaning in states:
        parameters |= relation(meaning)
    return ARR(
        name=name,
        equations=tuple(e.name for e in eq),
        residual_equation=sm.equations[r_idx].name,
        text=_text(sm, sm.equations[r_idx].name, r),
        parameters=parameters,
        structural=frozenset().union(*(e.params for e in eq)),
        integrand=integrand,
        potential=potential,
        states=states,
        smoothed=tuple(smooth),
        input_rates=tuple(urates),
        _sensor_names=frozenset(sm.readings),
    )


def _cost(arr: ARR):
    return (len(arr.smoothed), len(arr.states), len(arr.equations), arr.name)


def _isolable(signatures, params) -> set:
    """(i, j) pairs with i isolable from j (j may be None: i detectable)."""
    out = set()
    for s in signatures:
        for i in s:
            out.add((i, None))
            out |= {(i, j) for j in params if j not in s}
    return out


def _describe(sm: StructuralModel, bg: BondGraph, sym) -> str:
    m = sm.meaning.get(sym)
    if m is None:
        return str(sym)
    if m[0] in ("x", "dx"):
        return f"state {m[1]!r}" if m[0] == "x" else f"the rate of state {m[1]!r}"
    kind, name = S.split(sym)
    if kind in (S.JUNCTION_EFFORT, S.JUNCTION_FLOW):
        what = "flow" if kind == S.JUNCTION_FLOW else "effort"
        return f"the {what} of junction {name!r}"
    power = [b for b in bg.bonds if not ({b.source, b.target} & set(bg.detectors))]
    b = power[m[1]]
    return f"the {'effort' if m[0] == 'e' else 'flow'} on bond [{b.source!r}, {b.target!r}]"


def _unavailable(sm: StructuralModel, bg: BondGraph, detector: str, msos) -> str:
    """Why ``detector`` has no junction ARR: a variable its junction relation needs that no
    other relation determines (the Dulmage–Mendelsohn underdetermined part of the others),
    or, where the relation is structurally redundant, the derivative it cannot form."""
    from .structure import _matching

    junction, _ = bg.detector_site(detector)
    j, d = sm.index(junction), sm.index(detector)
    if any(j in m and d in m for m in msos):
        return (
            "its junction relation is redundant, but every realisation needs a derivative "
            "that cannot be formed from the readings (a second derivative, or one inside a "
            "product)"
        )
    inc = {i: e.unknowns for i, e in enumerate(sm.equations) if i != j}
    var_of, eq_of = _matching(list(inc), inc)
    free = {v for q in inc for v in inc[q] if v not in eq_of}
    todo = list(free)
    while todo:  # variables reachable from a free one by alternating paths stay free
        v = todo.pop()
        for q, vs in inc.items():
            if v in vs and q in var_of and var_of[q] not in free:
                free.add(var_of[q])
                todo.append(var_of[q])
    missing = sorted((v for v in sm.equations[j].unknowns if v in free or v not in eq_of), key=str)
    what = _describe(sm, bg, missing[0]) if missing else "a variable"
    return f"its junction relation needs {what}, which no detector or other relation determines"


def derive_arrs(model) -> ArrSet:
    """The ARR set of a bond graph with detectors (see the module docstring).

    - ``model``: a :class:`BondGraph`, a compiled bond graph model (its ``graph``), a built-in
      model name or a model file path.
    """
    from .library import load_bond_graph

    if not isinstance(model, BondGraph):
        graph = getattr(model, "graph", None)
        model = graph if isinstance(graph, BondGraph) else load_bond_graph(model)
    return _derive(model)


# Sensor placement derives one graph per candidate set (up to its budget of 256) and asks
# for the same sets again when it ranks them.
@functools.lru_cache(maxsize=256)
def _derive(bg: BondGraph) -> ArrSet:
    try:
        return _derive_set(bg, _Work())
    except BudgetExceeded:
        n = sum(e.type in ("I", "C") for e in bg.elements.values())
        raise ModelError(
            f"{bg.source}: deriving the ARRs of {len(bg.detectors)} detectors on {n} storages "
            f"tried over {MAX_REALISATIONS} causalities without an end; remove detectors "
            f"or split the model"
        ) from None


def _derive_set(bg: BondGraph, work: _Work) -> ArrSet:
    sm = structural_model(bg)
    relation = functools.cache(functools.partial(relation_parameters, bg))
    msos = mso_sets(sm)
    names = sorted(p for p, e in bg.elements.items() if e.value is not None)
    arrs: list[ARR] = []
    unavailable: dict[str, str] = {}
    sites = {d: bg.detector_site(d)[0] for d in bg.detectors}
    for d, junction in sites.items():
        sidx, jidx = sm.index(d), sm.index(junction)
        # The junction ARR propagates through the graph: it eliminates nothing through
        # another detector's junction sum (that sum is the other detector's own ARR). Only
        # where no such MSO exists is that allowed.
        others = {sm.index(j) for j in sites.values() if j != junction}
        holding = [m for m in msos if sidx in m and jidx in m]
        best = None
        work.nonlinear.clear()
        for group in ([m for m in holding if not m & others], holding):
            for mso in group:
                got = realize(sm, mso, jidx, work)
                if got is not None:
                    arr = _make(sm, d, mso, jidx, got, relation)
                    if best is None or _cost(arr) < _cost(best):
                        best = arr
            if best is not None:
                break
        if best is None and work.nonlinear:
            loop = ", ".join(_describe(sm, bg, v) for v in work.nonlinear[0])
            unavailable[d] = (
                f"every realisation of its junction relation needs an algebraic loop solved "
                f"for {loop} jointly, and that loop is nonlinear (a modulated TF/GY): a "
                f"detector on the modulating state, or one inside the loop, realises it"
            )
        elif best is None:
            unavailable[d] = _unavailable(sm, bg, d, msos)
        else:
            arrs.append(best)
    pool: list[ARR] = []
    for mso in msos:
        # Of its residual equations, the realisation that smooths and integrates least and
        # reads the fewest parameters: an integrated variable whose rate a parameter scales
        # would make the residual that parameter times a parameter-free relation, in which
        # a fault of it cancels (an accelerometer against an encoder: a − dw/dt = 0).
        dets = sorted(sm.equations[i].name for i in mso if sm.equations[i].kind == "sensor")
        options = []  # (rank, residual equation, realisation)
        for r_idx in _candidates(sm, mso):
            lead = min((o[0] for o in options), default=(1, 0, 0))
            got = realize(sm, mso, r_idx, work, most=lead[1] if lead[0] == 0 else None)
            if got is not None:
                options.append((_rank(sm, got), r_idx, got))
                if options[-1][0][:2] == (0, 0):
                    break  # nothing smoothed or integrated: the relation itself
        if options:
            _, r_idx, got = min(options, key=lambda o: o[0])
            pool.append(_make(sm, "+".join(dets), mso, r_idx, got, relation))
    target = _isolable([a.parameters for a in [*arrs, *pool]], names)
    have = _isolable([a.parameters for a in arrs], names)
    used_names = {a.name for a in arrs}
    while have != target:
        gain = [(len(_isolable([c.parameters], names) - have), c) for c in pool]
        best_gain = max(g for g, _ in gain)
        if best_gain == 0:
            break
        pick = min((c for g, c in gain if g == best_gain), key=_cost)
        name, k = pick.name, 2
        while name in used_names:
            name, k = f"{pick.name}#{k}", k + 1
        used_names.add(name)
        arrs.append(dataclasses.replace(pick, name=name))
        have |= _isolable([pick.parameters], names)
    groups: dict[frozenset[str], set[str]] = {}
    for p in names:
        sig = frozenset(a.name for a in arrs if p in a.parameters)
        groups.setdefault(sig, set()).add(p)
    classes = tuple(sorted((frozenset(g) for g in groups.values()), key=sorted))
    return ArrSet(tuple(arrs), unavailable, classes, tuple(names), sm)


def relation_parameters(bg: BondGraph, meaning: tuple) -> frozenset[str]:
    """The parameters of an integrated variable's value as a function of the states and
    inputs (``meaning``: ``("e" | "f", bond)``, a bond's effort or flow; ``("dx", state)``, a
    storage's rate; a state itself has none), by ``jax.jacfwd`` of the nominal model's causal
    program at random points.

    An ARR that integrates such a variable (from a derivative reading) depends on them
    although its relation does not read them: at an abrupt fault of one the variable jumps
    (the states are continuous: e = q/C jumps with C), and a drift moves it, while the rate
    reading it is integrated from holds neither (a sample holds no jump; the reading is the
    rate along the dynamics at the current parameters). Its initial value is theirs too."""
    if meaning[0] not in ("e", "f", "dx"):
        return frozenset()
    import jax

    # Eager even where the derivation is first asked for inside a traced function.
    with jax.ensure_compile_time_eval():
        return frozenset(_value_parameters(bg, meaning))


def _value_parameters(bg: BondGraph, meaning: tuple) -> set[str]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    model = bg.to_model()
    program = model.program
    if meaning[0] == "dx":
        slot = program.xdot[model.state_names.index(meaning[1])]
    else:
        slot = 2 * meaning[1] + (meaning[0] == "f")
    rng = np.random.default_rng(0)

    def value(p, x, u):
        zs = jax.grad(lambda v: jnp.sum(model.hamiltonian_lanes(v, p)))(x)
        return program.evaluate(x, zs, u, p)[slot]

    out = set()
    for _ in range(3):
        p = {
            k: jnp.asarray(float(v) * np.exp(rng.uniform(-0.5, 0.5)))
            for k, v in model.params.items()
        }
        x = [jnp.asarray(v) for v in rng.standard_normal(model.n_states)]
        u = [jnp.asarray(v) for v in rng.standard_normal(model.n_inputs)]
        d = jax.jacfwd(value)(p, x, u)
        out |= {k for k, v in d.items() if np.any((np.asarray(v) != 0) & ~np.isnan(v))}
    return out


# -- compiled: JAX functions of the lanes ------------------------------------------------


_ARG = "_a{:03d}"  # the generated code's argument names


@dataclasses.dataclass(frozen=True)
class CompiledARR:
    """One ARR's expressions as JAX functions of an environment dict of lanes (reading
    names, ``u_SOURCE``, ``D_u_SOURCE``, ``S_DETECTOR``, integrated-variable names and
    parameter names). ``init`` gives each integrated variable's meaning (to find its
    initial value on the model)."""

    name: str
    integrand: object
    potential: object
    rates: tuple
    shifts: tuple
    variables: tuple[str, ...]
    init: tuple[tuple, ...]
    smoothed: tuple[str, ...]

    def __hash__(self):
        return hash(self.name)


def _fn(expr):
    # The expression's own symbols (kind-qualified names: see ``symbols``) are no Python
    # identifiers, so the generated code names them _a000, _a001, … in their sorted order.
    # Not lambdify's dummify: a Dummy sorts by a process-wide counter, so the generated
    # code's term order (and the last bits of the residuals) would depend on what the
    # process derived before.
    syms = sorted(expr.free_symbols, key=lambda s: s.name)
    names = [s.name for s in syms]
    args = [sp.Symbol(_ARG.format(i), **s.assumptions0) for i, s in enumerate(syms)]
    f = sp.lambdify(args, expr.xreplace(dict(zip(syms, args, strict=True))), modules="jax")

    def call(env, f=f, names=tuple(names), const=float(expr) if not names else None):
        if const is not None:
            return const
        return f(*(env[n] for n in names))

    return call


@functools.lru_cache(maxsize=32)
def compiled_arrs(bg: BondGraph) -> tuple[CompiledARR, ...]:
    """The ARRs of ``bg`` as JAX functions (cached per graph, so jitted code is reused)."""
    out = []
    for a in derive_arrs(bg).arrs:
        out.append(
            CompiledARR(
                a.name,
                _fn(a.integrand),
                _fn(a.potential),
                tuple(_fn(h) for _, h, _, _ in a.states),
                tuple(_fn(c) for _, _, c, _ in a.states),
                tuple(s.name for s, _, _, _ in a.states),
                tuple(m for _, _, _, m in a.states),
                a.smoothed,
            )
        )
    return tuple(out)


def numeric_arr_signatures(bg: BondGraph, n_samples: int = 5, seed: int = 0) -> dict:
    """Each compiled ARR's parameters by ``jax.jacfwd`` at random operating points: the
    parameters its integrand and potential depend on, and those of the integrated variables
    they read (through their rates and shifts, transitively). Nonzero (infinite included) at
    some sample means "depends"; NaN says nothing."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    arrs = compiled_arrs(bg)
    names = sorted(p for p, e in bg.elements.items() if e.value is not None)
    values_of = {p: float(bg.elements[p].value) for p in names}
    sm = derive_arrs(bg).model
    signals = [q.name for q in [*sm.readings.values(), *sm.inputs.values()]]
    signals += [D(u).name for u in sm.inputs.values()]
    signals += [smoothed(y).name for y in sm.readings.values()]
    rng = np.random.default_rng(seed)
    out = {}
    for a in arrs:
        parts = {"g": a.integrand, "phi": a.potential}
        parts |= {f"rate:{v}": h for v, h in zip(a.variables, a.rates, strict=True)}
        parts |= {f"shift:{v}": c for v, c in zip(a.variables, a.shifts, strict=True)}

        def values(p, env, parts=parts):
            return {k: jnp.asarray(fn(env | p), float) for k, fn in parts.items()}

        # Every sample in one vmapped Jacobian, run op by op: its small programs are shared
        # by every ARR and model (a jitted Jacobian per ARR was a compile each).
        envs, p0s = [], []
        for around in (True, False):
            for _ in range(n_samples):
                envs.append({s: rng.standard_normal() for s in [*signals, *a.variables]})
                scale = np.exp(rng.uniform(-0.5, 0.5, len(names)))
                p0s.append(
                    {
                        S.key(S.PARAMETER, p): (values_of[p] if around else 1.0) * scale[j]
                        for j, p in enumerate(names)
                    }
                )
        stack = lambda ds: {k: jnp.asarray([d[k] for d in ds], float) for k in ds[0]}  # noqa: E731
        jac = jax.vmap(jax.jacfwd(values))(stack(p0s), stack(envs))
        touched: dict[str, set] = {}
        for key in parts:
            for p in names:
                d = np.asarray(jac[key][S.key(S.PARAMETER, p)])
                if np.any((d != 0) & ~np.isnan(d)):
                    touched.setdefault(key, set()).add(p)
        deps = touched.get("g", set()) | touched.get("phi", set())
        for v, meaning in zip(a.variables, a.init, strict=True):
            # A variable read anywhere brings its own parameters, and those of its value.
            deps |= touched.get(f"rate:{v}", set()) | touched.get(f"shift:{v}", set())
            deps |= relation_parameters(bg, meaning)
        out[a.name] = frozenset(deps)
    return out


__all__ = [
    "ARR",
    "ArrSet",
    "CompiledARR",
    "compiled_arrs",
    "derive_arrs",
    "energy_signature",
    "numeric_arr_signatures",
    "realize",
]
