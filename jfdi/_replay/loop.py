"""The residual families on recorded samples: the simulation loop with the plant and sensors
replaced by the record (a ``lax.scan`` over its samples).

The parts are the simulation's own (:func:`jfdi._simulate.loop._pipeline` builds them from
the same :class:`~jfdi._simulate.config.Detector`): the nominal sample
(:func:`~jfdi._residuals.protocol.nominal_sample`), the energy residual R_d, the isolation
residuals (measured or parallel form) and the monitor, called in the simulation loop's order
on the same sample times k·dt. On a record ``jfdi simulate`` wrote, the residuals, the alarm
and the isolation are therefore the simulation's.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._scenario.scenario import make_scenario
from .._simulate.config import Detector, SimConfig
from .._simulate.loop import LoopState, _pipeline, _record

_RECORD = ("R_d", "r", "x_H")


class ReplaySummary(eqx.Module):
    """Reductions over the record (numpy after :func:`replay`)."""

    alarm: Float[Array, ""]  # first t (from the first sample) with |R_d| > threshold; NaN: none
    score: Float[Array, ""]  # max |R_d|
    r_max: Float[Array, " state"]  # max |r_i|
    energy_in: Float[Array, ""]  # ∫ |yᵀu| dt
    rd_final: Float[Array, ""]


def _lanes(a) -> list:
    return [a[i] for i in range(a.shape[0])]


@eqx.filter_jit
def _replay(model, scenario, x, y, u, config: SimConfig, detector: Detector):
    parts, _ = _pipeline(model, scenario, config, detector)
    dtype = parts.dt.dtype
    x, y, u = (jnp.asarray(a, dtype) for a in (x, y, u))
    k0 = jnp.asarray(0, jnp.int32)
    x0, y0, u0 = _lanes(x[:, 0]), _lanes(y[:, 0]), _lanes(u[:, 0])
    sample0 = parts.sample(k0, x0, y0, u0)
    energy0, iso0 = parts.energy.init(sample0), parts.isolation.init(sample0)
    mon0 = parts.monitor.init(x0, (), dtype)
    mon0 = parts.monitor.step(
        mon0, sample0.t, parts.energy.value(energy0), parts.isolation.value(iso0), x0
    )

    def record(xk, sample, energy, iso, mon):
        state = LoopState(None, [], xk, energy, iso, mon, [], None)
        out = _record(parts, _RECORD, xk, sample, state)
        out["score"] = mon.score
        out["r_max"] = jnp.stack(mon.r_max) if mon.r_max else jnp.zeros((0,), dtype)
        return out

    def body(c, inp):
        k, xk, yk, uk = inp
        x_prev, energy, iso, mon = c
        xk, yk, uk = _lanes(xk), _lanes(yk), _lanes(uk)
        sample = parts.sample(k, xk, yk, uk, x_prev)
        energy = parts.energy.step(energy, sample, k)
        iso = parts.isolation.step(iso, sample, k)
        mon = parts.monitor.step(
            mon, sample.t, parts.energy.value(energy), parts.isolation.value(iso), xk
        )
        return (xk, energy, iso, mon), record(xk, sample, energy, iso, mon)

    ks = jnp.arange(1, x.shape[1], dtype=jnp.int32)
    c0 = (x0, energy0, iso0, mon0)
    (_, energy, _, mon), recs = jax.lax.scan(body, c0, (ks, x[:, 1:].T, y[:, 1:].T, u[:, 1:].T))
    first = record(x0, sample0, energy0, iso0, mon0)
    traj = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, recs)
    r_max = jnp.stack(mon.r_max) if mon.r_max else jnp.zeros((0,), dtype)
    summary = ReplaySummary(mon.alarm, mon.score, r_max, energy.energy_in, energy.residual)
    return summary, traj


def replay(model, x, y, u, dt: float, detector: Detector, sigma=None):
    """Run the residual families and the monitor over recorded samples.

    - ``model``: the nominal model (its ``params`` are the detector's; a
      :class:`~jfdi._replay.inputs.RecordedInputs` for recorded sources in the parallel form).
    - ``x``, ``y``, ``u``: measured states, port outputs and the inputs, (channel, sample).
    - ``dt``: the sample period; ``detector``: the simulation's detector settings.
    - ``sigma``: noise σ per channel (states, then outputs), used by the bias correction only.

    **Returns:** ``(summary, trajectory)``: a :class:`ReplaySummary` and a dict of numpy
    arrays, time first: ``R_d``, ``r`` and ``x_H`` (sample, state), ``score`` (running
    max|R_d|) and ``r_max`` (running max|r_i|, (sample, state)).
    """
    x = np.asarray(x, float)
    n_steps = x.shape[1] - 1
    config = SimConfig.make(n_steps * dt, dt, noise=False)
    # A healthy scenario only carries σ (the bias correction's); no plant runs.
    scenario = make_scenario(model, (), noise=0.0 if sigma is None else np.asarray(sigma, float))
    summary, traj = _replay(model, scenario, x, y, u, config, detector)
    summary = jax.tree.map(np.asarray, summary)
    return summary, {k: np.asarray(v) for k, v in traj.items()}
