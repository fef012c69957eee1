"""One fault scenario end to end — faulty plant, measurements, energy residual R_d, isolation
residuals, per-scenario reductions — as one pure JAX function of arrays.

Every array may carry trailing batch axes (the lane layout ``(state, *batch)``: one array per
state, batch trailing), so the same function runs one scenario, a ``vmap`` of scenarios, or a
whole chunk of scenarios as one elementwise program (what the study engine does).

:func:`simulate` only orchestrates: it builds the parts — a plant integrator
(``jfdi._plant``), the sensors, the residual families (``jfdi._residuals``) and the monitor
(``jfdi._detect.monitor``) — and runs one ``lax.scan`` whose body calls, in order, the
integrator's step, the measurement, each family's step and the monitor, on a typed loop state.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._detect.monitor import Monitor, MonitorState
from .._errors import JfdiInputError
from .._model.ph import AbstractPortHamiltonian
from .._plant.adaptive import DiffraxPlant
from .._plant.dynamics import Dynamics, constant
from .._plant.events import event_instants
from .._plant.integrator import AbstractPlant
from .._plant.measure import Sensors
from .._plant.rk4 import RK4Plant
from .._residuals.energy import EnergyResidual, EnergyState, noise_bias_weights
from .._residuals.protocol import AbstractResidual, Sample, nominal_sample
from .._residuals.state import MeasuredResidual, MeasuredState, ParallelResidual, ParallelState
from .._scenario.faults import Scenario
from .config import Detector, SimConfig
from .status import Status

# What a trajectory can keep, each with a leading time axis (``save=True``: all of them).
TRAJECTORY = ("t", "x", "x_meas", "u", "y_meas", "R_d", "r", "x_H")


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


class LoopState(eqx.Module):
    """What the time loop carries from sample k − 1 to sample k."""

    plant: object  # the integrator's state
    noise: list  # the next sample's normals, packed: drawn one step ahead (see _iteration)
    x_meas: list  # measured states: the next sample's x_prev, and reduced one iteration later
    energy: EnergyState
    isolation: MeasuredState | ParallelState  # the state residuals'
    monitor: MonitorState


class Pipeline(eqx.Module):
    """The parts of one simulation, built once before the loop."""

    plant: AbstractPlant
    sensors: Sensors
    energy: EnergyResidual
    isolation: AbstractResidual
    monitor: Monitor
    model: AbstractPortHamiltonian
    nominal: dict
    dt: Float[Array, ""]
    batch: tuple = eqx.field(static=True)

    def sample(self, k, x_meas, y_meas, u, x_prev=None) -> Sample:
        """Sample ``k``'s measurements with the nominal model evaluated on them."""
        t = k * self.dt
        return nominal_sample(self.model, self.nominal, t, x_meas, y_meas, u, x_prev)


def _pipeline(model, scenario: Scenario, config: SimConfig, detector: Detector):
    """The parts for ``scenario`` and the initial plant states (lanes)."""
    dtype = jnp.dtype(config.dtype)
    nominal = {k: v.astype(dtype) for k, v in model.params.items()}
    plant = {k: jnp.asarray(v, dtype) for k, v in scenario.plant_params.items()}
    faults = scenario.faults
    faults = eqx.tree_at(
        lambda f: (f.value, f.t0, f.t1),
        faults,
        (faults.value.astype(dtype), faults.t0.astype(dtype), faults.t1.astype(dtype)),
    )
    n, m = model.n_states, model.n_inputs
    dt = jnp.asarray(config.dt, dtype)
    batch = jnp.broadcast_shapes(
        scenario.sigma.shape[1:], faults.param.shape[1:], *(v.shape for v in plant.values())
    )
    # Lane form: one array of batch shape per state / channel, so the compiled loop is the
    # few elementwise terms of the model, with no stacking or slicing per step.
    x0 = [jnp.broadcast_to(v, batch) for v in model.x0.astype(dtype)]
    sigma = jnp.broadcast_to(scenario.sigma.astype(dtype), (n + m, *batch))
    sig_x, sig_y = list(sigma[:n]), list(sigma[n:])
    key = jnp.broadcast_to(scenario.key, (2, *batch))
    events = event_instants(model, faults, batch, dtype)
    dynamics = Dynamics(model, faults.profile(plant, model.parameter_names).at, dtype)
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
    corrected = detector.quadrature == "corrected" or (
        detector.quadrature == "auto" and dtype != jnp.float32
    )
    bias = None
    if detector.bias_correction:
        bias_w = noise_bias_weights(model).astype(dtype)
        bias = sum(bias_w[i] * sig_x[i] ** 2 for i in range(n))
    if detector.form == "measured":
        isolation = MeasuredResidual(dt, batch, detector.window, corrected)
    else:
        isolation = ParallelResidual(Dynamics(model, constant(nominal), dtype), dt, batch)
    monitor = Monitor(
        jnp.asarray(detector.threshold, dtype), jnp.asarray(detector.grid, dtype).reshape(-1)
    )
    parts = Pipeline(
        integrator,
        Sensors(dynamics, sig_x, sig_y, key, dt, config.noise),
        EnergyResidual(model, nominal, dt, bias, batch, corrected),
        isolation,
        monitor,
        model,
        nominal,
        dt,
        batch,
    )
    return parts, x0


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
    }
    out |= parts.energy.record(state.energy, sample)
    out |= parts.isolation.record(state.isolation, sample)
    batch, dtype = parts.batch, parts.dt.dtype
    return {
        k: _stack(v, batch, dtype) if isinstance(v, list) else v
        for k, v in out.items()
        if k in names
    }


