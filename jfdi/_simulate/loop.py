"""One fault scenario end to end — faulty plant, measurements, energy residual R_d, isolation
residuals, per-scenario reductions — as one pure JAX function of arrays; and the same time
loop over recorded samples.

Every array may carry trailing batch axes (the lane layout ``(state, *batch)``: one array per
state, batch trailing), so the same function runs one scenario, a ``vmap`` of scenarios, or a
whole chunk of scenarios as one elementwise program (what the study engine does).

:func:`simulate` only orchestrates: :func:`pipeline` builds the parts — the source of the
samples (``jfdi._simulate.sources``: a plant integrator from ``jfdi._plant`` and the sensors,
or a recording), the residual families (``jfdi._residuals``) and the monitor
(``jfdi._detect.monitor``) — and :func:`run_loop` runs one ``lax.scan`` whose body calls, in
order, the source's step, each family's step and the monitor, on a typed loop state. The
replay of recorded data (``jfdi._replay``) is the same loop with a recording as the source.

A sensed model (one with detectors) measures its detectors' readings. When they determine
every state (``states_measured``), the families run on the states rebuilt from them, as on
measured states; otherwise there is no energy or state residual family (``None`` parts, NaN
reductions) and the loop carries the readings alone.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._detect.families import FamilySummary
from .._detect.monitor import Monitor, MonitorState
from .._errors import JfdiInputError
from .._model.ph import AbstractPortHamiltonian, states_measured
from .._plant.adaptive import DiffraxPlant
from .._plant.channel_faults import ActuatorFaultPart, SensorFaultPart
from .._plant.dynamics import Dynamics
from .._plant.events import event_instants
from .._plant.measure import Sensors
from .._plant.rk4 import RK4Plant
from .._registry import (
    CHECKS,
    FAMILIES,
    ISOLATING,
    MONITORED,
    REGISTRY,
    part_builder,
    wanted,
)
from .._residuals.protocol import PartContext, Sample, nominal_sample
from .._residuals.sensitivity import arr_sensitivity
from .._scenario.faults import DRIFT, ChannelFaults, Scenario
from .config import Detector, SimConfig
from .sources import AbstractSource, PlantSource
from .status import CHECK_STATUS, Status

# The family whose residual the monitor alarms on and reports (the paper's R_d); the state
# residuals' maxima it keeps are ISOLATING's.
_R_D = MONITORED
SENSITIVITY = "sensitivity"  # a directed statistic's part: ∂ARR/∂θ, and its trajectory's key

# What a trajectory can keep, each with a leading time axis (``save=True``: all of them):
# the loop's own arrays, then every family's residuals (its registry ``trajectory``).
_TRAJECTORY = ("t", "x", "x_meas", "u", "y_meas", "R_d", "r", "x_H", "readings", "arr")
TRAJECTORY = (
    *_TRAJECTORY,
    SENSITIVITY,
    *(t for f in FAMILIES if (t := REGISTRY[f].trajectory) not in _TRAJECTORY),
)


def undetermined_states(model) -> tuple[str, ...]:
    """The states a sensed model's detectors do not determine (``()`` without detectors)."""
    if not model.detector_names:
        return ()
    pairs = zip(model.state_names, model.reconstructable, strict=True)
    return tuple(s for s, ok in pairs if not ok)


class Summary(eqx.Module):
    """Per-scenario reductions (each field has the scenario's batch axes)."""

    status: Int[Array, " *batch"]
    score: Float[Array, " *batch"]  # max_t |R_d(t)|
    alarm: Float[Array, " *batch"]  # first t with |R_d| > threshold (NaN: none)
    crossings: Float[Array, " grid *batch"]  # the same for each grid threshold
    r_max: Float[Array, " state *batch"]  # max_t |r_i(t)|
    x_max: Float[Array, " state *batch"]  # max_t |x_meas,i(t)|
    energy_in: Float[Array, " *batch"]  # ∫ |yᵀu| dt
    rd_final: Float[Array, " *batch"]
    arr_max: Float[Array, " arr *batch"]  # max_t |ARR residual| (sensed models; else no rows)
    families: tuple = ()  # a FamilySummary per family of the detector's (jfdi._detect.families)
    # A family that does not run (a sensed model whose detectors do not determine every
    # state) leaves its reductions NaN: score, alarm, crossings, energy_in and rd_final
    # (energy), r_max (state residuals), x_max (measured states).


