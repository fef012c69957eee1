"""The energy residual R_d(t) = ∫₀ᵗ (yᵀu − P_diss) dt − [H(x(t)) − H(x(0))] on the measured
samples and the nominal model: zero for a healthy plant (to the quadrature error), and the
fault's energetic footprint otherwise (Fantuzzi & Secchi). Optionally minus the mean bias that
measurement noise on the states adds to the dissipated power."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._model.ph import AbstractPortHamiltonian
from .protocol import AbstractResidual, PartContext, Sample
from .quadrature import Quadrature, schedule

Lane = Float[Array, " *batch"]


def noise_bias_weights(model: AbstractPortHamiltonian, params=None) -> Float[Array, " state"]:
    """w with E[P_diss(x + n)] − P_diss(x) = Σ_i w_i σ_i² for noise n ~ N(0, diag σ²) on the
    states: w = diag(H_xx R H_xx), exact for quadratic H and state-independent R.

    - ``model``: the port-Hamiltonian model (its ``x0`` is where H_xx and R are taken).
    - ``params``: its parameters (default ``model.params``).
    """
    p = model.params if params is None else params
    x0 = model.x0
    hxx = jax.hessian(lambda x: model.hamiltonian(x, p))(x0)
    _, R, _ = model.structure(x0, p)
    return jnp.diag(hxx @ R @ hxx)


class EnergyState(eqx.Module):
    """R_d's loop state."""

    energy: Lane  # trapezoid ∫ (yᵀu − P_diss)
    energy_in: Lane  # trapezoid ∫ |yᵀu| (the scale thresholds are set against)
    power: Quadrature  # of yᵀu − P_diss
    power_in: Quadrature  # of |yᵀu|
    h0: Lane  # H at sample 0
    residual: Lane  # R_d at the state's sample


def supplied_power(sample: Sample, batch, dtype) -> Lane:
    """yᵀu of a sample (zero for a model without inputs)."""
    if not sample.u:
        return jnp.zeros(batch, dtype)
    return sum(yi * ui for yi, ui in zip(sample.y_meas, sample.u, strict=True))


def energy_part(ctx: PartContext) -> EnergyResidual:
    """The energy family's loop part (``jfdi._registry``): R_d, with the noise bias removed
    where the detection settings ask for it."""
    bias = None
    if ctx.detector.bias_correction:
        w = noise_bias_weights(ctx.model).astype(ctx.dt.dtype)
        bias = sum(w[i] * ctx.sigma_x[i] ** 2 for i in range(ctx.model.n_states))
    return EnergyResidual(ctx.model, ctx.nominal, ctx.dt, bias, ctx.batch, ctx.corrected)


class EnergyResidual(AbstractResidual):
    """R_d, with the trapezoid rule and optionally its end correction (``corrected``), and
    optionally minus the noise bias c·t (``bias``: c = Σ_i w_i σ_i², or ``None``)."""

    model: AbstractPortHamiltonian
    nominal: dict
    dt: Float[Array, ""]
    bias: Lane | None
    batch: tuple = eqx.field(static=True)
    corrected: bool = eqx.field(static=True)

    def init(self, sample0: Sample) -> EnergyState:
        s0 = supplied_power(sample0, self.batch, self.dt.dtype)
        zeros = jnp.zeros(self.batch, self.dt.dtype)
        return EnergyState(
            energy=zeros,
            energy_in=zeros,
            power=Quadrature.start(s0 - sample0.p_diss, self.corrected),
            power_in=Quadrature.start(jnp.abs(s0), False),
            h0=self.model.hamiltonian_lanes(sample0.x_meas, self.nominal),
            residual=zeros,
        )

    def step(self, state: EnergyState, sample: Sample, k) -> EnergyState:
        dt = self.dt
        s = supplied_power(sample, self.batch, dt.dtype)
        s_abs = jnp.abs(s)
        g = s - sample.p_diss
        e = state.energy + state.power.increment(g, dt)
        ein = state.energy_in + state.power_in.increment(s_abs, dt)
        rd = e - (self.model.hamiltonian_lanes(sample.x_meas, self.nominal) - state.h0)
        if self.bias is not None:
            rd = rd + self.bias * sample.t
        at1, at2, _, _ = schedule(k, 0, dt.dtype)  # R_d never restarts
        power, correction = state.power.advance(g, dt, at1, at2)
        if correction is not None:
            rd = rd - correction
        power_in, _ = state.power_in.advance(s_abs, dt, at1, at2)
        return EnergyState(e, ein, power, power_in, state.h0, rd)

    def value(self, state: EnergyState) -> Lane:
        return state.residual

    def record(self, state: EnergyState, sample: Sample) -> dict:
        return {"R_d": state.residual}

    def checks(self, state: EnergyState) -> dict:
        return {"energy": [state.residual, state.energy_in]}

    def reductions(self, state: EnergyState) -> dict:
        return {"energy_in": state.energy_in, "rd_final": state.residual}
