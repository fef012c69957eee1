"""The ARR residuals' sensitivities to one parameter, for the ``directed`` statistic: s_i(t) =
∂r_i/∂θ, the ARR family (:mod:`jfdi._residuals.arr`) differentiated in forward mode
(``jax.jvp`` through each step, its integrals and restarts included) with respect to the
nominal θ, at fixed initial values of its integrated variables.

The sensitivities are evaluated on **fused readings**: a reading whose rate is also read (a
derivative detector on the same variable: a speed and an acceleration) is replaced by the
steady-state Kalman filter of the random walk y_k = y_{k−1} + dt·(ẏ_{k−1} + ẏ_k)/2 observed
through y, with per-step variance q = (σ_ẏ·dt)² and reading variance σ_y²: gain K =
P/(P + σ_y²), P = (q + √(q² + 4·q·σ_y²))/2 (a complementary filter of time constant ≈ dt/K;
K = 1 where y is noise-free). A sensitivity multiplies the designed fault into the residual's
expected change, so its noise would spread the statistic's drift; on the friction rig
(σ = 0.01 against |ω| ≤ 0.03 rad/s) the raw speed made the directed statistic slower than the
CUSUM, the fused one faster (benchmarks/friction_bound.py). Other readings enter as read.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .arr import ArrResidual, ArrState
from .protocol import AbstractResidual, Sample


class SensitivityState(eqx.Module):
    """The loop state: each fused reading and its rate reading at that sample, and the ARR
    family on the fused readings with its tangent (∂/∂θ)."""

    fused: list
    rate: list
    primal: ArrState
    tangent: ArrState


class ArrSensitivity(AbstractResidual):
    """∂r_i/∂θ of the ARR family (module docstring).

    - ``arr``: the ARR family; ``parameter``: θ's name (static).
    - ``pairs``: (reading, its rate's reading) detector indices, fused (static).
    - ``gain``: per pair, the Kalman gain K (lanes: σ varies per scenario).
    """

    arr: ArrResidual
    parameter: str = eqx.field(static=True)
    pairs: tuple = eqx.field(static=True)
    gain: list

    def _fused_sample(self, sample: Sample, fused: list) -> Sample:
        readings = list(sample.readings)
        for (i, _), y in zip(self.pairs, fused, strict=True):
            readings[i] = y
        return eqx.tree_at(lambda s: s.readings, sample, readings)

    def _direction(self) -> dict:
        """The tangent of the nominal parameters: 1 on θ, 0 elsewhere."""
        nom = self.arr.nominal
        return {
            k: jnp.ones_like(v) if k == self.parameter else jnp.zeros_like(v)
            for k, v in nom.items()
        }

    def _with(self, nominal) -> ArrResidual:
        return eqx.tree_at(lambda a: a.nominal, self.arr, nominal)

    def init(self, sample0: Sample) -> SensitivityState:
        fused = [sample0.readings[i] for i, _ in self.pairs]
        rate = [sample0.readings[j] for _, j in self.pairs]
        s0 = self._fused_sample(sample0, fused)
        primal, tangent = jax.jvp(
            lambda nom: self._with(nom).init(s0), (self.arr.nominal,), (self._direction(),)
        )
        return SensitivityState(fused, rate, primal, tangent)

    def step(self, state: SensitivityState, sample: Sample, k) -> SensitivityState:
        dt = self.arr.dt
        fused, rate = [], []
        for (i, j), y, d0, g in zip(self.pairs, state.fused, state.rate, self.gain, strict=True):
            d1 = sample.readings[j]
            pred = y + dt * 0.5 * (d0 + d1)
            fused.append(pred + g * (sample.readings[i] - pred))
            rate.append(d1)
        s = self._fused_sample(sample, fused)
        primal, tangent = jax.jvp(
            lambda nom, st: self._with(nom).step(st, s, k),
            (self.arr.nominal, state.primal),
            (self._direction(), state.tangent),
        )
        return SensitivityState(fused, rate, primal, tangent)

    def value(self, state: SensitivityState) -> list:
        """∂r_i/∂θ per ARR (lanes), at the state's sample."""
        return state.tangent.residual

    def record(self, state: SensitivityState, sample: Sample) -> dict:
        return {"sensitivity": state.tangent.residual}  # jfdi._simulate.loop.SENSITIVITY


def fusion_pairs(model) -> tuple:
    """(reading, rate reading) detector indices: each non-derivative detector with the first
    derivative detector on the same variable."""
    vars_, deriv = model.detector_vars, model.detector_derivative
    out = []
    for i, (v, d) in enumerate(zip(vars_, deriv, strict=True)):
        if d:
            continue
        j = next(
            (j for j, (w, e) in enumerate(zip(vars_, deriv, strict=True)) if e and w == v), None
        )
        if j is not None:
            out.append((i, j))
    return tuple(out)


def kalman_gain(sigma_y, sigma_rate, dt):
    """The steady-state gain of the fusion (module docstring), elementwise: 1 where the
    reading is noise-free (both readings too), 0 where only the rate reading is."""
    q = (sigma_rate * dt) ** 2
    r = sigma_y**2
    p = 0.5 * (q + jnp.sqrt(q * q + 4.0 * q * r))
    return jnp.where(p + r > 0, p / jnp.where(p + r > 0, p + r, 1.0), 1.0)


def arr_sensitivity(model, arr: ArrResidual, parameter: str, sigma: list, dt) -> ArrSensitivity:
    """The sensitivity part of ``arr`` to ``parameter`` (``sigma``: each detector's σ, lanes;
    ``dt``: the sample period, an array)."""
    pairs = fusion_pairs(model)
    gain = [kalman_gain(sigma[i], sigma[j], dt) for i, j in pairs]
    return ArrSensitivity(arr, parameter, pairs, gain)
