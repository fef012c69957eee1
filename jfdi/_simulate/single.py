"""The single-scenario pipeline of the paper: build a scenario from readable fault specs, run
it, calibrate thresholds on healthy replicates, isolate, and export."""

from __future__ import annotations

import dataclasses
import math
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._bondgraph.signatures import IsolationTable, isolation_table
from .._errors import JfdiInputError
from .._model.ph import AbstractPortHamiltonian
from .._scenario.faults import ABRUPT, DRIFT, Faults, Scenario
from .._scenario.noise import scenario_keys
from .config import Detector, SimConfig
from .loop import simulate
from .status import STATUS


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    """A parametric fault: ``param`` goes to ``value`` at ``t0`` (abrupt, ``t1 is None``) or
    ramps linearly from its nominal value at ``t0`` to ``value`` at ``t1`` (drift)."""

    param: str
    value: float
    t0: float
    t1: float | None = None

    @property
    def kind(self) -> str:
        return "abrupt" if self.t1 is None else "drift"

    @classmethod
    def parse(cls, spec: str) -> FaultSpec:
        """``PARAM=VALUE@T0`` (abrupt) or ``PARAM=VALUE@T0:T1`` (drift)."""
        m = re.fullmatch(r"\s*([A-Za-z_][\w.]*)\s*=\s*([^@]+)@([^:]+)(?::(.+))?\s*", spec)
        if not m:
            raise JfdiInputError(f"fault {spec!r}: expected PARAM=VALUE@T0 or PARAM=VALUE@T0:T1")
        try:
            nums = [float(v) for v in m.group(2, 3) if v is not None]
            t1 = float(m.group(4)) if m.group(4) is not None else None
        except ValueError:
            raise JfdiInputError(f"fault {spec!r}: VALUE, T0 and T1 must be numbers") from None
        return cls(m.group(1), nums[0], nums[1], t1)


def check_faults(model: AbstractPortHamiltonian, faults, t_end: float, where: str = "fault"):
    """Validate fault specs against a model and horizon (raises JfdiInputError)."""
    for f in faults:
        label = f"{where} {f.param}={f.value}@{f.t0}" + (f":{f.t1}" if f.t1 is not None else "")
        if f.param not in model.params:
            raise JfdiInputError(
                f"{label}: unknown parameter {f.param!r} (model "
                f"{model.name!r} has {', '.join(model.parameter_names)})"
            )
        for name, v in (("value", f.value), ("t0", f.t0), ("t1", f.t1)):
            if v is not None and not math.isfinite(v):
                raise JfdiInputError(f"{label}: {name} must be finite")
        if f.value <= 0 and _positive(model, f.param):
            raise JfdiInputError(f"{label}: {f.param} must stay positive (got {f.value})")
        if not 0 <= f.t0 <= t_end:
            raise JfdiInputError(f"{label}: onset {f.t0} outside [0, {t_end}]")
        if f.t1 is not None and not f.t1 > f.t0:
            raise JfdiInputError(f"{label}: drift end t1 = {f.t1} must be after t0 = {f.t0}")


def _positive(model, name) -> bool:
    graph = getattr(model, "graph", None)
    if graph is None:
        return True
    return graph.elements[name].type in ("I", "C", "R")


def make_faults(model: AbstractPortHamiltonian, faults, n_slots: int | None = None) -> Faults:
    """Fault specs → fault arrays (padded with inactive slots to ``n_slots``)."""
    faults = list(faults)
    n = max(1, len(faults)) if n_slots is None else n_slots
    names = model.parameter_names
    pad = n - len(faults)
    idx = [names.index(f.param) for f in faults] + [0] * pad
    kind = [ABRUPT if f.t1 is None else DRIFT for f in faults] + [ABRUPT] * pad
    value = [f.value for f in faults] + [0.0] * pad
    t0 = [f.t0 for f in faults] + [0.0] * pad
    t1 = [f.t0 if f.t1 is None else f.t1 for f in faults] + [0.0] * pad
    active = [True] * len(faults) + [False] * pad
    return Faults(
        jnp.asarray(idx),
        jnp.asarray(kind),
        jnp.asarray(value, float),
        jnp.asarray(t0, float),
        jnp.asarray(t1, float),
        jnp.asarray(active),
    )


