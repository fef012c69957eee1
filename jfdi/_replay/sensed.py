"""Recorded data of a sensed model (one with detectors): the residual families over the
recorded readings, and the ARR family's thresholds and isolation.

The replay is the simulation's sensed loop with the plant and sensors replaced by the record:
at each sample the readings rebuild the states they determine (nominal parameters, as the
simulation's sensors do); when they determine every state, the energy residual R_d and the
state residuals run on them, and the ARR family (``jfdi._residuals.arr``) always runs on the
readings, with the inputs' time derivatives of the played sources.

**ARR thresholds** follow the isolation thresholds' rule of ``jfdi._detect.calibration``:
per ARR, ``ISOLATION_MARGIN`` × the ``ISOLATION_QUANTILE`` of the healthy runs' max|arr|,
floored at ``ISOLATION_FLOOR``. **ARR isolation**: the ARRs whose max|arr| crosses its
threshold, matched against each isolability class's ARR signature (the ARRs containing its
parameters, :func:`jfdi.derive_arrs`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._detect.calibration import ISOLATION_FLOOR, ISOLATION_MARGIN, ISOLATION_QUANTILE
from .._detect.isolation import Isolator
from .._errors import JfdiInputError
from .._scenario.scenario import make_scenario
from .._simulate.config import Detector, SimConfig
from .._simulate.loop import LoopState, _pipeline, _record
from .loop import ReplaySummary, _lanes

_RECORD = ("R_d", "r", "x_H", "arr", "x_meas")


def _observe(model, parts, k, rk, uk):
    """Sample ``k``'s (states, outputs, inputs, readings, input rates) from its readings."""
    dtype = parts.dt.dtype
    rk, uk = _lanes(rk), _lanes(uk)
    u_dot = [jnp.asarray(v, dtype) for v in model.input_rates(k * parts.dt)]
    if not parts.states:
        return [], [], uk, rk, u_dot
    x = model.reconstruct_lanes(rk, parts.nominal)
    y = model.evaluate_lanes(x, None, parts.nominal)[1]
    return x, y, uk, rk, u_dot


@eqx.filter_jit
def _replay(model, scenario, r, u, config: SimConfig, detector: Detector):
    parts, _ = _pipeline(model, scenario, config, detector)
    dtype = parts.dt.dtype
    r, u = jnp.asarray(r, dtype), jnp.asarray(u, dtype)
    k0 = jnp.asarray(0, jnp.int32)
    x0, y0, u0, r0, ud0 = _observe(model, parts, k0, r[:, 0], u[:, 0])
    sample0 = parts.sample(k0, x0, y0, u0, None, r0, ud0)
    energy0 = None if parts.energy is None else parts.energy.init(sample0)
    iso0 = None if parts.isolation is None else parts.isolation.init(sample0)
    arr0 = parts.arr.init(sample0)
    sens = parts.sensitivity  # a directed statistic's ∂ARR/∂θ (None: not asked)
    sens0 = None if sens is None else sens.init(sample0)
    if parts.states:
        mon0 = parts.monitor.init(x0, (), dtype)
    else:
        mon0 = parts.monitor.init(r0, (), dtype, residuals=0)

    def reduce(x, energy, iso, mon, rk, arr, sample, s):
        state = LoopState(None, [], x, energy, iso, mon, rk, arr)
        mon = parts.monitor.step(mon, sample.t, *parts.values(state))
        state = LoopState(None, [], x, energy, iso, mon, rk, arr)
        out = _record(parts, _RECORD, x, sample, state)
        out["score"] = mon.score
        out["r_max"] = jnp.stack(mon.r_max) if mon.r_max else jnp.zeros((0,), dtype)
        if sens is not None:
            out["sensitivity"] = jnp.stack(sens.value(s))
        return mon, out

    mon0, first = reduce(x0, energy0, iso0, mon0, r0, arr0, sample0, sens0)

    def body(c, inp):
        k, rk, uk = inp
        x_prev, energy, iso, arr, mon, s = c
        x, y, uk, rk, udk = _observe(model, parts, k, rk, uk)
        sample = parts.sample(k, x, y, uk, x_prev, rk, udk)
        energy = None if energy is None else parts.energy.step(energy, sample, k)
        iso = None if iso is None else parts.isolation.step(iso, sample, k)
        arr = parts.arr.step(arr, sample, k)
        s = None if sens is None else sens.step(s, sample, k)
        mon, out = reduce(x, energy, iso, mon, rk, arr, sample, s)
        return (x, energy, iso, arr, mon, s), out

    ks = jnp.arange(1, r.shape[1], dtype=jnp.int32)
    c0 = (x0, energy0, iso0, arr0, mon0, sens0)
    (_, energy, _, arr, mon, _), recs = jax.lax.scan(body, c0, (ks, r[:, 1:].T, u[:, 1:].T))
    traj = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, recs)
    nan = jnp.full((), jnp.nan, dtype)
    r_max = jnp.stack(mon.r_max) if mon.r_max else jnp.full((model.n_states,), jnp.nan, dtype)
    if energy is None:
        summary = ReplaySummary(nan, nan, r_max, nan, nan)
    else:
        summary = ReplaySummary(mon.alarm, mon.score, r_max, energy.energy_in, energy.residual)
    return summary, jnp.stack(arr.peak), traj


