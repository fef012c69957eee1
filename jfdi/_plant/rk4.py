"""The fused fixed-step plant integrator: RK4 with substeps, exact splits at the instants
where the right-hand side jumps (the study engine's integrator), and optional process noise.

**Process noise** (Euler–Maruyama): after each deterministic RK4 step of length h the state
x_i gets √h·σ·c_i·ξ, ξ standard normal, σ the scenario's level (per √s, in state units) and
c_i the state's factor (``process_noise`` of its I or C element; 0: none, and no normals
drawn for it). The deterministic part keeps RK4's order; the noise part is Euler–Maruyama,
in general strong order 0.5 and weak order 1; the noise here is additive (σ does not depend
on x), where Euler–Maruyama coincides with Milstein: strong order 1. The normals come from
the counter-based generator of :mod:`jfdi._scenario.noise`, keyed by the scenario's key and
(plant step, split segment), in a stream of their own (:data:`PROCESS_STREAM`): a scenario's
path is the same in any batch or chunk, and independent of its measurement noise. Each
RK4 step gets its own increment, substeps and split segments included (a zero-length
segment gets none).
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, UInt32

from .._scenario.noise import normal_lanes
from .dynamics import Dynamics, rk4_step
from .events import event_steps, sorted_lanes, square_points, square_steps, square_waves
from .integrator import AbstractPlant

# The process noise's counter stream (the measurement noise's counters stay below 2¹⁶);
# split segment j adds j·2¹⁶.
PROCESS_STREAM = 0x80000000


class RK4Plant(AbstractPlant):
    """RK4 over each sample interval in ``substeps`` equal steps; an interval holding an
    event instant of a lane is split there for that lane, so nothing is smeared across a
    step. State: the plant states (lanes). ``per_step``: one flag per interval, "some lane
    may have an instant here" (:func:`~jfdi._plant.events.event_steps`); with square waves
    a branch index, that flag × 2 + "a wave jumps here"
    (:func:`~jfdi._plant.events.square_steps`).

    ``process``, ``key``: process noise (module docstring), per state σ·c_i (lanes; ``None``
    for a state without), or ``None`` (off: the default); see :meth:`with_process_noise`."""

    dynamics: Dynamics
    events: list  # per-lane instants (batch-shaped arrays), possibly empty
    dt: Float[Array, ""]
    batch: tuple = eqx.field(static=True)
    substeps: int = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    t_end: float = eqx.field(static=True)
    process: list | None = None
    key: UInt32[Array, " 2 *batch"] | None = None

    def with_process_noise(self, sigma, key) -> RK4Plant:
        """This plant with process noise of level ``sigma`` (per lane) and the scenarios'
        noise keys ``key`` (2, *batch)."""
        dtype = self.dynamics.dtype
        s = jnp.broadcast_to(jnp.asarray(sigma, dtype), self.batch)
        factors = self.dynamics.model.process_noise_factors()
        process = [None if c == 0 else s * c for c in factors]
        return dataclasses.replace(self, process=process, key=key)

    @property
    def waves(self) -> tuple:
        return square_waves(self.dynamics.model, self.t_end / self.n_steps)

    def init(self, x0: list):
        events = jnp.stack(self.events) if self.events else None
        flags = event_steps(events, self.dt, self)
        if self.waves:  # one branch index: + 1 a wave jumps, + 2 some lane has an instant
            flags = square_steps(self.waves, self.dt, self) + 2 * flags.astype(jnp.int32)
        return list(x0), flags, None

    def step(self, state: list, k, per_step_k):
        return self._interval(state, k, per_step_k)

    def _kick(self, x, h, k, segment: int, s):
        """The process-noise increment after an RK4 step of length ``h`` (substep ``s`` of
        split segment ``segment`` of interval ``k``)."""
        if self.process is None:
            return x
        n = sum(p is not None for p in self.process)
        count = ((k - 1) * self.substeps + s).astype(jnp.uint32)
        stream = PROCESS_STREAM + (segment << 16)
        z = iter(normal_lanes(self.key, count, n, self.dynamics.dtype, stream))
        root = jnp.sqrt(h)
        return [
            xi if si is None else xi + root * si * next(z)
            for xi, si in zip(x, self.process, strict=True)
        ]

    def _substepped(self, x, a, b, k, segment: int = 0):
        # RK4 steps of (b − a)/substeps; a loop, not unrolled, to keep the program small.
        if self.substeps == 1:
            return self._kick(rk4_step(self.dynamics, x, a, b), b - a, k, segment, 0)
        h = (b - a) / self.substeps

        def sub(s, x):
            x = rk4_step(self.dynamics, x, a + s * h, a + (s + 1) * h)
            return self._kick(x, h, k, segment, s)

        return jax.lax.fori_loop(0, self.substeps, sub, x)

    def _chain(self, x, a, pts: list, k, t):
        """From ``a`` through the sorted points ``pts`` to the interval's end t + dt."""
        for j in range(len(pts)):
            x = self._substepped(x, a, pts[j], k, j)
            a = pts[j]
        return self._substepped(x, a, t + self.dt, k, len(pts))

    def _interval(self, x, k, flagged):
        dt = self.dt
        t = (k - 1) * dt
        waves = self.waves

        def plain(x):
            return self._substepped(x, t, t + dt, k)

        def wave_split(x):
            return self._chain(x, t, square_points(waves, t, t + dt), k, t)

        def base(x):
            # Square waves jump in every lane alike: their split is every lane's plain step.
            return jax.lax.cond(flagged % 2 == 1, wave_split, plain, x) if waves else plain(x)

        if not self.events:
            return base(x)

        def split(x):
            # Lanes with an instant inside the interval step onto it; the others keep exactly
            # the plain step, so a scenario's result never depends on its batch-mates. (The
            # per-lane test lives in the branch: unflagged steps never evaluate it.)
            lane_inside = functools.reduce(
                jnp.logical_or, [(e > t) & (e < t + dt) for e in self.events]
            )
            wave_pts = square_points(waves, t, t + dt) if waves else []
            pts = sorted_lanes(
                [jnp.clip(e, t, t + dt) for e in self.events]
                + [jnp.broadcast_to(p, self.batch) for p in wave_pts]
            )
            xs = self._chain(x, jnp.broadcast_to(t, self.batch), pts, k, t)
            xp = base(x)
            return [jnp.where(lane_inside, u, v) for u, v in zip(xs, xp, strict=True)]

        # One precomputed flag per interval: the split runs only where some lane needs it.
        if waves:  # one branch per step (the nested cond stays in the rare lane split)
            # Flags 2 and 3 (an event, with or without a wave edge) take one split branch:
            # a branch per flag compiled the split, the program's largest part, twice.
            return jax.lax.switch(jnp.minimum(flagged, 2), (plain, wave_split, split), x)
        return jax.lax.cond(flagged, split, base, x)
