"""Identification in a study: every detected abrupt parametric fault's size and onset fitted
in the batch, and the accuracy of those estimates.

**One call per chunk** (:func:`identify_chunk`). A chunk keeps no trajectories, so the lanes
to identify (an abrupt parametric fault, detected, the alarm not before the onset) are
re-simulated: the chunk kernel's plant with the scenario's own fault, from t = 0 to the end
of the span its windows read, then measured there with the scenario's own noise (the
counter-based generator: the same noise as in the chunk). The lanes run in groups of
``GROUP`` per device (padded: one compile per study), each group one compiled call of
re-simulation, start and fit (:func:`jfdi._identify.joint.identify`), on two windows of the
same length, ``PAD`` + ``window`` + ``window``/4 + 1 samples:

- *start*: from ``PAD`` samples before the search range [alarm − ``window``, alarm], a
  linearised profile of the onset (:class:`~jfdi._identify.joint.Schedule`): to a few
  samples, or to its sample interval for a parameter the channels read directly;
- *fit*: from ``PAD`` samples before the start's onset, value, onset (continuous) and
  initial state jointly, ``iterations`` Levenberg–Marquardt steps; the 95 % interval is the
  value's marginal of their joint covariance.

The channels' weights are 1/σ of the scenario's noise (floored at ``WEIGHT_FLOOR`` × the
channel's RMS in the window: noise-free scenarios). The fit's model is the study's nominal
model: with ``[uncertainty]`` the plant's other parameters differ from it, which the
interval does not cover. An onset more than ``window`` before its alarm is outside the
search: the window is then faulty throughout, the value still fits, the onset estimate sits
at its start.

**Columns** (:func:`identify_chunk`): ``estimate_value``, ``estimate_sd``,
``estimate_rel_error`` = (estimate − true)/(true − plant value), ``estimate_onset`` (s),
``estimate_ok`` (the true value inside value ± 1.96 sd). **Summary**
(:func:`identification_summary`): ``median_abs_rel_error``, ``p90_abs_rel_error``,
``coverage``, ``by_fault``. Measured: benchmarks/README.md.
"""

from __future__ import annotations

import dataclasses
import weakref

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._identify import joint as J
from .._plant.dynamics import Dynamics
from .._plant.events import event_instants
from .._plant.measure import Sensors
from .._plant.rk4 import RK4Plant
from .._registry import TARGET_REGISTRY
from .._scenario.faults import ABRUPT, Faults
from .._scenario.noise import scenario_keys
from .._simulate.config import SimConfig
from .._simulate.loop import states_measured

PAD = 10  # samples before the onset that pin the initial state
ITERATIONS = 4  # Levenberg–Marquardt steps per fit (the study's fixed budget)
WINDOW_SAMPLES = 100  # the default window, in samples (at most T/10)
GROUP = 64  # lanes per compiled call
BUFFER_BYTES = 1 << 28  # the re-simulated states of a group stay below this
WEIGHT_FLOOR = 1e-6  # σ floor, relative to the channel's RMS (noise-free scenarios)
COLUMNS = ("estimate_value", "estimate_sd", "estimate_rel_error", "estimate_onset", "estimate_ok")


@dataclasses.dataclass(frozen=True)
class IdentifySettings:
    """A study's ``[identify]``: ``enabled`` (default false), ``window`` (s: the span fitted
    after the onset, and the span before the alarm the onset is searched in; ``None``:
    ``WINDOW_SAMPLES`` samples, at most T/10) and ``iterations`` (Levenberg–Marquardt steps
    per fit)."""

    enabled: bool = False
    window: float | None = None
    iterations: int = ITERATIONS


def study_identify(study) -> IdentifySettings:
    """The ``[identify]`` settings of a parsed study (:class:`~jfdi._study.spec.Study`, which
    validates them)."""
    return IdentifySettings(
        study.identify_enabled, study.identify_window, study.identify_iterations
    )


