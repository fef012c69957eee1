"""The adaptive plant integrator: diffrax Tsit5 with the event instants as jump times (square
waves' jumps listed over the horizon), solved before the loop and fed to it sample by sample
(one scenario; vmap for more). No process noise (``SimConfig`` refuses it)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .dynamics import Dynamics
from .events import square_waves
from .integrator import AbstractPlant


class DiffraxPlant(AbstractPlant):
    """State: the plant states at the current sample. ``per_step``: the solved states at the
    samples 1..N. ``ok``: whether the solve succeeded (else the states are NaN)."""

    dynamics: Dynamics
    events: list  # per-scenario instants (scalars), possibly empty
    dt: float = eqx.field(static=True)
    t_end: float = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)

    def init(self, x0: list):
        xs, ok = self._solve(x0)
        return list(x0), xs, ok

    def step(self, state, k, per_step_k):
        return list(per_step_k)

    def _solve(self, x0):
        # diffrax loads only when this integrator is used.
        import diffrax

        if x0[0].ndim != 0:
            raise ValueError("the diffrax plant integrator takes one scenario; vmap it for batches")
        dyn = self.dynamics
        jumps = list(self.events)
        jumps += [
            jnp.asarray(w.times(self.t_end), dyn.dtype) for w in square_waves(dyn.model, self.dt)
        ]
        events = jnp.concatenate([jnp.reshape(e, -1) for e in jumps]) if jumps else None
        ts = jnp.arange(1, self.n_steps + 1, dtype=dyn.dtype) * self.dt
        term = diffrax.ODETerm(lambda t, x, args: tuple(dyn.field(list(x), dyn.env(t, t))))
        pid = diffrax.PIDController(rtol=self.rtol, atol=self.atol)
        controller = pid if events is None else diffrax.ClipStepSizeController(pid, jump_ts=events)
        sol = diffrax.diffeqsolve(
            term,
            diffrax.Tsit5(),
            0.0,
            self.t_end,
            self.dt / 4,
            tuple(x0),
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=controller,
            max_steps=16 * self.n_steps + 4096,
            throw=False,
        )
        ok = sol.result == diffrax.RESULTS.successful
        return tuple(jnp.where(ok, y, jnp.nan) for y in sol.ys), ok
