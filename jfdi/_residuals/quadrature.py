"""Running integrals of sampled signals: the trapezoid rule plus its Euler–Maclaurin end
correction, the one accumulator behind every residual family.

Samples are taken every dt. ∫₀ᵗ g = trapezoid − dt²/12·[g'(t) − g'(t_start)] + O(dt⁴), with
the derivatives from second-order differences of the same samples (backward at t, forward at
the start). The plain trapezoid error dt²/12·[g'(t) − g'(t_start)] is bounded, not growing
with the horizon (a rectangle rule drifts by O(dt) per unit time); the correction removes it.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

Lane = Float[Array, " *batch"]


def blend(w, a, b):
    """``w ? a : b`` for a 0/1 weight ``w``, as arithmetic: a select on a scalar predicate
    keeps XLA's CPU loops from vectorising."""
    return w * a + (1 - w) * b


class Schedule(NamedTuple):
    """Sample k's place in the restart schedule, as the 0/1 weights of
    :meth:`Quadrature.advance`: ``at1`` and ``at2`` (k = 1, k = 2), ``first2`` (two samples
    after the start at 0, in the first window only) and ``restart`` (k a multiple of the
    window; ``None``: never restarts)."""

    at1: Lane
    at2: Lane
    first2: Lane
    restart: Lane | None


def restarting(k, period, lag: int | None = None):
    """Whether sample ``k`` starts a new integral of residuals that restart every ``period``
    samples (0: never), counted from sample ``lag`` on (``None``: from 0, without the
    check); ``False`` (a Python bool) where a static period says never. ``period`` is a
    Python int (static: the program holds it) or an integer array (data: one program for
    every period, e.g. the default window of records of any length)."""
    if isinstance(period, int):
        if not period:
            return False
        if lag is None:
            return k % period == 0
        return ((k - lag) % period == 0) & (k >= lag)
    lag_ = 0 if lag is None else lag
    return (period > 0) & ((k - lag_) % jnp.maximum(period, 1) == 0) & (k >= lag_)


def schedule(k, window, dtype) -> Schedule:
    """The restart schedule at sample ``k`` of residuals that restart every ``window``
    samples (0: never; an int, or an integer array: :func:`restarting`), the weights in
    ``dtype``: the one rule of every residual family."""
    at1 = (k == 1).astype(dtype)
    at2 = (k == 2).astype(dtype)
    if isinstance(window, int) and not window:
        return Schedule(at1, at2, at2, None)
    restart = jnp.asarray(restarting(k, window)).astype(dtype)
    # The forward start derivative belongs to the first window only; later windows start
    # from the backward derivative at their restart sample (never restarting: every window
    # is the first).
    first = k < window if isinstance(window, int) else (k < window) | (window == 0)
    first2 = at2 * first.astype(dtype)
    return Schedule(at1, at2, first2, restart)


class Quadrature(eqx.Module):
    """The history one sampled signal's integral needs. The running sum itself stays with
    the caller (a residual folds it into its own expression, in its own order).

    ``prev``, ``prev2``: the signal at samples k − 1 and k − 2; ``d_start``: its derivative
    at the integration start. ``prev2`` and ``d_start`` are ``None`` for the plain trapezoid.
    """

    prev: Lane
    prev2: Lane | None
    d_start: Lane | None

    @staticmethod
    def start(v0: Lane, corrected: bool) -> Quadrature:
        """The accumulator at sample 0 of the signal ``v0``.

        - ``corrected``: keep what the end correction needs.
        """
        if not corrected:
            return Quadrature(v0, None, None)
        return Quadrature(v0, v0, jnp.zeros_like(v0))

    def increment(self, v: Lane, dt) -> Lane:
        """The trapezoid over the last interval, to sample value ``v``."""
        return dt / 2 * (self.prev + v)

    def advance(self, v: Lane, dt, at1, first2, restart=None):
        """``(accumulator at sample k, end correction)`` from the signal ``v`` at sample k.

        - ``v``: the signal at sample k; ``dt``: the sample period.
        - ``at1``: 1 at k = 1, else 0 (the start derivative is not known yet: the correction
          is zero).
        - ``first2``: 1 two samples after the start at 0, else 0 (the forward difference at
          the start is known from then on).
        - ``restart``: 1 where the integral restarts at sample k (``None``: never); the
          start derivative is then the backward one at k.

        The correction dt²/12·(g'(t) − g'(t_start)) is to be subtracted from the trapezoid
        sum; it is ``None`` for the plain trapezoid.
        """
        if self.prev2 is None:
            return Quadrature(v, None, None), None
        d = self._backward(v, dt)
        w = blend(first2, self._forward_start(v, dt), blend(at1, d, self.d_start))
        if restart is not None:
            w = blend(restart, d, w)
        return Quadrature(v, self.prev, w), dt**2 / 12 * (d - w)

    def _backward(self, v, dt):
        # Backward difference at sample k from samples k, k − 1, k − 2. At k = 1 there is
        # no sample −1 (prev2 holds sample 0): the value is off, but unused — the start
        # derivative is set to it, so the correction there is zero.
        return (3 * v - 4 * self.prev + self.prev2) / (2 * dt)

    def _forward_start(self, v, dt):
        # Forward difference at sample k − 2 from samples k − 2, k − 1, k.
        return (-3 * self.prev2 + 4 * self.prev - v) / (2 * dt)
