"""The single-scenario pipeline of the paper: build a scenario from readable fault specs,
calibrate thresholds on healthy replicates (the studies' rule), run it, isolate, and export."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _validate as V
from .._bondgraph.signatures import IsolationTable, isolation_table
from .._detect.calibration import (
    ISOLATION_MARGIN,
    ISOLATION_QUANTILE,
    TARGET_FALSE_ALARM,
    calibrate_healthy,
)
from .._detect.isolation import Isolator, hypothesis_label
from .._detect.rule import DetectRule
from .._errors import JfdiInputError
from .._exported import persistent
from .._host import device_array
from .._model.ph import AbstractPortHamiltonian
from .._registry import CHANNEL_TARGETS, FAMILIES, REGISTRY
from .._scenario.faults import FaultSpec, check_faults, make_faults
from .._scenario.scenario import make_scenario, stack_scenarios
from .config import FORMS, Detector, SimConfig
from .defaults import default_max_step, default_window
from .loop import simulate, states_measured, undetermined_states
from .status import STATUS

# Re-exported: the fault specs and scenario builders live in jfdi._scenario.
__all__ = [
    "FaultSpec",
    "SingleRun",
    "check_faults",
    "make_faults",
    "make_scenario",
    "run_single",
    "stack_scenarios",
]


# Traced once per model and settings across processes (jfdi._exported).
_simulate_jit = persistent(simulate)


@eqx.filter_jit
def _simulate_vmap(model, scenarios, config, detector):
    return jax.vmap(lambda s: simulate(model, s, config, detector, True), in_axes=-1, out_axes=-1)(
        scenarios
    )


def family_columns(model, trajectory: dict, families=FAMILIES) -> dict[str, np.ndarray]:
    """The residual columns of each family in ``trajectory`` (its registry ``trajectory``),
    :data:`FAMILIES` order: ``COLUMN<component>`` (``R_d``, ``r_<state>``, ``arr_<ARR>``)."""
    from .families import component_names

    cols = {}
    for f in families:
        d = REGISTRY[f]
        v = trajectory.get(d.trajectory)
        if v is None:
            continue
        v = np.asarray(v)
        if v.ndim == 1:
            cols[d.column + component_names(model, f)[0]] = v
            continue
        for i, c in enumerate(component_names(model, f)):
            cols[d.column + c] = v[:, i]
    return cols


@dataclasses.dataclass
class SingleRun:
    """The result of :func:`run_single`: trajectories (numpy, time first), the thresholds
    used, the alarm time, the residual pattern and the isolated class (``isolated``: a set
    of faults, the union of ``isolated_classes``, which has one class for a single fault
    and one per fault of a simultaneous-fault hypothesis; see :func:`single_isolator`)."""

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
    isolated_classes: tuple = ()

    @property
    def detected(self) -> bool:
        return not math.isnan(self.alarm)

    @property
    def sensed(self) -> bool:
        """Whether the model's measured channels are its detectors."""
        return bool(self.model.detector_names)

    @property
    def families(self) -> bool:
        """Whether R_d and the state residuals ran (the measurements determine the states)."""
        return states_measured(self.model)

    def unavailable(self) -> str:
        """Why R_d and the state residuals did not run (``""`` when they did)."""
        missing = undetermined_states(self.model)
        if not missing:
            return ""
        names = ", ".join(self.model.detector_names)
        states = f"state{'s' if len(missing) > 1 else ''} {', '.join(missing)}"
        return (
            f"the energy residual R_d and the state residuals are unavailable: the detectors "
            f"({names}) do not determine the {states}"
        )

    def isolated_label(self) -> str:
        if not self.detected:
            return ""
        return "unknown" if self.isolated is None else hypothesis_label(self.isolated_classes)

    def columns(self) -> dict[str, np.ndarray]:
        """CSV columns: t, states, R_d, r_<state>, then the nominal computed states x_H_<state>,
        the measured inputs u_<source> and outputs y_<source>. For a sensed model: t, each
        detector's (noisy) reading, u_<source>, then, when they ran, R_d and r_<state>, the
        ARR residuals arr_<ARR>, and the plant's states x_true_<state>."""
        tr = self.trajectory
        cols = {"t": tr["t"]}
        if self.sensed:
            for i, d in enumerate(self.model.detector_names):
                cols[d] = tr["readings"][:, i]
            for k, s in enumerate(self.model.input_names):
                cols[f"u_{s}"] = tr["u"][:, k]
            cols |= family_columns(self.model, tr)
            for i, s in enumerate(self.model.state_names):
                cols[f"x_true_{s}"] = tr["x"][:, i]
            return cols
        for i, s in enumerate(self.model.state_names):
            cols[s] = tr["x_meas"][:, i]
        cols |= family_columns(self.model, tr)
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


