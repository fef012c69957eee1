"""The Kalman family: the normalised innovations of an extended Kalman filter on the nominal
model, one per state.

The filter runs on the measured states (a sensed model's: those rebuilt from its readings),
sample by sample:

- predict: x̂⁻ = Φ(x̂), Φ one RK4 step of the nominal vector field over the sample period
  (the inputs as the model's signals give them), P⁻ = F P Fᵀ + Q with F = ∂Φ/∂x at x̂ (the
  step's own Jacobian, by ``jax.linearize``: exact for the discrete map, not I + dt·∂f/∂x);
- update: ν = x_meas − x̂⁻, S = P⁻ + R, K = P⁻ S⁻¹, x̂ = x̂⁻ + K ν, and P in Joseph form,
  (I − K) P⁻ (I − K)ᵀ + K R Kᵀ, which stays symmetric and positive where the plain form
  loses it to rounding.

R = diag(σ_i²): the measured states' noise (a rebuilt state's θ·σ of its reading); Q =
diag(q_i²·dt), q_i the process noise σ per √s of the state (the scenario's level times the
state's factor; none on recorded data). ``[detector.kalman] measurement_sigma`` and
``process_sigma`` (one σ, or one per state) replace them: the filter's tuning, as EKF users
set it (a model error the process noise does not cover, a sensor noisier than the study's).
Both are floored at ``VARIANCE_FLOOR`` so that a noise-free run divides by no zero. The
filter starts at the first measurement with P = R.

The residual of component i is ν_i/√S_ii: on healthy data, with the model and the
covariances right, a white sequence of unit variance (the filter's consistency test). A
fault makes it biased or correlated; the registered statistics read it as it is (the
family is ``white``: no increments are taken).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._plant.dynamics import Dynamics, constant, rk4_step
from .protocol import AbstractResidual, PartContext, Sample

# The smallest variance of a measurement or a process step (state units²): a noise-free run
# keeps S invertible. Far below any noise a sensor has, so it changes no noisy run.
VARIANCE_FLOOR = 1e-24


def kalman_part(ctx: PartContext) -> AbstractResidual:
    """The Kalman family's loop part (``jfdi._registry``)."""
    dtype = ctx.dt.dtype
    zeros = [jnp.zeros(ctx.batch, dtype)] * ctx.model.n_states

    def variances(sigmas, per):
        # (*batch, state): the layout of the step's batched matrix algebra, built once.
        v = [jnp.broadcast_to(s, ctx.batch) ** 2 * per for s in sigmas or zeros]
        return jnp.maximum(jnp.stack(v, -1), VARIANCE_FLOOR).astype(dtype)

    given = ctx.options.get("kalman", {})
    n = ctx.model.n_states

    def sigma(key, default):
        # ``[detector.kalman] KEY``: one σ for every state, or one per state.
        if key not in given:
            return default
        values = jnp.broadcast_to(jnp.asarray(given[key], dtype).reshape(-1), (n,))
        return [values[i] for i in range(n)]

    r = variances(sigma("measurement_sigma", ctx.sigma_x), 1.0)
    q = variances(sigma("process_sigma", ctx.sigma_process), ctx.dt)
    dynamics = Dynamics(ctx.model, constant(ctx.nominal), dtype)
    return KalmanResidual(dynamics, ctx.dt, r, q, ctx.batch)


class KalmanState(eqx.Module):
    """The filter's loop state."""

    estimate: list  # x̂ after the update (lanes, one per state)
    cov: Float[Array, " state state *batch"]  # P after the update
    residual: list  # ν_i/√S_ii (lanes)


def _batch_first(a):
    """(n, n, *batch) → (*batch, n, n)."""
    return jnp.moveaxis(a, (0, 1), (-2, -1))


def _batch_last(a):
    return jnp.moveaxis(a, (-2, -1), (0, 1))


