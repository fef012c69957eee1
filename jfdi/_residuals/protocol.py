"""What a residual family is, for the simulation loop: an object with

- ``init(sample0) -> state``: the family's loop state at sample 0;
- ``step(state, sample, k) -> state``: the state at sample ``k`` from the one at k − 1;
- ``value(state) -> residual``: the residual at the state's sample (lanes, or one lane);
- ``record(state, sample) -> {name: array}``: what a trajectory may keep of it at the
  state's sample;
- ``components(state) -> lanes``: its component residuals, the list its statistics reduce
  (by default :meth:`value` as a list);
- ``checks(state) -> {kind: lanes}``: after the last sample, the lanes that must be finite,
  by the kind of failure a non-finite one is (``jfdi._registry.CHECKS``; default none);
- ``reductions(state) -> {field: lanes}``: after the last sample, the per-scenario results
  the family gives (fields of ``jfdi._simulate.loop.Summary``; default none).

States are equinox Modules with named fields, in the lane layout (one batch-shaped array per
state, batch trailing), so a family is elementwise over the lanes and any number of families
run in one fused loop. A :class:`Sample` is what every family reads: the measurements and the
nominal model evaluated on them once per sample, and the previous sample's measured states
(the loop carries them once, for every family and the monitor). A sensed model's sample
also holds the detectors' readings and the inputs' time derivatives; its measured states
are those rebuilt from the readings, and there are none (empty lists) when the detectors
do not determine every state.
"""

from __future__ import annotations

import abc
import dataclasses

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._model.ph import AbstractPortHamiltonian


class Sample(eqx.Module):
    """One sample as the residuals see it (lists are lanes)."""

    t: Float[Array, ""]  # the sample's time
    x_meas: list  # measured states
    x_prev: list  # measured states at the previous sample (sample 0: its own)
    y_meas: list  # measured port outputs
    u: list  # inputs
    xdot: list  # nominal vector field at (x_meas, u)
    p_diss: Float[Array, " *batch"]  # nominal dissipated power at x_meas (NaN: no x_meas)
    readings: list = eqx.field(default_factory=list)  # the detectors' (sensed models)
    u_dot: list = eqx.field(default_factory=list)  # du/dt (sensed models; else empty)


def nominal_sample(
    model: AbstractPortHamiltonian,
    nominal: dict,
    t,
    x_meas,
    y_meas,
    u,
    x_prev=None,
    *,
    readings=(),
    u_dot=(),
) -> Sample:
    """The :class:`Sample` of measurements at time ``t``, the nominal model evaluated once.

    - ``model``, ``nominal``: the detector's model and its parameters.
    - ``t``: the sample's time; ``x_meas``, ``y_meas``, ``u``: the measurements (lanes);
      ``x_meas`` empty when the sensors do not determine the states (no ``xdot`` then, and
      ``p_diss`` NaN).
    - ``x_prev``: the previous sample's measured states (default ``x_meas``: sample 0).
    - ``readings``, ``u_dot``: a sensed model's detector readings and the inputs' time
      derivatives (lanes).
    """
    if x_meas:
        xdot, _, pd = model.evaluate_lanes(x_meas, u, nominal)
        p = sum(pd.values()) if pd else jnp.zeros_like(x_meas[0])
    else:
        xdot, p = [], jnp.full_like(jnp.asarray(t), jnp.nan)
    x_prev = x_meas if x_prev is None else x_prev
    return Sample(t, x_meas, x_prev, y_meas, u, xdot, p, list(readings), list(u_dot))


@dataclasses.dataclass(frozen=True)
class PartContext:
    """What a residual family's loop part is built from (its registry entry names the
    builder, ``jfdi._registry.Family.part``).

    - ``model``, ``nominal``: the detector's model and parameters (arrays of the loop's
      dtype); ``dt``: the sample period (array); ``batch``: the lanes' shape.
    - ``detector``: the detection settings (``jfdi._simulate.config.Detector``: window, form,
      bias correction); ``corrected``: the trapezoid's end correction.
    - ``sigma_x``: the measured states' noise σ (lanes; rebuilt states': θ·σ of the reading).
    - ``sigma_process``: each state's process-noise σ per √s (lanes: the scenario's level
      times the state's factor; zeros without process noise, and on recorded data).
    - ``options``: {family: {key: values}}, the families' ``[detector.NAME]`` part settings
      (``jfdi._registry.Family.options``; empty where none is given).
    """

    model: AbstractPortHamiltonian
    nominal: dict
    dt: object
    batch: tuple
    detector: object
    corrected: bool
    sigma_x: list
    sigma_process: list = dataclasses.field(default_factory=list)
    options: dict = dataclasses.field(default_factory=dict)


class AbstractResidual(eqx.Module):
    """A residual family: see the module docstring."""

    @abc.abstractmethod
    def init(self, sample0: Sample):
        """The family's state at sample 0."""

    @abc.abstractmethod
    def step(self, state, sample: Sample, k):
        """The state at sample ``k`` (int32 scalar; ``sample`` is sample k)."""

    @abc.abstractmethod
    def value(self, state):
        """The residual at ``state``'s sample."""

    @abc.abstractmethod
    def record(self, state, sample: Sample) -> dict:
        """Named arrays a trajectory may keep at ``state``'s sample ``sample``."""

    def components(self, state) -> list:
        """The family's component residuals at ``state``'s sample, a list of lanes (what
        its statistics reduce): :meth:`value` as a list."""
        v = self.value(state)
        return list(v) if isinstance(v, list | tuple) else [v]

    def checks(self, state) -> dict:
        """``{kind: lanes}`` (kinds of ``jfdi._registry.CHECKS``): lanes of ``state`` after
        the last sample that must be finite."""
        return {}

    def reductions(self, state) -> dict:
        """``{field: lanes}``: the per-scenario results of ``state`` after the last sample
        (``Summary`` fields: one lane, or a list of lanes for a field with rows)."""
        return {}
