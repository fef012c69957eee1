"""The residual families on recorded samples: the simulation's time loop itself
(:func:`jfdi._simulate.loop.run_loop`) with a recording as its source
(:class:`~jfdi._simulate.sources.RecordSource`) instead of the plant and sensors.

The parts are the simulation's own (:func:`jfdi._simulate.loop.pipeline` builds them from the
same :class:`~jfdi._simulate.config.Detector`), called in the same order on the same sample
times k·dt. On a record ``jfdi simulate`` wrote, the residuals, the alarm and the isolation
are therefore the simulation's. The running maxima the replay's frame shows (``score``,
``r_max``) are the monitor's reductions after each sample.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._host import device_array
from .._registry import FAMILIES, REGISTRY
from .._scenario.scenario import make_scenario
from .._simulate.config import Detector, SimConfig
from .._simulate.loop import pipeline, run_loop
from .._simulate.sources import RecordSource
from .padding import padded_grid

_RECORD = ("x_H", *(REGISTRY[f].trajectory for f in FAMILIES))


class ReplaySummary(eqx.Module):
    """Reductions over the record (numpy after :func:`replay`)."""

    alarm: Float[Array, ""]  # first t (from the first sample) with |R_d| > threshold; NaN: none
    score: Float[Array, ""]  # max |R_d|
    r_max: Float[Array, " state"]  # max |r_i|
    energy_in: Float[Array, ""]  # ∫ |yᵀu| dt
    rd_final: Float[Array, ""]


def running_maxima(traj: dict, dtype) -> dict:
    """``score`` (max |R_d| so far, (sample,)) and ``r_max`` (max |r_i| so far, (sample,
    state)) of a trajectory: the monitor's reductions after each sample (zeros and no
    columns without R_d)."""
    if "R_d" not in traj:
        n = next(iter(traj.values())).shape[0]
        return {"score": jnp.zeros((n,), dtype), "r_max": jnp.zeros((n, 0), dtype)}
    return {
        "score": jax.lax.cummax(jnp.abs(traj["R_d"]), axis=0),
        "r_max": jax.lax.cummax(jnp.abs(traj["r"]), axis=0),
    }


def replay_summary(parts, c) -> ReplaySummary:
    """The :class:`ReplaySummary` of the loop state ``c`` after the last sample (NaN
    where the energy and state families do not run)."""
    dtype = parts.dt.dtype
    mon = c.monitor
    if not parts.states:
        nan = jnp.full((), jnp.nan, dtype)
        r_max = jnp.full((parts.model.n_states,), jnp.nan, dtype)
        return ReplaySummary(nan, nan, r_max, nan, nan)
    got = parts.reductions(c)
    r_max = jnp.stack(mon.r_max) if mon.r_max else jnp.zeros((0,), dtype)
    return ReplaySummary(mon.alarm, mon.score, r_max, got["energy_in"], got["rd_final"])


def padded_record(arrays, dt: float):
    """``(arrays padded, config, end)``: recorded (channel, sample) arrays padded (their last
    sample repeated) to :func:`~jfdi._replay.padding.padded_grid`'s length, the time grid of the
    padded length and the record's last sample (data): records of any length in one
    bucket replay in one program (:func:`~jfdi._simulate.loop.run_loop`'s ``end``)."""
    n = arrays[0].shape[1]
    steps, end = padded_grid(n)
    padded = [
        np.pad(np.asarray(a, float), ((0, 0), (0, steps + 1 - n)), mode="edge") for a in arrays
    ]
    config = SimConfig.make(steps * dt, dt, noise=False)
    return padded, config, device_array(end, np.int32)


@eqx.filter_jit
def _replay(model, scenario, x, y, u, config: SimConfig, detector: Detector, end):
    def record(nominal, dt):
        x_, y_, u_ = (jnp.asarray(a, dt.dtype) for a in (x, y, u))
        return RecordSource(model, nominal, dt, u_, x=x_, y=y_)

    parts = pipeline(model, scenario, config, detector, record)
    c, _, traj = run_loop(parts, _RECORD, config.n_steps, end)
    return replay_summary(parts, c), traj | running_maxima(traj, parts.dt.dtype)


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
    n = np.shape(x)[1]
    (x, y, u), config, end = padded_record((x, y, u), dt)
    # A healthy scenario only carries σ (the bias correction's); no plant runs.
    scenario = make_scenario(model, (), noise=0.0 if sigma is None else np.asarray(sigma, float))
    summary, traj = _replay(model, scenario, x, y, u, config, detector, end)
    summary = jax.tree.map(np.asarray, summary)
    return summary, {k: np.asarray(v)[:n] for k, v in traj.items()}