def replay_sensed(model, readings, u, dt: float, detector: Detector, sigma=None):
    """The residual families over a sensed model's recorded ``readings`` (detector, sample)
    and inputs ``u`` (source, sample), sample period ``dt``; ``sigma``: σ per detector (the
    bias correction's).

    **Returns:** ``(summary, arr_max, trajectory)``: a
    :class:`~jfdi._replay.loop.ReplaySummary` (NaN where the energy and state families do not
    run), max|arr| per ARR, and numpy arrays time first: ``arr`` (sample, ARR), and when the
    readings determine every state ``R_d``, ``r``, ``x_H``, ``x_meas``, ``score``, ``r_max``.
    """
    readings = np.asarray(readings, float)
    n_steps = readings.shape[1] - 1
    config = SimConfig.make(n_steps * dt, dt, noise=False)
    noise = 0.0 if sigma is None else np.asarray(sigma, float)
    scenario = make_scenario(model, (), noise=noise)
    summary, arr_max, traj = _replay(model, scenario, readings, u, config, detector)
    summary = jax.tree.map(np.asarray, summary)
    return summary, np.asarray(arr_max), {k: np.asarray(v) for k, v in traj.items()}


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


def arr_thresholds(arr_max) -> tuple[float, ...]:
    """Per ARR: the isolation thresholds' rule on the healthy runs' max|arr| (ARR, run)."""
    a = np.asarray(arr_max, float)
    if not np.all(np.isfinite(a)):
        raise JfdiInputError("calibration: a healthy run has a non-finite ARR residual")
    thr = ISOLATION_MARGIN * np.quantile(a, ISOLATION_QUANTILE, axis=1)
    return tuple(float(max(v, ISOLATION_FLOOR)) for v in thr)


def arr_isolator(model) -> tuple[Isolator, tuple[str, ...]]:
    """The ARR isolation decision of a sensed ``model`` and its ARR names (lane order):
    classes ``derive_arrs(model).classes``, each class's signature the ARRs containing its
    parameters."""
    from .._bondgraph.arrs import derive_arrs

    arrs = derive_arrs(model)
    names = arrs.names
    sig = arrs.signatures()
    classes = tuple(arrs.classes)
    table = np.array([[bool(sig[a] & c) for a in names] for c in classes], bool)
    member = {p: i for i, c in enumerate(classes) for p in c}
    pc = np.asarray([member.get(p, -1) for p in model.parameter_names], np.int64)
    return Isolator(classes, table.reshape(len(classes), len(names)), pc), names
