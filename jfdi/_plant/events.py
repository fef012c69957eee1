"""Instants where the plant's right-hand side jumps or kinks (fault onsets, drift ends, source
jumps), and the per-step flags that let the time loop branch on one scalar.

Two representations: per-lane instants (a few batch-shaped arrays: fault instants, step
sources), and square waves, whose jumps are many (two per period, over the whole horizon)
but the same in every lane: they are never listed for the RK4 plant; each interval finds its
own in closed form (:meth:`~jfdi._model.sources.SquareWave.next_edges`), at most one rise and
one fall per wave when a period is at least a sample interval (:func:`square_waves`)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._errors import JfdiInputError
from .._model.ph import AbstractPortHamiltonian
from .._scenario.faults import DRIFT, Faults


def event_instants(model: AbstractPortHamiltonian, faults: Faults, batch, dtype) -> list:
    """Per-lane instants (batch-shaped arrays; −1 where a fault slot is inactive): fault
    onsets, drift ends, then the sources' jump times."""
    ev = [jnp.where(faults.active[i], faults.t0[i], -1.0) for i in range(faults.n)]
    ev += [
        jnp.where(faults.active[i] & (faults.kind[i] == DRIFT), faults.t1[i], -1.0)
        for i in range(faults.n)
    ]
    ev += list(model.input_jump_times())
    return [jnp.broadcast_to(jnp.asarray(e, dtype), batch) for e in ev]


def event_steps(events: Float[Array, " event *batch"] | None, dt, grid) -> Bool[Array, " step"]:
    """Which sample intervals (k − 1)·dt … k·dt, k = 1..N, hold an instant of some lane.

    - ``events``: the stacked instants (``None``: none).
    - ``dt``: the sample period (an array of the loop's dtype).
    - ``grid``: anything with ``n_steps`` and ``t_end`` (a ``SimConfig``).

    Marked once before the loop (and the neighbour where an instant is within rounding of a
    sample): the loop then branches on one flag instead of reducing over the lanes every
    step. The exact per-lane test stays inside the branch; a flag too many costs time, never
    accuracy."""
    flags = jnp.zeros(grid.n_steps, bool)
    if events is None:
        return flags
    e = events.reshape(-1)
    i = jnp.floor(e / dt).astype(jnp.int32)
    fuzz = 8 * jnp.finfo(e.dtype).eps * max(grid.t_end, 1.0)
    ok = (e > 0) & (e < grid.t_end)
    below = ok & (e - i * dt < fuzz)
    above = ok & ((i + 1) * dt - e < fuzz)
    for j, mark in ((i, ok), (i - 1, below), (i + 1, above)):
        flags = flags.at[jnp.where(mark & (j >= 0), j, grid.n_steps)].set(True, mode="drop")
    return flags


def sorted_lanes(vs: list) -> list:
    """Elementwise sort of a few same-shape arrays (odd–even transposition network of
    minimum/maximum). Not ``jnp.sort``: a sort (or a reduction over a leading axis) inside
    the time loop keeps XLA:CPU from compiling the loop as one function."""
    vs = list(vs)
    for p in range(len(vs)):
        for i in range(p % 2, len(vs) - 1, 2):
            vs[i], vs[i + 1] = jnp.minimum(vs[i], vs[i + 1]), jnp.maximum(vs[i], vs[i + 1])
    return vs


def square_waves(model: AbstractPortHamiltonian, dt: float) -> tuple:
    """The model's square waves; a one-line error for one with more than one period per
    sample interval ``dt`` (the sampled detector cannot see it, and each interval splits on
    at most one rise and one fall of each wave)."""
    waves = model.input_square_waves()
    for w in waves:
        if w.frequency * dt > 1:
            raise JfdiInputError(
                f"source {w.source!r}: a square wave of {w.frequency:g} Hz has more than one "
                f"period per sample (dt = {dt:g} s); lower its frequency or dt"
            )
    return waves


def square_points(waves: tuple, a, b) -> list:
    """The jumps of ``waves`` in (a, b) (scalars), sorted, as 2 per wave clipped to [a, b]
    (a jump outside lands on an end: a zero-length step)."""
    pts = []
    for w in waves:
        pts += [jnp.clip(e, a, b) for e in w.next_edges(a)]
    return sorted_lanes(pts)


def square_steps(waves: tuple, dt, grid) -> Bool[Array, " step"]:
    """Which sample intervals (k − 1)·dt … k·dt, k = 1..N, hold a jump of ``waves``, by the
    test the loop's :func:`square_points` makes (the interval start computed as it is)."""
    t = (jnp.arange(1, grid.n_steps + 1, dtype=jnp.int32) - 1) * dt
    flags = jnp.zeros(grid.n_steps, bool)
    for w in waves:
        for e in w.next_edges(t):
            flags = flags | (e < t + dt)
    return flags