def _healthy_replicates(model, noise, seed: int, n: int, like) -> list:
    """``n`` healthy scenarios with the same noise σ and other seeds (seed + 1, index i), with
    the inactive fault slots of scenario ``like`` (the shapes of the scenario they run
    beside: its parametric, sensor and actuator slots), or ``like`` parametric slots."""
    out = []
    slots = like if isinstance(like, int) else like.faults.n
    for i in range(n):
        h = make_scenario(model, (), noise=noise, seed=seed + 1, index=i)
        h = eqx.tree_at(lambda s: s.faults, h, make_faults(model, (), slots))
        for part in () if isinstance(like, int) else CHANNEL_TARGETS:
            f = getattr(like, part)
            if f is not None:
                off = eqx.tree_at(lambda g: g.active, f, jnp.zeros_like(f.active))
                h = eqx.tree_at(
                    lambda s, p=part: getattr(s, p), h, off, is_leaf=lambda v: v is None
                )
        out.append(h)
    return out


def healthy_summary(
    model, noise, n: int, config: SimConfig, detector: Detector, seed: int = 0, end=None
):
    """The summary of ``n`` healthy scenarios with noise σ ``noise`` (seeds seed + 1, index i;
    one parametric fault slot), one batch without trajectories: what a calibration reads;
    ``end``: the last sample that counts (``simulate``'s)."""
    batch = stack_scenarios(_healthy_replicates(model, noise, seed, n, 1))
    summary, _ = _simulate_jit(model, batch, config, detector, end=end)
    return summary