@dataclasses.dataclass(frozen=True)
class Geometry:
    """The windows in samples: ``span``, the onset search before the alarm (and, with
    ``after``, the fitted span after the onset)."""

    span: int

    @classmethod
    def of(cls, settings: IdentifySettings, config: SimConfig) -> Geometry:
        n = config.n_steps
        if settings.window is None:
            span = min(WINDOW_SAMPLES, n // 10)
        else:
            span = round(settings.window / config.dt)
        # The measured span (both windows) fits in the horizon: 2.25 spans + PAD + 1.
        return cls(int(max(J.MIN_CANDIDATES, min(span, (n - PAD) * 4 // 9))))

    @property
    def after(self) -> int:
        """Samples after the alarm in the start's window."""
        return max(1, self.span // 4)

    @property
    def length(self) -> int:
        """Both windows' length: the start's [alarm − span − PAD, alarm + after], the
        fit's from PAD samples before the start's onset."""
        return PAD + self.span + self.after + 1

    @property
    def wide(self) -> int:
        """The measured span: both windows (the fit's starts at most ``span`` later)."""
        return self.length + self.span


def _float64(model, config: SimConfig):
    """The model and config in float64: the fit's normal equations need it (a float32
    study's plant differs from it by float32 rounding, far below any noise)."""
    model = jax.tree.map(lambda a: a.astype(jnp.float64) if eqx.is_inexact_array(a) else a, model)
    return model, dataclasses.replace(config, dtype="float64")


class Truth(eqx.Module):
    """The lanes' scenarios as the plant runs them (lanes last): plant parameters, faults,
    noise σ per channel and noise keys."""

    plant: dict
    faults: Faults
    sigma: Float[Array, "channel lane"]
    key: Array


def _truth(model, arrays) -> Truth:
    """The kernel's scenario of ``arrays`` (its arrays, lanes last), parametric faults only."""
    names = model.parameter_names
    plant = {p: model.params[p] * arrays["scale"][i] for i, p in enumerate(names)}
    stacked = jnp.stack([plant[p] for p in names])
    faults = Faults.relative(
        stacked, arrays["param"], arrays["kind"], arrays["magnitude"], arrays["onset"], arrays["t1"]
    )
    level = arrays["noise"]
    if model.detector_names:
        sigma = jnp.asarray(model.detector_noise, float)[:, None] * level[None, :]
    else:
        sigma = jnp.broadcast_to(level, (model.n_states + model.n_inputs, level.shape[0]))
    return Truth(plant, faults, sigma, arrays["key"])


def _states(model, config: SimConfig, truth: Truth, k_end) -> Float[Array, "sample state lane"]:
    """The plant's states at samples 0..k_end (later rows zero): the chunk kernel's plant."""
    dtype = jnp.float64
    batch = truth.faults.param.shape[1:]
    dt = jnp.asarray(config.dt, dtype)
    dyn = Dynamics(model, truth.faults.profile(truth.plant, model.parameter_names).at, dtype)
    events = event_instants(model, truth.faults, batch, dtype)
    plant = RK4Plant(dyn, events, dt, batch, config.substeps, config.n_steps, config.t_end)
    x0 = [jnp.broadcast_to(v, batch) for v in model.x0.astype(dtype)]
    state, flags, _ = plant.init(x0)
    buf = jnp.zeros((config.n_steps + 1, model.n_states, *batch), dtype).at[0].set(jnp.stack(x0))

    def body(k, c):
        s, buf = c
        s = plant.step(s, k, flags[k - 1])
        row = jnp.stack(plant.states(s))[None]
        return s, jax.lax.dynamic_update_slice_in_dim(buf, row, k, 0)

    return jax.lax.fori_loop(1, k_end + 1, body, (state, buf))[1]


def _measured(model, config: SimConfig, truth: Truth, buf, starts, length: int):
    """The measured channels (lane, channel, sample) of the windows starting at ``starts``
    (lane,): the plant's states there through the simulation's sensors, with its noise."""
    dtype = jnp.float64
    n = model.n_states
    idx = starts[None, :] + jnp.arange(length)[:, None]  # (sample, lane)
    lanes = jnp.arange(idx.shape[1])[None, :]
    xw = buf[idx, :, lanes]  # (sample, lane, state)
    nominal = {k: jnp.asarray(v, dtype) for k, v in model.params.items()}
    dyn = Dynamics(model, truth.faults.profile(truth.plant, model.parameter_names).at, dtype)
    dt = jnp.asarray(config.dt, dtype)
    sigma = list(truth.sigma)
    if model.detector_names:
        sensors = Sensors(dyn, [], [], truth.key, dt, config.noise, sigma, nominal)
    else:
        sensors = Sensors(dyn, sigma[:n], sigma[n:], truth.key, dt, config.noise)
    k = idx.astype(jnp.int32)
    xm, ym, _, rk, _ = sensors.observe([xw[..., i] for i in range(n)], k, sensors.normals(k))
    channels = rk if sensors.sensed else xm + ym
    return jnp.moveaxis(jnp.stack(channels), -1, 0)


def _lanes(model, meas, sigma, starts, arrays) -> J.Lane:
    """The fit's lanes of windows ``meas`` (lane, channel, sample)."""
    n = model.n_states
    if model.detector_names:
        nominal = {k: jnp.asarray(v, jnp.float64) for k, v in model.params.items()}
        rebuilt = model.reconstruct_lanes(list(jnp.moveaxis(meas, 1, 0)), nominal)
        states = jnp.moveaxis(jnp.stack(rebuilt), 0, 1)  # (lane, state, sample)
    else:
        states = meas[:, :n]
    rms = jnp.sqrt(jnp.mean(meas**2, axis=2))
    floor = WEIGHT_FLOOR * jnp.where(rms > 0, rms, 1.0)
    weight = 1.0 / jnp.maximum(sigma, floor)
    scale = jnp.max(jnp.abs(states), axis=2)
    scale = jnp.where(scale > 0, scale, 1.0)
    return J.Lane(
        meas,
        weight,
        starts.astype(jnp.int32),
        arrays["param"],
        states[:, :, 0],
        scale,
        arrays["reciprocal"],
        arrays["direct"],
    )


class Estimates(eqx.Module):
    """A group's estimates (lane,): ``value``, ``sd``, ``onset`` (s), ``cost``."""

    value: Float[Array, " lane"]
    sd: Float[Array, " lane"]
    onset: Float[Array, " lane"]
    cost: Float[Array, " lane"]


@eqx.filter_jit
def _group(model, config: SimConfig, arrays, geo: Geometry, steps: int) -> Estimates:
    """:func:`_lanes_group` split over the local devices along the lanes (CPU: one device
    per core, as the chunk kernel), one compiled program for all of them."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return _lanes_group(model, config, arrays, geo, steps)
    P = jax.sharding.PartitionSpec
    mesh = jax.sharding.Mesh(np.array(devices), ("lanes",))

    def spec(a):
        return P(*([None] * (a.ndim - 1)), "lanes") if a.ndim else P()

    f = jax.shard_map(
        lambda m, a: _lanes_group(m, config, a, geo, steps),
        mesh=mesh,
        in_specs=(P(), jax.tree.map(spec, arrays)),
        out_specs=P("lanes"),
        check_vma=False,
    )
    return f(model, arrays)


def _lanes_group(model, config: SimConfig, arrays, geo: Geometry, steps: int) -> Estimates:
    """Re-simulate, start and fit one group of lanes (see the module): ``arrays``, the
    kernel's arrays of the lanes (lanes last) with their ``alarm`` (samples), ``direct`` and
    ``reciprocal`` flags, and ``levels`` (a scalar: the start's refining levels)."""
    alarm = arrays["alarm"]
    dt = config.dt
    last = config.n_steps
    length = geo.length
    truth = _truth(model, arrays)
    sigma = truth.sigma.T
    # One measured span holds both windows: the start's [alarm − span − PAD, + length) and
    # the fit's, from PAD samples before the start's onset (in [alarm − span, alarm]).
    wide = geo.wide
    base = jnp.clip(alarm - geo.span - PAD, 0, last + 1 - wide)
    s1 = jnp.clip(alarm - geo.span - PAD, base, base + geo.span)
    buf = _states(model, config, truth, jnp.minimum(jnp.max(base) + wide - 1, last))
    meas = _measured(model, config, truth, buf, base, wide)  # (lane, channel, wide)

    def lanes(starts):
        off = starts - base
        idx = off[:, None] + jnp.arange(length)[None, :]
        window = jnp.take_along_axis(meas, idx[:, None, :], axis=2)
        return _lanes(model, window, sigma, starts, arrays)

    def second(onset):  # the fit window: PAD samples before the start's onset
        s2 = jnp.floor(onset).astype(jnp.int32) - PAD
        return lanes(jnp.clip(s2, base, base + geo.span))

    sensed = bool(model.detector_names)
    plan = J.Plan(model, dt, config.substeps, length, sensed)
    schedule = J.Schedule.of(geo.span, model.n_states)
    end = (alarm - s1).astype(plan.dtype)  # the search ends at the alarm
    res = J.identify(plan, lanes(s1), end, schedule, arrays["levels"], steps, second)
    ok = jnp.isfinite(res.cost) & jnp.all(jnp.isfinite(res.y), axis=1) & jnp.isfinite(res.sd)
    nan = jnp.nan
    return Estimates(
        jnp.where(ok, res.value, nan),
        jnp.where(ok, res.sd, nan),
        jnp.where(ok, res.onset, nan),
        jnp.where(ok, res.cost, nan),
    )


def identifiable(table, lo: int, hi: int, status, alarm) -> np.ndarray:
    """Which rows of scenarios [lo, hi) are identified: an abrupt parametric fault, detected
    (status ok, an alarm), the alarm not before the onset (an alarm before it is a false
    alarm: its window holds no fault), no process noise (the re-simulation and the fit's
    model have none). ``status``, ``alarm``: the chunk's rows'."""
    alarm = np.asarray(alarm, float)
    onset = table.onset[lo:hi]
    with np.errstate(invalid="ignore"):
        late = alarm >= onset
    process = getattr(table, "process", None)
    quiet = np.ones(hi - lo, bool) if process is None else np.asarray(process[lo:hi]) == 0
    return (
        quiet
        & (table.target[lo:hi] == TARGET_REGISTRY["parameter"].code)
        & (table.param[lo:hi] >= 0)
        & (table.kind[lo:hi] == ABRUPT)
        & (np.asarray(status) == 0)
        & np.isfinite(alarm)
        & late
    )


def empty_columns(n: int) -> dict[str, np.ndarray]:
    """The estimate columns of ``n`` rows none of which is identified."""
    nan = np.full(n, np.nan)
    return {
        "estimate_value": nan,
        "estimate_sd": nan.copy(),
        "estimate_rel_error": nan.copy(),
        "estimate_onset": nan.copy(),
        "estimate_ok": np.zeros(n, bool),
    }


def identify_chunk(
    runner,
    table,
    lo: int,
    hi: int,
    summary,
    settings: IdentifySettings,
    index_offset: int = 0,
    alarm=None,
) -> dict[str, np.ndarray]:
    """The estimate columns of scenarios [lo, hi) of ``table`` after their chunk ran.

    - ``runner``: the chunk's :class:`~jfdi._study.kernel.Runner` (its model, config and
      seed: the scenarios are re-simulated as the chunk ran them).
    - ``summary``: the chunk's numpy summary (``Runner.fetch``: status, alarm; rows lo..hi).
    - ``settings``: the study's ``[identify]``; ``index_offset``: as in ``Runner.run`` (a
      table holding only the chunk's slice: the scenarios' indices are row + offset).
    - ``alarm``: the alarm times the fits start from (default ``summary.alarm``, the energy
      monitor's; a study passes its detect rule's).

    **Returns:** ``{name: (hi − lo,) array}`` for :data:`COLUMNS`, in the chunk's row order:
    NaN (``estimate_ok`` False) for every row not identified (disabled, healthy, not
    detected or failed, an alarm before the onset, a drift, a sensor or actuator fault,
    process noise, a sensed model whose detectors do not determine every state) and for a
    fit that failed.
    """
    n = hi - lo
    out = empty_columns(n)
    if not settings.enabled or n == 0 or not states_measured(runner.model):
        return out
    alarm = np.asarray(summary.alarm if alarm is None else alarm, float)
    rows = np.nonzero(identifiable(table, lo, hi, summary.status, alarm))[0]
    model, config, flags = _prepared(runner)
    geo = Geometry.of(settings, config)
    if rows.size == 0 or geo.wide > config.n_steps + 1:
        return out
    alarm = np.round(alarm[rows] / config.dt)
    alarm = np.clip(alarm, 0, config.n_steps).astype(np.int32)
    param = table.param[lo + rows]
    size = _group_size(model, config)
    schedule = J.Schedule.of(geo.span, model.n_states)
    direct = flags["direct"][param]
    launched = []
    for take, full in _groups(direct, alarm, size):
        lanes = np.concatenate([take, np.full(size - take.size, take[-1])])  # padded
        arrays = _arrays(table, lo + rows[lanes], runner.seed, index_offset)
        arrays |= {k: jnp.asarray(v[param[lanes]]) for k, v in flags.items()}
        n_levels = len(schedule.offsets) if full else schedule.coarse
        arrays["levels"] = jnp.asarray(n_levels, jnp.int32)
        arrays["alarm"] = jnp.asarray(alarm[lanes])
        launched.append((take, _group(model, config, arrays, geo, settings.iterations)))
    est = {k: np.full(rows.size, np.nan) for k in ("value", "sd", "onset")}
    for take, e in launched:  # dispatched all before waiting for any
        for k in est:
            est[k][take] = np.asarray(getattr(e, k))[: take.size]
    i = lo + rows
    plant = np.asarray([float(model.params[k]) for k in model.parameter_names])[param]
    plant = plant * table.plant_scale[param, i]
    cols = estimate_columns(est, plant * (1 + table.magnitude[i]), plant)
    for k, v in cols.items():
        out[k][rows] = v
    return out


_PREPARED: dict = {}


def _prepared(runner):
    """The runner's model and config in float64 and its :func:`parameter_flags`, kept for
    the runner's lifetime (every chunk of a study shares them)."""
    hit = _PREPARED.get(id(runner))
    if hit is not None and hit[0]() is runner:
        return hit[1]
    model, config = _float64(runner.model, runner.config)
    value = (model, config, parameter_flags(model))
    _PREPARED.clear()  # one study at a time
    _PREPARED[id(runner)] = (weakref.ref(runner), value)
    return value


def parameter_flags(model) -> dict[str, np.ndarray]:
    """Per parameter: ``direct`` (the channels read it: :func:`~jfdi._identify.joint.direct`)
    and ``reciprocal`` (a storage element's: fitted as θ_nom/θ)."""
    sensed = bool(model.detector_names)
    storage = set(getattr(model, "energy_params", ()))
    return {
        "direct": np.asarray(J.direct(model, sensed)),
        "reciprocal": np.asarray([k in storage for k in model.parameter_names]),
    }


def _groups(direct: np.ndarray, alarm: np.ndarray, size: int):
    """``(lanes, full)`` groups of at most ``size`` lanes: a parameter the channels read
    directly needs the start's every level (``full``: its sample interval), the others only
    the coarse ones (the fit moves their onset freely), so each kind fills groups of its
    own; what is left of both shares the last groups (full: the padding of two part-filled
    groups costs more than the levels). Lanes by alarm: a group re-simulates to its latest."""
    left = []
    for kind in (False, True):
        sel = np.nonzero(direct == kind)[0]
        sel = sel[np.argsort(alarm[sel], kind="stable")]
        whole = sel.size // size * size
        for g in range(0, whole, size):
            yield sel[g : g + size], kind
        left.append(sel[whole:])
    rest = np.concatenate(left)
    rest = rest[np.argsort(alarm[rest], kind="stable")]
    for g in range(0, rest.size, size):
        take = rest[g : g + size]
        yield take, bool(np.any(direct[take]))


def _group_size(model, config: SimConfig) -> int:
    """Lanes per group: ``GROUP`` on each local device, fewer where the re-simulated states
    would pass ``BUFFER_BYTES``."""
    per_lane = 8 * (config.n_steps + 1) * max(1, model.n_states)
    return len(jax.local_devices()) * int(max(1, min(GROUP, BUFFER_BYTES // per_lane)))


def _arrays(table, rows: np.ndarray, seed: int, index_offset: int) -> dict:
    """The kernel's arrays of table rows ``rows`` (lanes last), the noise keys of scenarios
    ``rows + index_offset`` (as ``Runner.launch``)."""
    f = np.float64
    return {
        "param": jnp.asarray(table.param[rows], jnp.int32),
        "kind": jnp.asarray(table.kind[rows], jnp.int32),
        "magnitude": jnp.asarray(table.magnitude[rows], f),
        "onset": jnp.asarray(table.onset[rows], f),
        "t1": jnp.asarray(table.t1[rows], f),
        "noise": jnp.asarray(table.noise[rows], f),
        "scale": jnp.asarray(table.plant_scale[:, rows], f),
        "key": scenario_keys(seed, np.asarray(rows, np.int64) + index_offset),
    }


def estimate_columns(est: dict, true_value, plant_value) -> dict:
    """The estimate columns of estimates ``est`` (``value``, ``sd``, ``onset``) against the
    true faulty values and the plant's values before the fault."""
    v, sd = np.asarray(est["value"], float), np.asarray(est["sd"], float)
    true_value, plant_value = np.asarray(true_value, float), np.asarray(plant_value, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = (v - true_value) / (true_value - plant_value)
        ok = np.abs(v - true_value) <= J.Z95 * sd
    return {
        "estimate_value": v,
        "estimate_sd": sd,
        "estimate_rel_error": rel,
        "estimate_onset": np.asarray(est["onset"], float),
        "estimate_ok": ok & np.isfinite(sd),
    }


def identification_summary(frame) -> dict:
    """summary.json's ``identification`` from scenarios.parquet's rows (``fault``, the
    estimate columns): over the identified rows (a finite ``estimate_value``), ``identified``,
    ``median_abs_rel_error``, ``p90_abs_rel_error`` and ``coverage`` (the share of true
    values inside their 95 % interval), overall and ``by_fault``; ``failed``: the rows
    :func:`identifiable` would take (from ``detected``, ``kind``, ``target`` and
    ``early_alarm``, where the frame has them) whose fit gave no estimate."""
    found = np.isfinite(frame["estimate_value"].to_numpy(float))
    rows = frame[found]

    def stats(df) -> dict:
        e = np.abs(df["estimate_rel_error"].to_numpy(float))
        e = e[np.isfinite(e)]
        return {
            "identified": int(len(df)),
            "median_abs_rel_error": float(np.median(e)) if e.size else None,
            "p90_abs_rel_error": float(np.quantile(e, 0.9)) if e.size else None,
            "coverage": float(df["estimate_ok"].mean()) if len(df) else None,
        }

    out = stats(rows)
    if {"detected", "kind", "target", "early_alarm"} <= set(frame.columns):
        tried = (
            frame["detected"].to_numpy(bool)
            & (frame["kind"].to_numpy() == "abrupt")
            & (frame["target"].to_numpy() == "parameter")
            & ~frame["early_alarm"].to_numpy(bool)
        )
        out["failed"] = int(np.sum(tried & ~found))
    out["by_fault"] = {str(k): stats(g) for k, g in rows.groupby("fault", sort=True, observed=True)}
    return out