class LoopState(eqx.Module):
    """What the time loop carries from sample k − 1 to sample k."""

    source: object  # the source's state (a simulated plant's: jfdi._simulate.sources)
    x_meas: list  # measured states: the next sample's x_prev, and reduced one iteration later
    residuals: tuple  # each residual part's state (Pipeline.residuals' order)
    monitor: MonitorState
    readings: list  # the detectors' readings (sensed models; else empty)
    families: tuple = ()  # each family's FamilyState (the detector's families; else none)


class Pipeline(eqx.Module):
    """The parts of one run of the loop, built once before it."""

    source: AbstractSource  # the samples': a simulated plant, or a recording
    # The residual parts that run (AbstractResidual): the families', in FAMILIES order, then
    # a directed statistic's ∂ARR/∂θ (SENSITIVITY), which its statistic reads.
    residuals: tuple
    monitor: Monitor
    model: AbstractPortHamiltonian
    nominal: dict
    dt: Float[Array, ""]
    batch: tuple = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True, default=())  # the residual parts' names
    families: tuple = ()  # a FamilyMonitor per family of the detector's

    def part(self, family: str):
        """The residual part of ``family`` (``None``: it does not run)."""
        return self.residuals[self.names.index(family)] if family in self.names else None

    def state(self, c: LoopState, family: str):
        """``family``'s state in the carried loop state (``None``: it does not run)."""
        return c.residuals[self.names.index(family)] if family in self.names else None

    def checks(self, c: LoopState) -> dict:
        """``{kind: lanes}``: every residual part's :meth:`~AbstractResidual.checks` of the
        carried state, with the monitor's reductions of them (the state residuals' maxima,
        and max|R_d| where it reduces R_d)."""
        out = {"residual": list(c.monitor.r_max)}
        if self.states:
            out["energy"] = [c.monitor.score]
        for part, s in zip(self.residuals, c.residuals, strict=True):
            for kind, lanes in part.checks(s).items():
                out[kind] = out.get(kind, []) + list(lanes)
        return out

    def reductions(self, c: LoopState) -> dict:
        """``{field: lanes}``: every residual part's per-scenario results of the carried
        state (:meth:`~AbstractResidual.reductions`)."""
        out = {}
        for part, s in zip(self.residuals, c.residuals, strict=True):
            out |= part.reductions(s)
        return out

    def family_values(self, c: LoopState) -> list:
        """Each family's component residuals (lanes) of the carried state."""
        return [self.part(f.name).components(self.state(c, f.name)) for f in self.families]

    def families_step(self, c: LoopState, k) -> tuple:
        """The families' states with sample ``k`` (the carried values) reduced."""
        vals = self.family_values(c)
        sens = self.part(SENSITIVITY)
        reg = None if sens is None else sens.value(self.state(c, SENSITIVITY))
        return tuple(
            f.step(s, v, k, reg if f.design is not None else None)
            for f, s, v in zip(self.families, c.families, vals, strict=True)
        )

    @property
    def states(self) -> bool:
        """Whether there are measured states (else the monitor keeps the readings')."""
        return _R_D in self.names

    def sample(self, k, x_meas, y_meas, u, x_prev=None, readings=(), u_dot=()) -> Sample:
        """Sample ``k``'s measurements with the nominal model evaluated on them."""
        t = k * self.dt
        return nominal_sample(
            self.model,
            self.nominal,
            t,
            x_meas,
            y_meas,
            u,
            x_prev,
            readings=readings,
            u_dot=u_dot,
        )

    def values(self, c: LoopState):
        """What the monitor reduces of the carried state: (R_d or None, the state
        residuals, the measured channels: states, or a sensed model's readings)."""
        energy, isolation = self.part(_R_D), self.part(ISOLATING)
        rd = None if energy is None else energy.value(self.state(c, _R_D))
        r = [] if isolation is None else isolation.value(self.state(c, ISOLATING))
        return rd, r, (c.x_meas if self.states else c.readings)


