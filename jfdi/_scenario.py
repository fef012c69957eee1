"""Fault scenarios as arrays: parametric faults, measurement noise, plant parameters."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, UInt32

ABRUPT = 0
DRIFT = 1
KINDS = {"abrupt": ABRUPT, "drift": DRIFT}


class Faults(eqx.Module):
    """Parametric faults, one per entry of the ``fault`` axis (any trailing batch axes).

    ``param`` indexes the model's parameters; ``kind`` is 0 (abrupt: step to ``value`` at
    ``t0``) or 1 (drift: linear ramp from the plant's value at ``t0`` to ``value`` at ``t1``,
    held after); ``active`` switches an entry off (healthy scenarios keep the same shapes).
    """

    param: Int[Array, " fault *batch"]
    kind: Int[Array, " fault *batch"]
    value: Float[Array, " fault *batch"]
    t0: Float[Array, " fault *batch"]
    t1: Float[Array, " fault *batch"]
    active: Bool[Array, " fault *batch"]

    @classmethod
    def none(cls, n: int = 1) -> Faults:
        """``n`` inactive fault slots (a healthy scenario)."""
        z = jnp.zeros((n,))
        return cls(jnp.zeros((n,), int), jnp.zeros((n,), int), z, z, z, jnp.zeros((n,), bool))

    @property
    def n(self) -> int:
        return self.param.shape[0]

    def params_at(self, nominal: dict, names: tuple[str, ...], t, t_side=None) -> dict:
        """Plant parameters at time ``t``. Abrupt faults switch on at ``t_side >= t0``
        (``t_side`` defaults to ``t``): integrating a step that ends exactly on an onset
        passes the substep's midpoint, so the step sees the value on its own side."""
        ts = t if t_side is None else t_side
        dtype = self.value.dtype
        # Per fault slot, elementwise (a Python loop, not a reduction over the slot axis: the
        # batch kernel stays one fused loop body).
        steps = []
        for j in range(self.n):
            t0, t1 = self.t0[j], self.t1[j]
            ramp = jnp.clip((t - t0) / jnp.where(t1 > t0, t1 - t0, 1.0), 0.0, 1.0)
            sj = jnp.where(self.kind[j] == ABRUPT, (ts >= t0).astype(dtype), ramp)
            steps.append(jnp.where(self.active[j], sj, 0.0))
        out = {}
        for i, name in enumerate(names):
            base = nominal[name]
            v = base
            for j in range(self.n):
                v = v + jnp.where(self.param[j] == i, steps[j] * (self.value[j] - base), 0.0)
            out[name] = v
        return out


class Scenario(eqx.Module):
    """One scenario (or a batch, with trailing batch axes on every leaf).

    ``plant_params``: the plant's own parameter values before any fault (the model's values,
    or drawn around them for model uncertainty; the detector always uses the model's);
    ``faults``; ``sigma``: noise σ per measured channel (states, then port outputs);
    ``key``: the scenario's noise key (see ``scenario_keys``).
    """

    plant_params: dict[str, Float[Array, " *batch"]]
    faults: Faults
    sigma: Float[Array, " channel *batch"]
    key: UInt32[Array, " 2 *batch"]
