"""The state (isolation) residuals r_i, one per state, whose pattern over the states points at
the faulty parameter:

- measured form: r(t) = x_m(t) − x_m(t_s) − ∫_{t_s}^t f(x_m, u, θ_nom) dt, the nominal vector
  field on the measured states, restarted every ``window`` samples (t_s: the last restart);
  under it a single fault shows exactly its structural signature;
- parallel form: r = x_m − x̂ with x̂ a free-running nominal model driven by the inputs; a
  fault spreads through the coupling.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._plant.dynamics import Dynamics, constant, rk4_step
from .protocol import AbstractResidual, PartContext, Sample
from .quadrature import Quadrature, schedule


def state_part(ctx: PartContext) -> AbstractResidual:
    """The state family's loop part (``jfdi._registry``): the measured or the parallel form,
    as the detection settings say."""
    if ctx.detector.form == "measured":
        return MeasuredResidual(ctx.dt, ctx.batch, ctx.detector.window, ctx.corrected)
    dynamics = Dynamics(ctx.model, constant(ctx.nominal), ctx.dt.dtype)
    return ParallelResidual(dynamics, ctx.dt, ctx.batch)


class MeasuredState(eqx.Module):
    """The measured form's loop state (lists: one lane per state)."""

    total: list  # x_m − x_m(t_s) − trapezoid ∫ f, since the last restart
    field: tuple  # a Quadrature of each f_i
    residual: list  # r at the state's sample (with the end correction)


class MeasuredResidual(AbstractResidual):
    """The measured form (see the module docstring)."""

    dt: Float[Array, ""]
    batch: tuple = eqx.field(static=True)
    window: int | Int[Array, ""]  # restart period in samples (0: never): an int, or data
    corrected: bool = eqx.field(static=True)

    def init(self, sample0: Sample) -> MeasuredState:
        zl = [jnp.zeros(self.batch, self.dt.dtype)] * len(sample0.x_meas)
        field = tuple(Quadrature.start(f, self.corrected) for f in sample0.xdot)
        return MeasuredState(zl, field, zl)

    def step(self, state: MeasuredState, sample: Sample, k) -> MeasuredState:
        dt = self.dt
        at1, _, first2, restart = schedule(k, self.window, dt.dtype)
        total, field, r = [], [], []
        xm, f = sample.x_meas, sample.xdot
        for i, q in enumerate(state.field):
            ri = state.total[i] + (xm[i] - sample.x_prev[i]) - q.increment(f[i], dt)
            if restart is not None:
                ri = ri * (1 - restart)
            total.append(ri)
            q, correction = q.advance(f[i], dt, at1, first2, restart)
            field.append(q)
            if correction is not None:
                # r = x − ∫ f: the trapezoid's correction enters with the opposite sign.
                ri = ri + correction
            r.append(ri)
        return MeasuredState(total, tuple(field), r)

    def value(self, state: MeasuredState) -> list:
        return state.residual

    def record(self, state: MeasuredState, sample: Sample) -> dict:
        x_h = [a - b for a, b in zip(sample.x_meas, state.residual, strict=True)]
        return {"r": state.residual, "x_H": x_h}


class ParallelState(eqx.Module):
    """The parallel form's loop state (lists: one lane per state)."""

    estimate: list  # x̂ at the state's sample
    residual: list  # x_m − x̂


class ParallelResidual(AbstractResidual):
    """The parallel form (see the module docstring): x̂ by one RK4 step per sample."""

    nominal: Dynamics  # the nominal model with the sources' inputs
    dt: Float[Array, ""]
    batch: tuple = eqx.field(static=True)

    def init(self, sample0: Sample) -> ParallelState:
        zl = [jnp.zeros(self.batch, self.dt.dtype)] * len(sample0.x_meas)
        return ParallelState(sample0.x_meas, zl)

    def step(self, state: ParallelState, sample: Sample, k) -> ParallelState:
        a = sample.t - self.dt
        xh = rk4_step(self.nominal, state.estimate, a, a + self.dt)
        r = [m - h for m, h in zip(sample.x_meas, xh, strict=True)]
        return ParallelState(xh, r)

    def value(self, state: ParallelState) -> list:
        return state.residual

    def record(self, state: ParallelState, sample: Sample) -> dict:
        return {"r": state.residual, "x_H": state.estimate}