def pipeline(model, scenario: Scenario, config: SimConfig, detector: Detector, record=None):
    """The parts for ``scenario``: its plant and sensors as the source of the samples, or
    ``record`` (a function of the nominal parameters and dt to a
    :class:`~jfdi._simulate.sources.RecordSource`): the recorded samples instead."""
    dtype = jnp.dtype(config.dtype)
    nominal = {k: v.astype(dtype) for k, v in model.params.items()}
    n, m = model.n_states, model.n_inputs
    sensed = bool(model.detector_names)
    families = states_measured(model)
    dt = jnp.asarray(config.dt, dtype)
    plant = {k: jnp.asarray(v, dtype) for k, v in scenario.plant_params.items()}
    batch = jnp.broadcast_shapes(
        scenario.sigma.shape[1:],
        scenario.faults.param.shape[1:],
        *(v.shape for v in plant.values()),
    )
    # σ per measured channel: states then outputs, or a sensed model's detectors.
    channels = len(model.detector_names) if sensed else n + m
    sigma = jnp.broadcast_to(scenario.sigma.astype(dtype), (channels, *batch))
    if sensed:
        sig_d, sig_y = list(sigma), []
        # A rebuilt state's σ is θ·σ of its reading (for the noise bias).
        detectors = model.state_detectors if families else ()
        sig_x = [nominal[model.energy_params[i]] * sig_d[d] for i, d in enumerate(detectors)]
    else:
        sig_d, sig_x, sig_y = [], list(sigma[:n]), list(sigma[n:])
    if record is None:
        sigmas = (sig_x, sig_y, sig_d)
        source = _plant_source(model, scenario, config, nominal, plant, batch, sigmas)
    else:
        source = record(nominal, dt)
    corrected = detector.quadrature == "corrected" or (
        detector.quadrature == "auto" and dtype != jnp.float32
    )
    monitor = Monitor(
        jnp.asarray(detector.threshold, dtype), jnp.asarray(detector.grid, dtype).reshape(-1)
    )
    # Each family whose needs the model meets builds its part (jfdi._registry).
    level = scenario.process if config.process and record is None else None
    level = jnp.zeros(batch, dtype) if level is None else jnp.broadcast_to(level, batch)
    sig_p = [level.astype(dtype) * c for c in model.process_noise_factors()]
    options = {f: dict(kv) for f, kv in detector.options}
    ctx = PartContext(model, nominal, dt, batch, detector, corrected, sig_x, sig_p, options)
    needs = {"states": families, "arrs": sensed}
    asked = set(detector.residuals) | {f.name for f in detector.families}
    runs = [f for f in FAMILIES if needs[REGISTRY[f].needs] and wanted(f, asked)]
    parts = {f: part_builder(f)(ctx) for f in runs}
    parts = {f: p for f, p in parts.items() if p is not None}
    arr = parts.get("arr")
    monitors = _family_monitors(model, detector, config, families, arr)
    directed = [f for f in detector.families if f.design is not None]
    if directed and arr is not None:  # ∂ARR/∂θ of the directed statistic's parameter θ
        parts[SENSITIVITY] = arr_sensitivity(model, arr, directed[0].parameter, sig_d, dt)
    names = tuple(parts)
    return Pipeline(
        source, tuple(parts[f] for f in names), monitor, model, nominal, dt, batch, names, monitors
    )


def _plant_source(model, scenario: Scenario, config: SimConfig, nominal, plant, batch, sigma):
    """The scenario's plant integrator and sensors (``nominal``, ``plant``: the detector's
    and the plant's parameters; ``sigma``: the per-channel σ lanes of the states, the
    outputs and a sensed model's detectors)."""
    dtype = jnp.dtype(config.dtype)
    sig_x, sig_y, sig_d = sigma
    dt = jnp.asarray(config.dt, dtype)
    faults = scenario.faults
    faults = eqx.tree_at(
        lambda f: (f.value, f.t0, f.t1),
        faults,
        (faults.value.astype(dtype), faults.t0.astype(dtype), faults.t1.astype(dtype)),
    )
    # Lane form: one array of batch shape per state / channel, so the compiled loop is the
    # few elementwise terms of the model, with no stacking or slicing per step.
    x0 = [jnp.broadcast_to(v, batch) for v in model.x0.astype(dtype)]
    key = jnp.broadcast_to(scenario.key, (2, *batch))
    events = event_instants(model, faults, batch, dtype)
    actuator = None
    if scenario.actuator is not None:  # static: without it the plant's inputs are nominal
        actuator, act_events = _actuator_part(model, scenario.actuator, batch, dtype)
        events = events + act_events
    dynamics = Dynamics(model, faults.profile(plant, model.parameter_names).at, dtype, actuator)
    if config.plant == "rk4":
        integrator = RK4Plant(
            dynamics, events, dt, batch, config.substeps, config.n_steps, config.t_end
        )
    else:
        integrator = DiffraxPlant(
            dynamics, events, config.dt, config.t_end, config.n_steps, config.rtol, config.atol
        )
    if config.process:  # static: without it the loop has no process noise at all
        process = 0.0 if scenario.process is None else scenario.process
        integrator = integrator.with_process_noise(process, key)
    sensor = None
    if scenario.sensor is not None:  # static: without it the loop carries no held values
        channels = len(model.detector_names) or model.n_states + model.n_inputs
        sensor = SensorFaultPart.of(_lanes(scenario.sensor, batch, dtype), channels)
    if model.detector_names:
        sensors = Sensors(dynamics, [], [], key, dt, config.noise, sig_d, nominal, sensor)
    else:
        sensors = Sensors(dynamics, sig_x, sig_y, key, dt, config.noise, faults=sensor)
    return PlantSource(integrator, sensors, x0)


