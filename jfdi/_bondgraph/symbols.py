"""The symbol namespaces of the derivations (structural model, ARRs, their compiled forms).

A user's names are free: a storage without ``state`` takes its element's name, so a state and
a parameter share one; a junction, a detector and a state may all be called ``w``. Every
symbol therefore carries its kind in its name, ``KIND:NAME``: a user's name (an identifier,
dots allowed) cannot contain ``:``, so no two kinds ever collide, in sympy (where two
symbols of one name with different assumptions are different symbols that print alike), in
lambdified argument lists, or in the environment a compiled ARR reads. The compiled
environment's keys are these symbol names (:func:`key`).

Kinds: ``p`` parameter, ``x``/``dx`` a storage's state and its rate, ``y`` a detector's
reading, ``u`` a source's value, ``e``/``f`` a power bond's effort/flow (by bond index),
``je``/``jf`` a 0-/1-junction's common effort/flow, ``d`` the rate of a variable a derivative
detector reads; and wrapped around a known signal ``D`` (its time derivative) and ``S`` (a
reading's smoothed derivative). :func:`display` gives the names people read.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # sympy on first use (symbol): the loop's parts read only the names here
    import sympy as sp

SEP = ":"
PARAMETER, STATE, RATE, READING, INPUT = "p", "x", "dx", "y", "u"
EFFORT, FLOW, JUNCTION_EFFORT, JUNCTION_FLOW, READ_RATE = "e", "f", "je", "jf", "d"
DERIVATIVE, SMOOTHED = "D", "S"


def key(kind: str, name) -> str:
    """The symbol name (and compiled-environment key) of ``name`` of ``kind``."""
    return f"{kind}{SEP}{name}"


def symbol(kind: str, name, **assumptions) -> sp.Symbol:
    import sympy as sp  # here: a run of a model without detectors derives nothing

    return sp.Symbol(key(kind, name), **assumptions)


def split(sym) -> tuple[str, str]:
    """``(kind, name)`` of a symbol or symbol name; a wrapped one (``D``, ``S``, ``d``) keeps
    its inner symbol name."""
    kind, _, name = (sym if isinstance(sym, str) else sym.name).partition(SEP)
    return kind, name


def derivative(q: sp.Symbol) -> sp.Symbol:
    """The symbol of a known signal's time derivative."""
    return symbol(DERIVATIVE, q.name)


def smoothed(q: sp.Symbol) -> sp.Symbol:
    """The symbol of a reading's smoothed derivative."""
    return symbol(SMOOTHED, q.name)


def signal(sym) -> tuple[str, str] | None:
    """``(READING | INPUT, name)`` of a known signal or of its derivative or smoothed
    derivative; ``None`` for any other symbol."""
    kind, name = split(sym)
    while kind in (DERIVATIVE, SMOOTHED):
        kind, name = split(name)
    return (kind, name) if kind in (READING, INPUT) else None


def display(sym, taken: frozenset[str] = frozenset()) -> str:
    """The name people read: a parameter, reading or source by its own name, a state by its
    name (``state(NAME)`` where that name is also in ``taken``, e.g. a parameter's), a
    derivative as ``dNAME/dt``, a bond variable as ``e3``/``f3``, a junction's as
    ``e_J``/``f_J``."""
    kind, name = split(sym)
    if kind in (PARAMETER, READING, INPUT):
        return name
    if kind == STATE:
        return f"state({name})" if name in taken else name
    if kind == RATE:
        return f"d{display(key(STATE, name), taken)}/dt"
    if kind in (EFFORT, FLOW):
        return f"{kind}{name}"
    if kind in (JUNCTION_EFFORT, JUNCTION_FLOW):
        return f"{kind[1]}_{name}"
    if kind in (DERIVATIVE, READ_RATE):
        return f"d{display(name, taken)}/dt"
    if kind == SMOOTHED:
        return f"d{display(name, taken)}/dt~"
    return str(sym)


__all__ = [
    "DERIVATIVE",
    "EFFORT",
    "FLOW",
    "INPUT",
    "JUNCTION_EFFORT",
    "JUNCTION_FLOW",
    "PARAMETER",
    "RATE",
    "READING",
    "READ_RATE",
    "SMOOTHED",
    "STATE",
    "derivative",
    "display",
    "key",
    "signal",
    "smoothed",
    "split",
    "symbol",
]
