"""Causality assignment (SCAP) and the causal program of a bond graph.

The causal program is the ordered list of assignments that computes every bond effort and
flow from the storage co-energies z = ∇H, the source values u and the state (for modulated
two-ports). It is linear in (z, u), so it *is* the port-Hamiltonian structure: ẋ = A(x) z + G u
with J = (A − Aᵀ)/2, R = −(A + Aᵀ)/2. Evaluated elementwise, it compiles to the few nonzero
terms of (J − R)∇H + G u on arrays of any trailing (batch) shape.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

from .elements import JUNCTIONS, SOURCES

if TYPE_CHECKING:
    from .graph import BondGraph
from .._errors import CausalityError


@dataclasses.dataclass(frozen=True)
class Op:
    """``target = kind(args)``: ``input``/``coenergy`` (index), ``sum`` (signed args),
    ``mul``/``div`` (one arg times / over the modulus of ``param``, × state ``mod_state``)."""

    target: int
    kind: str
    args: tuple[int, ...] = ()
    signs: tuple[float, ...] = ()
    index: int = -1
    param: str | None = None
    mod_state: int | None = None
    element: str = ""


@dataclasses.dataclass(frozen=True)
class CausalProgram:
    ops: tuple[Op, ...]
    n_vars: int
    xdot: tuple[int, ...]  # variable giving ẋ_i, per state
    outputs: tuple[int, ...]  # variable giving y_k, per source
    resistors: tuple[tuple[str, int, int], ...]  # (element, effort var, flow var)
    effort_setter: tuple[str, ...]  # per bond: the element that imposes the effort

    def evaluate(self, x, z, u, params: Mapping) -> list:
        """Run the program. ``x``, ``z``: per-state arrays (``x`` for modulation); ``u``:
        per-source arrays; ``params``: element name -> value. Returns all variable values."""
        env: list = [None] * self.n_vars
        for op in self.ops:
            if op.kind == "input":
                v = u[op.index]
            elif op.kind == "coenergy":
                v = z[op.index]
            elif op.kind == "sum":
                v = None
                for a, s in zip(op.args, op.signs, strict=True):
                    term = env[a] if s == 1.0 else -env[a]
                    v = term if v is None else v + term
            else:
                m = params[op.param]
                if op.mod_state is not None:
                    m = m * x[op.mod_state]
                v = env[op.args[0]] * m if op.kind == "mul" else env[op.args[0]] / m
            env[op.target] = v
        return env

    def forms(self) -> list[dict[tuple[str, int], frozenset[str]]]:
        """Structural linear forms: for each variable, base ('z', j) or ('u', k) -> the set of
        parameters its coefficient involves (structurally nonzero entries only)."""
        forms: list = [None] * self.n_vars
        for op in self.ops:
            if op.kind == "input":
                f = {("u", op.index): frozenset()}
            elif op.kind == "coenergy":
                f = {("z", op.index): frozenset()}
            elif op.kind == "sum":
                f = {}
                for a in op.args:
                    for base, ps in forms[a].items():
                        f[base] = f.get(base, frozenset()) | ps
            else:
                f = {base: ps | {op.param} for base, ps in forms[op.args[0]].items()}
            forms[op.target] = f
        return forms


def _e(b: int) -> int:
    return 2 * b


def _f(b: int) -> int:
    return 2 * b + 1


def assign_causality(bg: BondGraph) -> list[str]:
    """Sequential causality assignment procedure (SCAP), integral causality preferred.

    Returns, per bond, the element that imposes the bond's effort. Raises CausalityError for
    conflicting causality (e.g. two effort sources on one 0-junction) or storage elements left
    in derivative causality, naming the elements involved.
    """
    nb = len(bg.bonds)
    setter: list[str | None] = [None] * nb
    bonds_of = {n: bg.bonds_of(n) for n in bg.elements}
    src = bg.source

    def other(b, n):
        return b.target if b.source == n else b.source

    def conflict(n, why):
        raise CausalityError(f"{src}: element {n!r}: causality conflict: {why}")

    def propagate():
        changed = True
        while changed:
            changed = False
            for n, e in bg.elements.items():
                bs = bonds_of[n]
                if e.type in JUNCTIONS:
                    # At a 0-junction one bond brings the effort in; at a 1-junction the
                    # junction sets the effort on exactly one bond (the one fixing the flow).
                    if e.type == "0":
                        strong = [b for b in bs if setter[b.index] not in (None, n)]
                        strong_val, weak_val = (lambda b, n=n: other(b, n)), (lambda b, n=n: n)
                    else:
                        strong = [b for b in bs if setter[b.index] == n]
                        strong_val, weak_val = (lambda b, n=n: n), (lambda b, n=n: other(b, n))
                    free = [b for b in bs if setter[b.index] is None]
                    if len(strong) > 1:
                        names = ", ".join(repr(other(b, n)) for b in strong)
                        what = "effort" if e.type == "0" else "flow"
                        conflict(n, f"{names} all impose the {what} of this {e.type}-junction")
                    if len(strong) == 1 and free:
                        for b in free:
                            setter[b.index] = weak_val(b)
                        changed = True
                    elif not strong and len(free) == 1:
                        setter[free[0].index] = strong_val(free[0])
                        changed = True
                    elif not strong and not free:
                        what = "effort" if e.type == "0" else "flow"
                        conflict(
                            n,
                            f"nothing imposes the {what} of this {e.type}-junction "
                            f"(its neighbours {', '.join(repr(other(b, n)) for b in bs)}"
                            f" all take it)",
                        )
                elif e.type in ("TF", "GY"):
                    b1 = next(b for b in bs if b.target == n)
                    b2 = next(b for b in bs if b.source == n)
                    s1, s2 = setter[b1.index], setter[b2.index]
                    want_same = e.type == "GY"  # GY: both efforts set by it or neither
                    for sa, bb, sb in ((s1, b2, s2), (s2, b1, s1)):
                        if sa is not None and sb is None:
                            by_me = sa == n
                            setter[bb.index] = n if by_me == want_same else other(bb, n)
                            changed = True
                            break
                    if s1 is not None and s2 is not None and ((s1 == n) == (s2 == n)) != want_same:
                        conflict(
                            n, f"the causality on its two bonds is inconsistent for a {e.type}"
                        )

    def assign(b, n):
        if setter[b.index] is None:
            setter[b.index] = n
            propagate()

    for n, e in bg.elements.items():
        if e.type in SOURCES:
            (b,) = bonds_of[n]
            if setter[b.index] is not None and (setter[b.index] == n) != (e.type == "Se"):
                conflict(n, "the source's causality is imposed by another source")
            assign(b, n if e.type == "Se" else other(b, n))
    for n, e in bg.elements.items():
        if e.type in ("I", "C"):
            (b,) = bonds_of[n]
            assign(b, other(b, n) if e.type == "I" else n)
    derivative = []
    for n, e in bg.elements.items():
        if e.type in ("I", "C"):
            (b,) = bonds_of[n]
            if (setter[b.index] == n) != (e.type == "C"):
                derivative.append(n)
    if derivative:
        # Name the storage elements the first one depends on: those on its junction.
        (b,) = bonds_of[derivative[0]]
        home = other(b, derivative[0])
        near = [other(bb, home) for bb in bonds_of[home]] if home in bg.elements else []
        involved = sorted({*derivative, *(m for m in near if bg.elements[m].type in ("I", "C"))})
        derivative = [derivative[0]] + [m for m in involved if m != derivative[0]]
        raise CausalityError(
            f"{src}: element {derivative[0]!r}: derivative causality (storage elements "
            f"{', '.join(map(repr, derivative))} are not independent; merge them or add a "
            f"compliance/inertia between them)"
        )
    for n, e in bg.elements.items():
        if e.type == "R":
            (b,) = bonds_of[n]
            assign(b, n)
    for b in bg.bonds:
        assign(b, b.source)
    return setter  # type: ignore[return-value]


def build_program(
    bg: BondGraph,
    setter: Sequence[str],
    state_index: Mapping[str, int],
    source_index: Mapping[str, int],
) -> CausalProgram:
    """Turn a causally complete bond graph into its ordered causal program."""
    ops: list[Op] = []
    xdot: dict[int, int] = {}
    outputs: dict[int, int] = {}
    resistors = []
    for n, e in bg.elements.items():
        bs = bg.bonds_of(n)
        if e.type in SOURCES:
            (b,) = bs
            k = source_index[n]
            if e.type == "Se":
                ops.append(Op(_e(b.index), "input", index=k, element=n))
                outputs[k] = _f(b.index)
            else:
                ops.append(Op(_f(b.index), "input", index=k, element=n))
                outputs[k] = _e(b.index)
        elif e.type in ("I", "C"):
            (b,) = bs
            j = state_index[e.state]
            if e.type == "I":
                ops.append(Op(_f(b.index), "coenergy", index=j, element=n))
                xdot[j] = _e(b.index)
            else:
                ops.append(Op(_e(b.index), "coenergy", index=j, element=n))
                xdot[j] = _f(b.index)
        elif e.type == "R":
            (b,) = bs
            if setter[b.index] == n:
                ops.append(Op(_e(b.index), "mul", (_f(b.index),), param=n, element=n))
            else:
                ops.append(Op(_f(b.index), "div", (_e(b.index),), param=n, element=n))
            resistors.append((n, _e(b.index), _f(b.index)))
        elif e.type in JUNCTIONS:
            sign = {b.index: (1.0 if b.target == n else -1.0) for b in bs}
            if e.type == "0":
                (s,) = [b for b in bs if setter[b.index] != n]
                common, summed = _e, _f
            else:
                (s,) = [b for b in bs if setter[b.index] == n]
                common, summed = _f, _e
            rest = [b for b in bs if b.index != s.index]
            for b in rest:
                ops.append(Op(common(b.index), "sum", (common(s.index),), (1.0,), element=n))
            # sign_s·v_s + Σ sign_k·v_k = 0  ⇒  v_s = −sign_s Σ sign_k v_k
            ops.append(
                Op(
                    summed(s.index),
                    "sum",
                    tuple(summed(b.index) for b in rest),
                    tuple(-sign[s.index] * sign[b.index] for b in rest),
                    element=n,
                )
            )
        else:  # TF: e1 = m·e2, f2 = m·f1;  GY: e1 = r·f2, e2 = r·f1
            b1 = next(b for b in bs if b.target == n)
            b2 = next(b for b in bs if b.source == n)
            i1, i2 = b1.index, b2.index
            ms = state_index[e.modulated_by] if e.modulated_by is not None else None
            kw = dict(param=n, mod_state=ms, element=n)
            if e.type == "TF":
                if setter[i1] == n:
                    ops += [Op(_e(i1), "mul", (_e(i2),), **kw), Op(_f(i2), "mul", (_f(i1),), **kw)]
                else:
                    ops += [Op(_e(i2), "div", (_e(i1),), **kw), Op(_f(i1), "div", (_f(i2),), **kw)]
            else:
                if setter[i1] == n:
                    ops += [Op(_e(i1), "mul", (_f(i2),), **kw), Op(_e(i2), "mul", (_f(i1),), **kw)]
                else:
                    ops += [Op(_f(i2), "div", (_e(i1),), **kw), Op(_f(i1), "div", (_e(i2),), **kw)]
    ordered = _topological(ops, bg)
    return CausalProgram(
        ops=tuple(ordered),
        n_vars=2 * len(bg.bonds),
        xdot=tuple(xdot[j] for j in range(len(xdot))),
        outputs=tuple(outputs[k] for k in range(len(outputs))),
        resistors=tuple(resistors),
        effort_setter=tuple(setter),
    )


def _topological(ops: list[Op], bg: BondGraph) -> list[Op]:
    by_target = {op.target: op for op in ops}
    order: list[Op] = []
    state: dict[int, int] = {}  # 1 = on stack, 2 = done

    def visit(v: int, path: list[int]):
        st = state.get(v)
        if st == 2:
            return
        if st == 1:
            loop = path[path.index(v) :]
            names = sorted({by_target[w].element for w in loop})
            raise CausalityError(
                f"{bg.source}: element {names[0]!r}: algebraic loop through elements "
                f"{', '.join(map(repr, names))} (resistors in a zero-order causal loop); "
                f"add a storage element to break it"
            )
        state[v] = 1
        op = by_target[v]
        for a in op.args:
            visit(a, path + [v])
        state[v] = 2
        order.append(op)

    for op in ops:
        visit(op.target, [])
    return order
