"""Per-scenario reductions of a running simulation: score max|R_d|, first alarm, first
crossing of each grid threshold, maxima of the residuals and measured states, finiteness.

The loop reduces sample k − 1 at iteration k, from the values it carries: XLA:CPU fuses one
output per loop, so reductions of values computed in the same iteration each recompute them
(R_d's whole chain once per reduction). On the carried values they only read.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float


def _bcast(u, like):
    """Right-pad ``u``'s shape with ones to ``like``'s rank (leading axes line up)."""
    return u.reshape(u.shape + (1,) * (like.ndim - u.ndim))


class MonitorState(eqx.Module):
    """The reductions so far (lists: one lane per state)."""

    score: Float[Array, " *batch"]  # max |R_d|
    alarm: Float[Array, " *batch"]  # first t with |R_d| > threshold (NaN: none yet)
    crossings: Float[Array, " grid *batch"]  # the same for each grid threshold
    next_threshold: Float[Array, " *batch"]  # lowest grid threshold not yet crossed
    r_max: list  # max |r_i|
    x_max: list  # max |x_meas,i| (a sensed model without measured states: its readings')
    finite: Bool[Array, " *batch"]  # the plant states stayed finite


class Monitor(eqx.Module):
    """Alarm at ``threshold`` and first crossings of the ``grid`` thresholds."""

    threshold: Float[Array, ""]
    grid: Float[Array, " grid"]

    def init(self, x_meas0: list, batch, dtype, residuals: int | None = None) -> MonitorState:
        """The reductions before any sample is reduced (sample 0 is reduced at iteration 1).

        - ``x_meas0``: the measured states at sample 0 (lanes), or the measured channels
          whose maxima to keep.
        - ``batch``, ``dtype``: the lanes' shape and dtype.
        - ``residuals``: how many state residuals there are (default one per entry of
          ``x_meas0``; 0 without the state residual family).
        """
        grid = self.grid
        zeros = jnp.zeros(batch, dtype)
        return MonitorState(
            score=zeros,
            alarm=jnp.full(batch, jnp.nan, dtype),
            crossings=jnp.full((grid.shape[0], *batch), jnp.nan, dtype),
            next_threshold=jnp.broadcast_to(jnp.min(grid), batch) if grid.shape[0] else zeros,
            r_max=[zeros] * (len(x_meas0) if residuals is None else residuals),
            x_max=[jnp.abs(v) for v in x_meas0],
            finite=jnp.ones(batch, bool),
        )

    def check_plant(self, state: MonitorState, x: list) -> MonitorState:
        """``state`` with the plant states ``x`` (lanes) folded into ``finite``."""
        ok = state.finite
        for xi in x:
            ok = ok & jnp.isfinite(xi)
        return eqx.tree_at(lambda s: s.finite, state, ok)

    def step(self, state: MonitorState, t, rd, r: list, x_meas: list) -> MonitorState:
        """``state`` with one sample reduced.

        - ``t``: the sample's time; ``rd``: its R_d (``None`` without the energy family:
          score, alarm and crossings stay as they are); ``r``, ``x_meas``: its residuals
          and measured states (lanes; as given to :meth:`init`).
        """
        if rd is None:
            return dataclasses.replace(
                state,
                r_max=[jnp.maximum(u, jnp.abs(v)) for u, v in zip(state.r_max, r, strict=True)],
                x_max=[
                    jnp.maximum(u, jnp.abs(v)) for u, v in zip(state.x_max, x_meas, strict=True)
                ],
            )
        a = jnp.abs(rd)
        alarm = jnp.where(jnp.isnan(state.alarm) & (a > self.threshold), t, state.alarm)
        cross, next_thr = state.crossings, state.next_threshold
        grid = self.grid
        if grid.shape[0]:
            # The (grid, lane) table changes only when some lane passes its lowest threshold
            # not yet crossed: rare after the start, so that update sits behind a branch.
            def update(cn):
                cr, _ = cn
                cr = jnp.where(jnp.isnan(cr) & (a > _bcast(grid, a[None])), t, cr)
                left = jnp.where(jnp.isnan(cr), _bcast(grid, cr), jnp.inf)
                # Row by row, not jnp.min(axis=0): a reduction over a leading axis inside
                # the time loop keeps XLA:CPU from compiling the loop as one function.
                return cr, functools.reduce(jnp.minimum, list(left))

            cross, next_thr = jax.lax.cond(
                jnp.any(a > next_thr), update, lambda cn: cn, (cross, next_thr)
            )
        return MonitorState(
            score=jnp.maximum(state.score, a),
            alarm=alarm,
            crossings=cross,
            next_threshold=next_thr,
            r_max=[jnp.maximum(u, jnp.abs(v)) for u, v in zip(state.r_max, r, strict=True)],
            x_max=[jnp.maximum(u, jnp.abs(v)) for u, v in zip(state.x_max, x_meas, strict=True)],
            finite=state.finite,
        )