def _run_batch(model, batch, config: SimConfig, detector: Detector):
    """Summary and trajectories of a batch of scenarios (lanes last)."""
    if config.plant == "diffrax":  # an adaptive solve per lane: vmap over the lanes
        return _simulate_vmap(model, batch, config, detector)
    return _simulate_jit(model, batch, config, detector, True)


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
    target_false_alarm: float = TARGET_FALSE_ALARM,
    isolation_quantile: float = ISOLATION_QUANTILE,
    isolation_margin: float = ISOLATION_MARGIN,
) -> SingleRun:
    """Simulate one fault scenario, detect and isolate (the paper's Sec. III–IV).

    **Arguments:**

    - ``faults``: :class:`FaultSpec` list.
    - ``noise``: σ (scalar or per channel); ``seed``: the scenario's noise seed.
    - ``threshold``: on |R_d| (J); ``iso_thresholds``: per state. Default: calibrated.
    - ``window``: restart period of the state residuals (s, default T/10).
    - ``form``: ``"measured"`` or ``"parallel"``; ``plant``: ``"rk4"`` or ``"diffrax"``;
      ``max_step``: plant step bound (default min(dt, 1 ms)).
    - ``replicates``: healthy calibration runs with the same noise, seed + 1 (one when
      noise-free); ``target_false_alarm``, ``isolation_quantile``, ``isolation_margin``: the
      calibration rule's settings (``jfdi._detect.calibration``, the rule studies use).

    The scenario and its healthy replicates run as one batch (one compile): once to calibrate
    the missing thresholds, then with them, so that the alarm is the kernel's. A sensed model
    whose detectors do not determine every state has no R_d nor state residuals: the scenario
    runs alone, for its readings (threshold, alarm and isolation NaN / none).

    **Returns:** a :class:`SingleRun`.
    """
    config = SimConfig.make(
        t_end,
        dt,
        max_step=default_max_step(dt) if max_step is None else max_step,
        plant=plant,
        noise=bool(np.any(np.asarray(noise) > 0)),
    )
    faults = list(faults)
    check_faults(model, faults, t_end)
    if form not in FORMS:
        raise JfdiInputError(f"isolation form must be one of {', '.join(FORMS)} (got {form!r})")
    if window is None:
        window = default_window(t_end)
    if not (math.isfinite(window) and window >= 0):
        raise JfdiInputError(f"window must be >= 0 (got {window})")
    try:
        V.window(window, dt, t_end)
    except V.Invalid as e:
        raise JfdiInputError(f"window: {e}") from None
    scenario = make_scenario(model, faults, noise=noise, seed=seed)
    if not states_measured(model):
        # No R_d nor state residuals to calibrate or to alarm on: the readings alone (the
        # ARRs restart every window, as they do wherever they run).
        detector = Detector(
            device_array(np.inf),
            device_array(np.zeros(0)),
            window=int(round(window / dt)),
            form=form,
        )
        summary, traj = _run_batch(model, stack_scenarios([scenario]), config, detector)
        nan = np.full(model.n_states, np.nan)
        return _single_run(model, faults, summary, traj, math.nan, nan)
    calibrate = threshold is None or iso_thresholds is None
    lanes = [scenario]
    if calibrate:
        nrep = replicates if config.noise else 1
        lanes += _healthy_replicates(model, noise, seed, nrep, scenario)
    batch = stack_scenarios(lanes)

    def run(thr):
        detector = Detector(
            device_array(thr, float),
            device_array(np.zeros(0)),
            window=int(round(window / dt)),
            form=form,
            bias_correction=bias_correction,
        )
        return _run_batch(model, batch, config, detector)

    if calibrate:
        healthy, _ = run(np.inf)
        ok = np.asarray(healthy.status) == 0
        ok[0] = False  # lane 0 is the scenario itself
        if not ok.any():
            raise JfdiInputError("every healthy calibration run failed; check dt")
        cal = calibrate_healthy(
            healthy,
            ok,
            target_false_alarm=target_false_alarm,
            isolation_quantile=isolation_quantile,
            isolation_margin=isolation_margin,
        )
        threshold = cal.detection if threshold is None else threshold
        iso_thresholds = cal.isolation if iso_thresholds is None else iso_thresholds
    summary, traj = run(threshold)
    return _single_run(model, faults, summary, traj, float(threshold), iso_thresholds)


def single_isolator(model, faults, table=None) -> Isolator:
    """The isolation decision of a single run with ``faults``: over the parameters, or over
    every fault kind where a sensor or actuator fault is among them; over hypotheses of up
    to as many simultaneous faults as ``faults`` has distinct targets (the union rule of
    :class:`~jfdi._detect.isolation.Isolator`, as a study with that largest fault count)."""
    table = isolation_table(model) if table is None else table
    if all(f.parametric for f in faults):
        isolator = Isolator.of(table, model.parameter_names)
    else:  # a sensor or actuator fault: the classes over every fault kind
        isolator = Isolator.with_channels(table, model)
    return isolator.up_to(len({(f.parametric, f.param) for f in faults}))


def _single_run(model, faults, summary, traj, threshold: float, iso_thresholds) -> SingleRun:
    """Lane 0 of a batch's summary and trajectories as a :class:`SingleRun`."""
    traj = {k: np.asarray(v)[..., 0] for k, v in traj.items()}
    summary = jax.tree.map(np.asarray, summary)  # read on the host: no program per indexing
    table = isolation_table(model)
    isolator = single_isolator(model, faults, table)
    iso = np.broadcast_to(np.asarray(iso_thresholds, float), (model.n_states,))
    rule = DetectRule()  # the paper's: R_d's alarm, the state residuals' pattern
    alarm = float(rule.score_alarm(summary)[1][0])
    values, thresholds = rule.features(summary, iso)
    values = values[:, :1]
    hits = isolator.patterns(values, thresholds)[0]
    pattern = frozenset(s for s, hit in zip(model.state_names, hits, strict=True) if hit)
    cls = int(isolator.classify(values, thresholds)[0])
    detected = not math.isnan(alarm)
    isolated = isolator.class_set(cls) if detected else None
    classes = isolator.class_sets(cls) if detected else ()
    status = STATUS[int(summary.status[0])]
    return SingleRun(
        model, table, faults, traj, threshold, iso, alarm, pattern, isolated, status, classes
    )
