"""The interface every plant integrator satisfies, so that the simulation loop drives any of
them the same way (as diffrax's ``diffeqsolve`` drives a solver's ``step``):

- ``init(x0) -> (state, per_step, ok)``: the state at sample 0, what the loop feeds each
  iteration (scanned along with the sample index; ``None`` for nothing) and a solver status
  (``None``: the integrator cannot fail);
- ``step(state, k, per_step_k) -> state``: the state at sample k from the one at k − 1;
- ``states(state) -> lanes``: the plant states of a state (one batch-shaped array each).

A fixed-step integrator steps inside the loop (:class:`~jfdi._plant.rk4.RK4Plant`); an
adaptive one may solve first and hand the samples in as ``per_step``
(:class:`~jfdi._plant.adaptive.DiffraxPlant`).
"""

from __future__ import annotations

import abc

import equinox as eqx


class AbstractPlant(eqx.Module):
    """A plant integrator: see the module docstring for the three methods."""

    @abc.abstractmethod
    def init(self, x0: list):
        """``(state, per_step, ok)`` at sample 0 from the initial states ``x0`` (lanes)."""

    @abc.abstractmethod
    def step(self, state, k, per_step_k):
        """The state at sample ``k`` (int32 scalar) from the state at sample k − 1."""

    def states(self, state) -> list:
        """The plant states held by ``state`` (lanes)."""
        return state
