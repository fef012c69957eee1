"""Where the time loop's samples come from: a simulated plant and its sensors, or a recording.
The loop body is the same for both (as dynamax filters data the way it filters samples); only
the source differs. A source is an object with

- ``init() -> (state, per_step, ok, x, observation)``: its state at sample 0, what the loop
  scans along with the sample index (``None``: nothing), a solver status (``None``: it cannot
  fail), the plant states at sample 0 and sample 0's observation;
- ``step(state, k, per_step_k) -> (state, x, observation)``: sample ``k`` from the state at
  sample k − 1.

``x`` is the plant's states (lanes; a recording's are its measured ones, or those its
readings rebuild): the loop checks that they stay finite and a trajectory may keep them. An
observation is ``(x_meas, y_meas, u, readings, u_dot)`` (lanes; :meth:`Sensors.observe`).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._plant.integrator import AbstractPlant
from .._plant.measure import Sensors, rebuilt_observation


class AbstractSource(eqx.Module):
    """A source of samples: see the module docstring for the two methods."""

    @abc.abstractmethod
    def init(self):
        """``(state, per_step, ok, x, observation)`` at sample 0."""

    @abc.abstractmethod
    def step(self, state, k, per_step_k):
        """``(state, x, observation)`` at sample ``k`` (int32 scalar)."""


class PlantState(eqx.Module):
    """A simulated plant's loop state."""

    plant: object  # the integrator's state
    noise: list  # the next sample's normals, packed: drawn one step ahead (see step)
    held: list | None  # sensor faults: each channel's value at its stuck onset (None: none)


class PlantSource(AbstractSource):
    """A plant integrator from the initial states ``x0`` (lanes), measured by ``sensors``."""

    plant: AbstractPlant
    sensors: Sensors
    x0: list

    def _observe(self, x, k, noise, held):
        if self.sensors.faults is None:
            return self.sensors.observe(x, k, noise), held
        return self.sensors.observe_faulty(x, k, noise, held)

    def init(self):
        plant0, per_step, ok = self.plant.init(self.x0)
        k0 = jnp.asarray(0, jnp.int32)
        noise0, noise1 = self.sensors.normals_pair(k0)
        obs, held = self._observe(self.x0, k0, noise0, None)
        return PlantState(plant0, noise1, held), per_step, ok, self.x0, obs

    def step(self, state: PlantState, k, per_step_k):
        plant = self.plant.step(state.plant, k, per_step_k)
        x = self.plant.states(plant)
        obs, held = self._observe(x, k, state.noise, state.held)
        # Sample k + 1's normals, carried as loop state: computed once; drawn where they are
        # used, XLA fuses (recomputes) the integer hash into each of their consumers.
        return PlantState(plant, self.sensors.normals(k + 1), held), x, obs


def _lanes(a) -> list:
    return [a[i] for i in range(a.shape[0])]


class RecordSource(AbstractSource):
    """Recorded samples, (channel, sample) each: the measured states ``x``, port outputs
    ``y`` and inputs ``u`` of a model without detectors, or a sensed model's ``readings``
    and inputs (its observation as :class:`Sensors` makes it from noisy readings: the states
    they determine rebuilt with the ``nominal`` parameters, the inputs' time derivatives
    those of the ``model``'s played sources)."""

    model: object
    nominal: dict
    dt: Float[Array, ""]
    u: Float[Array, "input sample"]
    x: Float[Array, "state sample"] | None = None
    y: Float[Array, "output sample"] | None = None
    readings: Float[Array, "detector sample"] | None = None

    def _columns(self) -> tuple:
        if self.readings is not None:
            return (self.readings, self.u)
        return (self.x, self.y, self.u)

    def _observe(self, k, columns):
        if self.readings is None:
            x, y, u = (_lanes(c) for c in columns)
            return x, (x, y, u, [], [])
        r, u = (_lanes(c) for c in columns)
        u_dot = [jnp.asarray(v, self.dt.dtype) for v in self.model.input_rates(k * self.dt)]
        obs = rebuilt_observation(self.model, self.nominal, u, r, u_dot)
        return obs[0], obs

    def init(self):
        columns = self._columns()
        x, obs = self._observe(jnp.asarray(0, jnp.int32), tuple(c[:, 0] for c in columns))
        per_step = tuple(c[:, 1:].T for c in columns)
        return None, per_step, None, x, obs

    def step(self, state, k, per_step_k):
        x, obs = self._observe(k, per_step_k)
        return state, x, obs