def _iteration(parts: Pipeline, names: tuple, c: LoopState, k, per_step):
    """Loop iteration ``k``: sample k from the state at sample k − 1."""
    plant_state = parts.plant.step(c.plant, k, per_step)
    x = parts.plant.states(plant_state)
    monitor = parts.monitor.check_plant(c.monitor, x)
    x_meas, y_meas, u = parts.sensors.measure(x, k, c.noise)
    # Sample k + 1's normals, carried as loop state: computed once; drawn where they are
    # used, XLA fuses (recomputes) the integer hash into each of their consumers.
    noise = parts.sensors.normals(k + 1)
    # Sample k − 1 (k = 1: sample 0) reduced from the carried values (see _detect.monitor).
    monitor = parts.monitor.step(
        monitor,
        (k - 1) * parts.dt,
        parts.energy.value(c.energy),
        parts.isolation.value(c.isolation),
        c.x_meas,
    )
    sample = parts.sample(k, x_meas, y_meas, u, c.x_meas)
    energy = parts.energy.step(c.energy, sample, k)
    isolation = parts.isolation.step(c.isolation, sample, k)
    state = LoopState(plant_state, noise, x_meas, energy, isolation, monitor)
    return state, (_record(parts, names, x, sample, state) if names else None)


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
    energy = jnp.isfinite(mon.score) & jnp.isfinite(c.energy.residual)
    checks = (  # lowest priority first
        (Status.NONFINITE_RESIDUAL, _finite_all(mon.r_max, batch)),
        (Status.NONFINITE_ENERGY, energy & jnp.isfinite(c.energy.energy_in)),
        (Status.NONFINITE_MEASUREMENT, _finite_all(mon.x_max, batch)),
        (Status.NONFINITE, mon.finite),
    )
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
    return Summary(
        status=status,
        score=mask(mon.score),
        alarm=mask(mon.alarm),
        crossings=mask(mon.crossings),
        r_max=mask(_stack(mon.r_max, batch, dtype)),
        x_max=mask(_stack(mon.x_max, batch, dtype)),
        energy_in=mask(c.energy.energy_in),
        rd_final=mask(c.energy.residual),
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
):
    """Run one scenario (or a batch, trailing axes) through plant, sensors and detector.

    - ``model``: nominal (the detector's parameters are ``model.params``).
    - ``scenario``: plant parameters, faults, noise σ and key.
    - ``config``: time grid and plant integrator; ``detector``: detector settings.
    - ``save``: static; keep every per-sample trajectory of :data:`TRAJECTORY`.
    - ``record``: static; the names of :data:`TRAJECTORY` to keep instead (overrides
      ``save``).

    **Returns:** ``(summary, trajectory)``: a :class:`Summary` and, when something is
    recorded, a dict of arrays with a leading time axis (``t``, ``x`` (plant), ``x_meas``,
    ``u``, ``y_meas``, ``R_d``, ``r`` (isolation residuals), ``x_H`` (nominal computed
    states)); else ``None``.
    """
    names = _names(save, record)
    parts, x0 = _pipeline(model, scenario, config, detector)
    plant0, per_step, ok = parts.plant.init(x0)
    k0 = jnp.asarray(0, jnp.int32)
    xm0, ym0, u0 = parts.sensors.measure(x0, k0, parts.sensors.normals(k0))
    sample0 = parts.sample(k0, xm0, ym0, u0)
    c0 = LoopState(
        plant0,
        parts.sensors.normals(jnp.asarray(1, jnp.int32)),
        xm0,
        parts.energy.init(sample0),
        parts.isolation.init(sample0),
        parts.monitor.init(xm0, parts.batch, parts.dt.dtype),
    )
    ks = jnp.arange(1, config.n_steps + 1, dtype=jnp.int32)
    c, recs = jax.lax.scan(lambda c, inp: _iteration(parts, names, c, *inp), c0, (ks, per_step))
    last = c.monitor  # the last sample is reduced after the loop
    last = parts.monitor.step(
        last,
        jnp.asarray(config.n_steps, jnp.int32) * parts.dt,
        parts.energy.value(c.energy),
        parts.isolation.value(c.isolation),
        c.x_meas,
    )
    summary = _summary(parts, eqx.tree_at(lambda s: s.monitor, c, last), ok)
    if not names:
        return summary, None
    first = _record(parts, names, x0, sample0, c0)
    traj = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, recs)
    return summary, traj
