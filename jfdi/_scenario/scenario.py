"""Scenarios: a model's plant parameters, its faults, the measurement noise and the noise key,
built from readable fault specs (one scenario) or stacked into a batch."""

from __future__ import annotations

import jax
import numpy as np

from .. import _validate as V
from .._errors import JfdiInputError
from .._host import device_array, device_stack
from .faults import Scenario, make_channel_faults, make_faults
from .noise import scenario_keys

__all__ = ["Scenario", "channel_sigma", "make_scenario", "stack_scenarios"]


def channel_sigma(model, noise):
    """σ per measured channel (rows; trailing batch axes kept) from ``noise``: for a model
    without detectors a scalar level for every channel or one σ per channel (states, then
    port outputs); for a sensed model a scalar level times each detector's ``noise``
    factor, or one σ per detector (in ``detector_names`` order, factors not applied)."""
    names = model.detector_names
    if not names:
        nch = model.n_states + model.n_inputs
        return device_array(np.broadcast_to(np.asarray(noise, float), (nch,)))
    level = np.asarray(noise, float)
    if level.ndim == 0:
        return device_array(level * np.asarray(model.detector_noise, float))
    if level.shape[0] != len(names):
        raise JfdiInputError(
            f"noise: a scalar level or one σ per detector ({', '.join(names)}); got "
            f"{level.shape[0]} values"
        )
    return device_array(level)


def make_scenario(
    model,
    faults=(),
    *,
    noise=0.0,
    seed: int = 0,
    index: int = 0,
    plant_params: dict | None = None,
    process: float = 0.0,
) -> Scenario:
    """One scenario.

    - ``faults``: :class:`FaultSpec` list (absolute values).
    - ``noise``: σ for every measured channel (scalar) or per channel (states, then port
      outputs); for a sensed model, a level times each detector's ``noise`` factor
      (scalar) or one σ per detector (see :func:`channel_sigma`).
    - ``seed``, ``index``: the noise key (see ``scenario_keys``).
    - ``plant_params``: the plant's own values (default: the model's).
    - ``process``: the process-noise σ (per √s; run with ``SimConfig(process=True)``).
    """
    sigma = channel_sigma(model, noise)
    values = np.asarray(sigma)
    if not np.isfinite(values).all() or (values < 0).any():
        raise JfdiInputError(f"noise σ must be finite and >= 0 (got {noise!r})")
    try:
        process = V.number(process, low=0)
    except V.Invalid as e:
        raise JfdiInputError(f"process noise σ {e}") from None
    params = dict(model.params)
    if plant_params:
        params.update({k: device_array(v, float) for k, v in plant_params.items()})
    key = scenario_keys(seed, index)
    faults = list(faults)
    sensor, actuator = make_channel_faults(model, faults)
    return Scenario(
        params,
        make_faults(model, faults),
        sigma,
        key,
        device_array(process, float),
        sensor,
        actuator,
    )


def stack_scenarios(scenarios) -> Scenario:
    """Stack scenarios (same model and fault-slot count) along a new trailing batch axis."""
    return jax.tree.map(lambda *xs: device_stack(xs, axis=-1), *scenarios)