def _family_monitors(model, detector: Detector, config: SimConfig, states: bool, arr) -> tuple:
    """The detector's families as loop parts, each checked against what runs: the energy
    and state families need measured states, the ARR family a sensed model's ARRs."""
    out = []
    for f in detector.families:
        kind = REGISTRY[f.name]
        runs = {"states": states, "arrs": arr is not None}[kind.needs]
        if not runs:
            raise JfdiInputError(f"the {f.name} family does not run on model {model.name!r}")
        size = {"one": 1, "states": model.n_states, "arrs": len(arr.arrs) if arr else 0}
        if f.scale.shape[0] != size[kind.components]:
            raise JfdiInputError(
                f"the {f.name} family has {f.scale.shape[0]} spreads for "
                f"{size[kind.components]} residuals"
            )
        out.append(f.monitor(config.dt, jnp.dtype(config.dtype), detector.window))
    return tuple(out)


def _lanes(f: ChannelFaults, batch, dtype) -> ChannelFaults:
    """Channel faults in the loop's dtype, broadcast to the batch."""
    f = f.astype(dtype)
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (a.shape[0], *batch)), f)


def _actuator_part(model, faults: ChannelFaults, batch, dtype):
    """The actuator-fault part and its instants (onsets, drift ends: the plant splits its
    steps there as at a parametric fault's)."""
    f = _lanes(faults, batch, dtype)
    ev = [jnp.where(f.active[j], f.t0[j], -1.0) for j in range(f.n)]
    ev += [jnp.where(f.active[j] & (f.kind[j] == DRIFT), f.t1[j], -1.0) for j in range(f.n)]
    return ActuatorFaultPart.of(f, model, dtype), [e.astype(dtype) for e in ev]


def _stack(v: list, batch, dtype):
    return jnp.stack(v) if v else jnp.zeros((0, *batch), dtype)


def _record(parts: Pipeline, names: tuple, x: list, sample: Sample, state: LoopState) -> dict:
    """The named arrays of one sample (``names`` from :data:`TRAJECTORY`)."""
    out = {
        "t": jnp.broadcast_to(sample.t, parts.batch),
        "x": x,
        "x_meas": sample.x_meas,
        "u": [jnp.broadcast_to(v, parts.batch) for v in sample.u],
        "y_meas": sample.y_meas,
        "readings": sample.readings,
    }
    for part, s in zip(parts.residuals, state.residuals, strict=True):
        out |= part.record(s, sample)
    batch, dtype = parts.batch, parts.dt.dtype
    return {
        k: _stack(v, batch, dtype) if isinstance(v, list) else v
        for k, v in out.items()
        if k in names
    }


def _iteration(parts: Pipeline, names: tuple, c: LoopState, k, per_step):
    """Loop iteration ``k``: sample k from the state at sample k − 1."""
    source, x, (x_meas, y_meas, u, readings, u_dot) = parts.source.step(c.source, k, per_step)
    monitor = parts.monitor.check_plant(c.monitor, x)
    # Sample k − 1 (k = 1: sample 0) reduced from the carried values (see _detect.monitor).
    monitor = parts.monitor.step(monitor, (k - 1) * parts.dt, *parts.values(c))
    sample = parts.sample(k, x_meas, y_meas, u, c.x_meas, readings, u_dot)
    residuals = tuple(
        part.step(s, sample, k) for part, s in zip(parts.residuals, c.residuals, strict=True)
    )
    fams = parts.families_step(c, k - 1) if parts.families else ()
    state = LoopState(source, x_meas, residuals, monitor, readings, fams)
    return state, (_record(parts, names, x, sample, state) if names else None)


