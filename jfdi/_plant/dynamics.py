"""The right-hand side an integrator steps: a model's vector field with time-dependent
parameters and the sources' inputs, in the lane layout (one array per state, batch trailing)."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
from jaxtyping import Array, Float

from .._model.ph import AbstractPortHamiltonian

Lanes = list  # one batch-shaped array per state (or channel)


class Dynamics(eqx.Module):
    """ẋ = f(x, u(t), θ(t)) of ``model``, with ``params(t, side)`` giving θ (a fault profile's
    ``at`` for the plant, constant nominal parameters for a nominal model)."""

    model: AbstractPortHamiltonian
    params: Callable
    dtype: object = eqx.field(static=True)
    actuator: object = None  # an ActuatorFaultPart (the plant's inputs), or None

    def commanded(self, t, side=None) -> Lanes:
        """The sources' nominal values at ``t`` as lanes (what the detector reads); jumps
        switch at ``side`` (default ``t``)."""
        u = self.model.inputs(t, side).astype(self.dtype)
        return [u[k] for k in range(self.model.n_inputs)]

    def inputs(self, t, side=None) -> Lanes:
        """The inputs the plant gets at ``t``: the commanded ones, through the actuator
        faults where there are any."""
        u = self.commanded(t, side)
        return u if self.actuator is None else self.actuator.apply(u, t, side)

    def env(self, t, side) -> tuple[dict, Lanes]:
        """Parameters and inputs at ``t`` (evaluated once per RK stage time)."""
        return self.params(t, side), self.inputs(t, side)

    def field(self, x: Lanes, env) -> Lanes:
        """ẋ at the states ``x`` in the environment ``env`` of :meth:`env`."""
        theta, u = env
        return self.model.evaluate_lanes(x, u, theta)[0]


def _axpy(a, xs: Lanes, ys: Lanes) -> Lanes:
    return [y + a * x for x, y in zip(xs, ys, strict=True)]


def rk4_step(dyn: Dynamics, x: Lanes, a: Float[Array, " *batch"], b: Float[Array, " *batch"]):
    """One classical RK4 step of ``dyn`` from ``a`` to ``b`` (per lane). Jumps of θ and u are
    taken at the step's midpoint side, so a step that ends on a jump instant sees the value
    before it and the next step the value after."""
    h = b - a
    side = a + h / 2
    # Parameters and inputs once per stage time (k2 and k3 share theirs).
    e0, em, e1 = dyn.env(a, side), dyn.env(a + h / 2, side), dyn.env(b, side)
    k1 = dyn.field(x, e0)
    k2 = dyn.field(_axpy(h / 2, k1, x), em)
    k3 = dyn.field(_axpy(h / 2, k2, x), em)
    k4 = dyn.field(_axpy(h, k3, x), e1)
    return [
        xi + h / 6 * (p1 + 2 * p2 + 2 * p3 + p4)
        for xi, p1, p2, p3, p4 in zip(x, k1, k2, k3, k4, strict=True)
    ]


def constant(params: dict) -> Callable:
    """``params`` as a function of (t, side): a model without faults."""
    return lambda t, side=None: params
