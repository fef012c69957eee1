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
        return self.profile(nominal, names).at(t, t_side)

    def profile(self, nominal: dict, names: tuple[str, ...]) -> FaultProfile:
        """The faults as per-lane coefficients, computed once outside the time loop, so that
        each parameter at a time costs one multiply-add per fault slot."""
        dtype = self.value.dtype
        onset, inv, w_abrupt, w_drift, delta = [], [], [], [], []
        for j in range(self.n):
            t0, t1 = self.t0[j], self.t1[j]
            on = self.active[j]
            onset.append(t0)
            inv.append(1 / jnp.where(t1 > t0, t1 - t0, 1.0))
            w_abrupt.append((on & (self.kind[j] == ABRUPT)).astype(dtype))
            w_drift.append((on & (self.kind[j] != ABRUPT)).astype(dtype))
            delta.append(
                {
                    name: jnp.where(on & (self.param[j] == i), self.value[j] - nominal[name], 0.0)
                    for i, name in enumerate(names)
                }
            )
        base = {name: nominal[name] for name in names}
        return FaultProfile(base, onset, inv, w_abrupt, w_drift, delta)


class FaultProfile(eqx.Module):
    """Parameters as functions of time: θ(t) = θ_plant + Σ_j s_j(t)·Δ_j, with s_j the fault
    slot's switch (abrupt: a step at t0; drift: a ramp from t0 to t1), Δ_j its change."""

    base: dict
    onset: list
    inv_duration: list
    w_abrupt: list
    w_drift: list
    delta: list

    def at(self, t, t_side=None) -> dict:
        ts = t if t_side is None else t_side
        dtype = next(iter(self.base.values())).dtype if self.base else jnp.float64
        # Blends of 0/1 weights, not selects: the batch loop body stays arithmetic.
        steps = []
        for j in range(len(self.onset)):
            t0 = self.onset[j]
            ramp = jnp.clip((t - t0) * self.inv_duration[j], 0.0, 1.0)
            steps.append(self.w_abrupt[j] * (ts >= t0).astype(dtype) + self.w_drift[j] * ramp)
        out = {}
        for name, base in self.base.items():
            v = base
            for j, sj in enumerate(steps):
                v = v + sj * self.delta[j][name]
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