def make_scenario(
    model: AbstractPortHamiltonian,
    faults=(),
    *,
    noise=0.0,
    seed: int = 0,
    index: int = 0,
    plant_params: dict | None = None,
) -> Scenario:
    """One scenario. ``noise``: σ for every measured channel (scalar) or per channel (states,
    then port outputs). ``plant_params``: the plant's own values (default: the model's)."""
    nch = model.n_states + model.n_inputs
    sigma = jnp.broadcast_to(jnp.asarray(noise, float), (nch,))
    if not bool(jnp.all(jnp.isfinite(sigma))) or bool(jnp.any(sigma < 0)):
        raise JfdiInputError(f"noise σ must be finite and >= 0 (got {noise!r})")
    params = dict(model.params)
    if plant_params:
        params.update({k: jnp.asarray(v, float) for k, v in plant_params.items()})
    return Scenario(params, make_faults(model, faults), sigma, scenario_keys(seed, index))


_simulate_jit = eqx.filter_jit(simulate)


@eqx.filter_jit
def _simulate_vmap(model, scenarios, config, detector):
    return jax.vmap(lambda s: simulate(model, s, config, detector, True), in_axes=-1, out_axes=-1)(
        scenarios
    )


def stack_scenarios(scenarios) -> Scenario:
    """Stack scenarios (same model and fault-slot count) along a new trailing batch axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs, axis=-1), *scenarios)


@dataclasses.dataclass
class SingleRun:
    """The result of :func:`run_single`: trajectories (numpy, time first), the thresholds
    used, the alarm time, the residual pattern and the isolated class."""

    model: AbstractPortHamiltonian
    table: IsolationTable
    faults: list
    trajectory: dict
    threshold: float
    iso_thresholds: np.ndarray
    alarm: float
    pattern: frozenset
    isolated: frozenset | None
    status: str

    @property
    def detected(self) -> bool:
        return not math.isnan(self.alarm)

    def isolated_label(self) -> str:
        if not self.detected:
            return ""
        return "unknown" if self.isolated is None else "|".join(sorted(self.isolated))

    def columns(self) -> dict[str, np.ndarray]:
        """CSV columns: t, states, R_d, r_<state>, then the nominal computed states x_H_<state>,
        the measured inputs u_<source> and outputs y_<source>."""
        tr = self.trajectory
        cols = {"t": tr["t"]}
        for i, s in enumerate(self.model.state_names):
            cols[s] = tr["x_meas"][:, i]
        cols["R_d"] = tr["R_d"]
        for i, s in enumerate(self.model.state_names):
            cols[f"r_{s}"] = tr["r"][:, i]
        for i, s in enumerate(self.model.state_names):
            cols[f"x_H_{s}"] = tr["x_H"][:, i]
        for i, s in enumerate(self.model.state_names):
            cols[f"x_true_{s}"] = tr["x"][:, i]
        for k, s in enumerate(self.model.input_names):
            cols[f"u_{s}"] = tr["u"][:, k]
            cols[f"y_{s}"] = tr["y_meas"][:, k]
        return cols

    def to_csv(self, path) -> None:
        """Write the trajectory as CSV, atomically (a temporary file renamed into place)."""
        from .._io import atomic_write_text

        cols = self.columns()
        names = list(cols)
        data = np.column_stack([np.asarray(cols[c], float) for c in names])
        lines = [",".join(names)]
        lines += [",".join(repr(float(v)) for v in row) for row in data]
        atomic_write_text(path, "\n".join(lines) + "\n")


def run_single(
    model: AbstractPortHamiltonian,
    faults=(),
    *,
    t_end: float,
    dt: float,
    noise=0.0,
    seed: int = 0,
    threshold: float | None = None,
    iso_thresholds=None,
    window: float | None = None,
    form: str = "measured",
    plant: str = "rk4",
    max_step: float | None = None,
    replicates: int = 16,
    bias_correction: bool = False,
) -> SingleRun:
    """Simulate one fault scenario, detect and isolate (the paper's Sec. III–IV).

    **Arguments:** ``faults``: :class:`FaultSpec` list; ``noise``: σ (scalar or per channel);
    ``threshold``: on |R_d| (J), default calibrated; ``iso_thresholds``: per state, default
    calibrated; ``window``: restart period of the isolation residuals (s, default T/10);
    ``form``: ``"measured"`` or ``"parallel"``; ``plant``: ``"rk4"`` or ``"diffrax"``;
    ``max_step``: plant step bound (default min(dt, 1 ms)).

    Calibration (defaults): ``replicates`` healthy runs with the same noise (one when
    noise-free); threshold = 1.5 × their largest max|R_d| + 10⁻⁶ × the supplied energy;
    isolation thresholds = 1.5 × their largest max|r_i| + 10⁻⁴ × max|x_i|.

    **Returns:** a :class:`SingleRun`.
    """
    config = SimConfig.make(
        t_end,
        dt,
        max_step=min(dt, 1e-3) if max_step is None else max_step,
        plant=plant,
        noise=bool(np.any(np.asarray(noise) > 0)),
    )
    faults = list(faults)
    check_faults(model, faults, t_end)
    if form not in ("measured", "parallel"):
        raise JfdiInputError(f"isolation form must be 'measured' or 'parallel' (got {form!r})")
    if window is None:
        window = t_end / 10
    if not (math.isfinite(window) and window >= 0):
        raise JfdiInputError(f"window must be >= 0 (got {window})")
    wsteps = int(round(window / dt))
    table = isolation_table(model)
    scenario = make_scenario(model, faults, noise=noise, seed=seed)
    detector = Detector(
        jnp.asarray(np.inf),
        jnp.zeros((0,)),
        window=wsteps,
        form=form,
        bias_correction=bias_correction,
    )
    # The scenario and its healthy calibration replicates run as one batch (one compile):
    # lane 0 is the scenario, lanes 1.. are healthy runs with the same noise, other seeds.
    calibrate = threshold is None or iso_thresholds is None
    lanes = [scenario]
    if calibrate:
        nrep = replicates if config.noise else 1
        for i in range(nrep):
            h = make_scenario(model, (), noise=noise, seed=seed + 1, index=i)
            lanes.append(
                eqx.tree_at(lambda s: s.faults, h, make_faults(model, (), scenario.faults.n))
            )
    batch = stack_scenarios(lanes)
    if config.plant == "diffrax":  # an adaptive solve per lane: vmap over the lanes
        summary, traj = _simulate_vmap(model, batch, config, detector)
    else:
        summary, traj = _simulate_jit(model, batch, config, detector, True)
    traj = {k: np.asarray(v)[..., 0] for k, v in traj.items()}
    status = STATUS[int(summary.status[0])]
    if calibrate:
        e_in = float(summary.energy_in[0])
        if threshold is None:
            threshold = 1.5 * float(jnp.max(summary.score[1:])) + 1e-6 * abs(e_in)
        if iso_thresholds is None:
            iso_thresholds = 1.5 * np.asarray(jnp.max(summary.r_max[:, 1:], axis=1)) + (
                1e-4 * np.asarray(summary.x_max[:, 0])
            )
    iso = np.broadcast_to(np.asarray(iso_thresholds, float), (model.n_states,))
    above = np.nonzero(np.abs(traj["R_d"]) > threshold)[0]
    alarm = float(traj["t"][above[0]]) if above.size else math.nan
    r_max = np.max(np.abs(traj["r"]), axis=0)
    pattern = frozenset(s for s, r, th in zip(model.state_names, r_max, iso, strict=True) if r > th)
    isolated = table.class_of(pattern) if not math.isnan(alarm) else None
    return SingleRun(
        model, table, faults, traj, float(threshold), iso, alarm, pattern, isolated, status
    )
