"""The fused fixed-step plant integrator: RK4 with substeps, and exact splits at the instants
where the right-hand side jumps (the study engine's integrator)."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .dynamics import Dynamics, rk4_step
from .events import event_steps, sorted_lanes
from .integrator import AbstractPlant


class RK4Plant(AbstractPlant):
    """RK4 over each sample interval in ``substeps`` equal steps; an interval holding an
    event instant of a lane is split there for that lane, so nothing is smeared across a
    step. State: the plant states (lanes). ``per_step``: one flag per interval, "some lane
    may have an instant here" (:func:`~jfdi._plant.events.event_steps`)."""

    dynamics: Dynamics
    events: list  # per-lane instants (batch-shaped arrays), possibly empty
    dt: Float[Array, ""]
    batch: tuple = eqx.field(static=True)
    substeps: int = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    t_end: float = eqx.field(static=True)

    def init(self, x0: list):
        events = jnp.stack(self.events) if self.events else None
        return list(x0), event_steps(events, self.dt, self), None

    def step(self, state: list, k, per_step_k):
        return self._interval(state, (k - 1) * self.dt, per_step_k)

    def _substepped(self, x, a, b):
        # RK4 steps of (b − a)/substeps; a loop, not unrolled, to keep the program small.
        if self.substeps == 1:
            return rk4_step(self.dynamics, x, a, b)
        h = (b - a) / self.substeps

        def sub(s, x):
            return rk4_step(self.dynamics, x, a + s * h, a + (s + 1) * h)

        return jax.lax.fori_loop(0, self.substeps, sub, x)

    def _interval(self, x, t, flagged):
        dt = self.dt

        def plain(x):
            return self._substepped(x, t, t + dt)

        if not self.events:
            return plain(x)

        def split(x):
            # Lanes with an instant inside the interval step onto it; the others keep exactly
            # the plain step, so a scenario's result never depends on its batch-mates. (The
            # per-lane test lives in the branch: unflagged steps never evaluate it.)
            lane_inside = functools.reduce(
                jnp.logical_or, [(e > t) & (e < t + dt) for e in self.events]
            )
            pts = sorted_lanes([jnp.clip(e, t, t + dt) for e in self.events])
            a = jnp.broadcast_to(t, self.batch)
            xs = x
            for j in range(len(pts)):
                xs = self._substepped(xs, a, pts[j])
                a = pts[j]
            xs = self._substepped(xs, a, t + dt)
            xp = plain(x)
            return [jnp.where(lane_inside, u, v) for u, v in zip(xs, xp, strict=True)]

        # One precomputed flag per interval: the split runs only where some lane needs it.
        return jax.lax.cond(flagged, split, plain, x)
