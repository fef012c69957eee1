"""Recorded data of a sensed model (one with detectors): the residual families over the
recorded readings.

The replay is the simulation's time loop with the record as its source: at each sample the
readings rebuild the states they determine (nominal parameters, as the
simulation's sensors do); when they determine every state, the energy residual R_d and the
state residuals run on them, and the ARR family (``jfdi._residuals.arr``) always runs on the
readings, with the inputs' time derivatives of the played sources.

The ARR family's thresholds are the calibration module's
(:func:`jfdi._detect.calibration.arr_thresholds`), its isolation the Isolator's
(:meth:`jfdi._detect.isolation.Isolator.of_arrs`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._registry import FAMILIES, REGISTRY
from .._scenario.scenario import make_scenario
from .._simulate.config import Detector, SimConfig
from .._simulate.loop import SENSITIVITY, pipeline, run_loop
from .._simulate.sources import RecordSource
from .loop import padded_record, replay_summary, running_maxima


@eqx.filter_jit
def _replay(model, scenario, r, u, config: SimConfig, detector: Detector, end):
    def record(nominal, dt):
        r_, u_ = jnp.asarray(r, dt.dtype), jnp.asarray(u, dt.dtype)
        return RecordSource(model, nominal, dt, u_, readings=r_)

    parts = pipeline(model, scenario, config, detector, record)
    names = ("x_H", "x_meas", *(REGISTRY[f].trajectory for f in FAMILIES))
    if parts.part(SENSITIVITY) is not None:  # a directed statistic's ∂ARR/∂θ
        names += (SENSITIVITY,)
    c, _, traj = run_loop(parts, names, config.n_steps, end)
    traj = traj | running_maxima(traj, parts.dt.dtype)
    peaks = parts.reductions(c).get("arr_max")  # None: no ARR is realisable
    arr_max = jnp.zeros((0,), parts.dt.dtype) if peaks is None else jnp.stack(peaks)
    return replay_summary(parts, c), arr_max, traj


def replay_sensed(model, readings, u, dt: float, detector: Detector, sigma=None):
    """The residual families over a sensed model's recorded ``readings`` (detector, sample)
    and inputs ``u`` (source, sample), sample period ``dt``; ``sigma``: σ per detector (the
    bias correction's).

    **Returns:** ``(summary, arr_max, trajectory)``: a
    :class:`~jfdi._replay.loop.ReplaySummary` (NaN where the energy and state families do not
    run), max|arr| per ARR, and numpy arrays time first: ``arr`` (sample, ARR), and when the
    readings determine every state ``R_d``, ``r``, ``x_H``, ``x_meas``, ``score``, ``r_max``.
    """
    n = np.shape(readings)[1]
    (readings, u), config, end = padded_record((readings, u), dt)
    noise = 0.0 if sigma is None else np.asarray(sigma, float)
    scenario = make_scenario(model, (), noise=noise)
    summary, arr_max, traj = _replay(model, scenario, readings, u, config, detector, end)
    summary = jax.tree.map(np.asarray, summary)
    return summary, np.asarray(arr_max), {k: np.asarray(v)[:n] for k, v in traj.items()}


def rebuilt_initial_state(model, rec, sigma) -> np.ndarray:
    """The record's first state from its readings: the first sample when noise-free, else a
    local quadratic fit over the first 21 samples, rebuilt with the nominal parameters; a
    state no reading determines keeps the model's initial value."""
    r = rec.readings
    if np.any(np.asarray(sigma) > 0):
        m = min(21, rec.n_samples)
        t = np.arange(m) * rec.dt
        deg = min(2, m - 1)
        first = np.array([np.polyval(np.polyfit(t, v[:m], deg), 0.0) for v in r])
    else:
        first = r[:, 0]
    rebuilt = model.reconstruct_lanes([jnp.asarray(v) for v in first], model.params)
    x0 = np.asarray(model.x0, float)
    return np.array([x0[i] if v is None else float(v) for i, v in enumerate(rebuilt)])