def _start(parts: Pipeline):
    """The loop state at sample 0, what the loop scans, the source's status, and the plant
    states and :class:`Sample` at sample 0."""
    source0, per_step, ok, x0, (xm0, ym0, u0, rd0, ud0) = parts.source.init()
    k0 = jnp.asarray(0, jnp.int32)
    sample0 = parts.sample(k0, xm0, ym0, u0, None, rd0, ud0)
    residuals0 = tuple(part.init(sample0) for part in parts.residuals)
    if parts.states:
        monitor0 = parts.monitor.init(xm0, parts.batch, parts.dt.dtype)
    else:  # the readings' maxima (their finiteness), no state residuals
        monitor0 = parts.monitor.init(rd0, parts.batch, parts.dt.dtype, residuals=0)
    fams0 = tuple(f.init(parts.batch, parts.dt.dtype) for f in parts.families)
    c0 = LoopState(source0, xm0, residuals0, monitor0, rd0, fams0)
    return c0, per_step, ok, x0, sample0


def run_loop(parts: Pipeline, names: tuple, n_steps: int, end=None):
    """The time loop over samples 0 … ``n_steps`` of ``parts.source``: ``(state, ok,
    trajectory)``, the loop state with every sample reduced, the source's status (``None``:
    it cannot fail) and, when ``names`` (of :data:`TRAJECTORY`) are recorded, their arrays
    with a leading time axis (else ``None``).

    ``end`` (an integer array, at most ``n_steps``; ``None``: ``n_steps``): the last sample
    that counts, a ``while`` loop's bound instead of the scan's length: the loop runs
    samples 1 … ``end`` of what the source holds for ``n_steps``, and the trajectory's rows
    past ``end`` are zeros (callers cut them). One program for every record length padded
    to ``n_steps``."""
    c0, per_step, ok, x0, sample0 = _start(parts)
    first = None  # sample 0's record
    if end is None:
        ks = jnp.arange(1, n_steps + 1, dtype=jnp.int32)
        step = lambda c, inp: _iteration(parts, names, c, *inp)  # noqa: E731
        c, recs = jax.lax.scan(step, c0, (ks, per_step))
    else:
        first = _record(parts, names, x0, sample0, c0) if names else None
        c, recs = _bounded_loop(parts, names, c0, per_step, n_steps, end, first)
    last = c.monitor  # the last sample is reduced after the loop
    k_last = jnp.asarray(n_steps if end is None else end, jnp.int32)
    last = parts.monitor.step(last, k_last * parts.dt, *parts.values(c))
    fams = parts.families_step(c, k_last) if parts.families else ()
    c = eqx.tree_at(lambda s: (s.monitor, s.families), c, (last, fams))
    if not names:
        return c, ok, None
    if first is None:
        first = _record(parts, names, x0, sample0, c0)
    return c, ok, jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, recs)


def _bounded_loop(parts: Pipeline, names: tuple, c0, per_step, n_steps: int, end, first):
    """Iterations 1 … ``end`` as the scan lowers them (the sample's slice of ``per_step``
    in, the record's row out, into buffers shaped as sample 0's record ``first``), ``end``
    data: ``(state, records)``."""

    def row(k):
        return jax.tree.map(lambda a: jax.lax.dynamic_index_in_dim(a, k - 1, 0, False), per_step)

    k1 = jnp.asarray(1, jnp.int32)
    recs0 = jax.tree.map(lambda a: jnp.zeros((n_steps, *a.shape), a.dtype), first)

    def body(carry):
        k, c, recs = carry
        c, rec = _iteration(parts, names, c, k, row(k))
        if names:
            recs = jax.tree.map(
                lambda b, r: jax.lax.dynamic_update_index_in_dim(b, r, k - 1, 0), recs, rec
            )
        return k + 1, c, recs

    _, c, recs = jax.lax.while_loop(lambda carry: carry[0] <= end, body, (k1, c0, recs0))
    return c, recs


def _finite_all(lanes: list, batch):
    out = jnp.ones(batch, bool)
    for v in lanes:
        out = out & jnp.isfinite(v)
    return out


def _status(parts: Pipeline, c: LoopState, ok):
    """Each lane's :class:`Status` and whether its numbers are finite. The plant's finiteness
    is tracked in the loop; the rest is read off the carried reductions at the end: a NaN
    ever seen stays NaN in a running maximum (``jnp.maximum`` propagates it) and an
    infinity stays infinite, so the maxima (and R_d's last value) are finite exactly when
    every sample was. The most upstream failure is the one reported."""
    mon, batch = c.monitor, parts.batch
    # Lowest priority first; a family that does not run has nothing to check.
    found = parts.checks(c)
    checks = [(CHECK_STATUS[k], _finite_all(found[k], batch)) for k in CHECKS if k in found]
    checks += [
        (Status.NONFINITE_MEASUREMENT, _finite_all(mon.x_max, batch)),  # or the readings'
        (Status.NONFINITE, mon.finite),
    ]
    status = jnp.full(batch, Status.OK, jnp.int32)
    finite = jnp.ones(batch, bool)
    for code, good in checks:
        status = jnp.where(good, status, code).astype(jnp.int32)
        finite = finite & good
    if ok is not None:  # max steps or another solver failure: say so
        status = jnp.where(ok, status, Status.SOLVER).astype(jnp.int32)
    return status, finite