class KalmanResidual(AbstractResidual):
    """An extended Kalman filter's normalised innovations (see the module docstring)."""

    nominal: Dynamics  # the nominal model with the sources' inputs
    dt: Float[Array, ""]
    r: Float[Array, " *batch state"]  # measurement variances
    q: Float[Array, " *batch state"]  # process variances per sample
    batch: tuple = eqx.field(static=True)

    def init(self, sample0: Sample) -> KalmanState:
        n = len(sample0.x_meas)
        cov = _batch_last(self.r[..., None] * jnp.eye(n, dtype=self.dt.dtype))  # P = R
        zl = [jnp.zeros(self.batch, self.dt.dtype)] * n
        x0 = [jnp.broadcast_to(x, self.batch) for x in sample0.x_meas]
        return KalmanState(x0, cov, zl)

    def step(self, state: KalmanState, sample: Sample, k) -> KalmanState:
        n = len(state.estimate)
        a = sample.t - self.dt
        x_pred, linear = jax.linearize(
            lambda x: rk4_step(self.nominal, x, a, a + self.dt), state.estimate
        )
        # Column j of F: the step's response to a unit change of state j, every lane at once.
        zero = jnp.zeros(self.batch, self.dt.dtype)
        cols = [linear([zero + (i == j) for i in range(n)]) for j in range(n)]
        f = jnp.stack([jnp.stack(c) for c in cols], axis=1)  # f[i, j] = ∂Φ_i/∂x_j
        eye = jnp.eye(n, dtype=self.dt.dtype)
        fb, pb = _batch_first(f), _batch_first(state.cov)
        p_pred = fb @ pb @ jnp.swapaxes(fb, -1, -2) + self.q[..., None] * eye
        r = self.r  # (*batch, state)
        s = p_pred + r[..., None] * eye
        gain = jnp.swapaxes(jnp.linalg.solve(s, p_pred), -1, -2)  # P⁻S⁻¹ (S, P⁻ symmetric)
        nu = jnp.stack([z - x for z, x in zip(sample.x_meas, x_pred, strict=True)], axis=-1)
        x_new = jnp.stack(x_pred, axis=-1) + (gain @ nu[..., None])[..., 0]
        rest = eye - gain
        p_new = rest @ p_pred @ jnp.swapaxes(rest, -1, -2)
        p_new = p_new + (gain * r[..., None, :]) @ jnp.swapaxes(gain, -1, -2)
        s_diag = jnp.diagonal(s, axis1=-2, axis2=-1)
        residual = nu / jnp.sqrt(s_diag)
        return KalmanState(
            [x_new[..., i] for i in range(n)],
            _batch_last(p_new),
            [residual[..., i] for i in range(n)],
        )

    def value(self, state: KalmanState) -> list:
        return state.residual

    def record(self, state: KalmanState, sample: Sample) -> dict:
        return {"nu": state.residual}


def kalman_signature(model, table, channels: bool):
    """Which innovations each fault reaches: the states its fault enters directly (a
    parameter's, the isolation table's; a sensor's, the state it gives; a source's, the
    states whose vector field reads it) and every state coupled to those, in either
    direction. The prediction carries an error of x_j into each f_i that reads x_j; the gain
    carries an innovation of x_i back into the estimate of every x_j correlated with it
    (P⁻'s cross terms come from that same coupling), so the reach is the coupling graph's
    connected component."""
    import numpy as np
    from scipy.sparse.csgraph import connected_components

    from .._bondgraph import fault_signatures as F
    from .._model.ph import states_measured

    n = model.n_states
    sx, su = F.jacobian_sparsity(model)
    _, label = connected_components(sx | sx.T, directed=False)
    reach = label[:, None] == label[None, :]  # reach[j, i]: x_j and x_i are coupled
    names = [f"nu_{s}" for s in model.state_names]
    runs = states_measured(model)

    def hits(direct) -> set[str]:
        direct = list(direct)
        if not runs or not direct:
            return set()
        return {names[i] for i in range(n) if reach[direct, i].any()}

    index = {s: i for i, s in enumerate(model.state_names)}
    params = {} if table is None else table.signatures
    states_of = F.sensor_states(model) if channels else []
    return F.make_signature(
        names,
        {p: hits(index[s] for s in hit) for p, hit in params.items()},
        model,
        channels,
        sensor=lambda c, _: hits(states_of[c]),
        actuator=lambda k, _: hits(np.flatnonzero(su[:, k])),
    )