def _summary(parts: Pipeline, c: LoopState, ok) -> Summary:
    """The per-scenario results; a scenario with a non-finite plant state, measurement or
    residual is a failure (its status says which) and NaN throughout."""
    mon = c.monitor
    status, finite = _status(parts, c, ok)

    def mask(v):
        return jnp.where(finite, v, jnp.nan)

    batch, dtype = parts.batch, parts.dt.dtype
    got = parts.reductions(c)
    arr_max = _stack(got.get("arr_max", []), batch, dtype)
    fams = tuple(
        FamilySummary(
            mask(f.score(s, batch, dtype)),
            mask(f.alarm(s, batch, dtype)),
            mask(_stack(f.peaks(s), batch, dtype)),
            mask(_stack(s.sumsq, batch, dtype)),
        )
        for f, s in zip(parts.families, c.families, strict=True)
    )
    if not parts.states:  # no energy family, no state residuals, no measured states
        n = parts.model.n_states

        def nan(*shape):
            return jnp.full((*shape, *batch), jnp.nan, dtype)

        return Summary(
            status=status,
            score=nan(),
            alarm=nan(),
            crossings=nan(*mon.crossings.shape[:1]),
            r_max=nan(n),
            x_max=nan(n),
            energy_in=nan(),
            rd_final=nan(),
            arr_max=mask(arr_max),
            families=fams,
        )
    return Summary(
        status=status,
        score=mask(mon.score),
        alarm=mask(mon.alarm),
        crossings=mask(mon.crossings),
        r_max=mask(_stack(mon.r_max, batch, dtype)),
        x_max=mask(_stack(mon.x_max, batch, dtype)),
        energy_in=mask(got["energy_in"]),
        rd_final=mask(got["rd_final"]),
        arr_max=mask(arr_max),
        families=fams,
    )


def _names(save: bool, record) -> tuple:
    names = tuple(record) if record is not None else (TRAJECTORY if save else ())
    unknown = [n for n in names if n not in TRAJECTORY]
    if unknown:
        raise JfdiInputError(f"record: unknown {unknown[0]!r} (allowed: {', '.join(TRAJECTORY)})")
    return names


def simulate(
    model: AbstractPortHamiltonian,
    scenario: Scenario,
    config: SimConfig,
    detector: Detector,
    save: bool = False,
    record: tuple[str, ...] | None = None,
    end=None,
):
    """Run one scenario (or a batch, trailing axes) through plant, sensors and detector.

    - ``model``: nominal (the detector's parameters are ``model.params``).
    - ``scenario``: plant parameters, faults, noise σ and key.
    - ``config``: time grid and plant integrator; ``detector``: detector settings.
    - ``save``: static; keep every per-sample trajectory of :data:`TRAJECTORY`.
    - ``record``: static; the names of :data:`TRAJECTORY` to keep instead (overrides
      ``save``).
    - ``end``: the last sample that counts (an integer array; ``None``: the horizon's last):
      :func:`run_loop`.

    **Returns:** ``(summary, trajectory)``: a :class:`Summary` and, when something is
    recorded, a dict of arrays with a leading time axis (``t``, ``x`` (plant), ``x_meas``,
    ``u``, ``y_meas``, ``R_d``, ``r`` (state residuals), ``x_H`` (nominal computed
    states), ``readings`` (a sensed model's detectors; no rows without detectors), ``arr``
    (a sensed model's ARR residuals) and ``sensitivity`` (their ∂/∂θ, where the detector
    has a directed statistic)); else ``None``. Without the energy and state residual
    families (a sensed model whose detectors do not determine every state) there is no
    ``R_d``, ``r`` nor ``x_H``, and ``x_meas`` and ``y_meas`` have no rows.
    """
    names = _names(save, record)
    parts = pipeline(model, scenario, config, detector)
    c, ok, traj = run_loop(parts, names, config.n_steps, end)
    return _summary(parts, c, ok), traj
