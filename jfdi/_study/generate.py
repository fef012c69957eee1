"""A study's scenarios as host arrays, drawn deterministically from its seed."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._registry import CHANNEL_TARGETS, TARGET_REGISTRY, target_names
from .._scenario.faults import ABRUPT, KINDS, MODES
from .spec import Study

# A fault's columns in a scenario table (the first fault's are the table's own fields; the
# second and further faults' are the rows of ``ScenarioTable.extra``).
FAULT_FIELDS = ("param", "kind", "magnitude", "onset", "t1", "target", "mode", "channel", "value")
EXTRA_DTYPE = np.dtype(
    [
        (f, np.int64 if f in ("param", "kind", "target", "mode", "channel") else np.float64)
        for f in FAULT_FIELDS
    ]
)


@dataclasses.dataclass
class ScenarioTable:
    """All scenarios of a study as host arrays (length N): the fault's target (a parameter
    index, -1 healthy), profile (``ABRUPT``/``DRIFT`` code, -1 healthy), magnitude relative to
    the plant's value (see ``absolute_value``), onset, drift end, noise σ, and the plant's
    parameter multipliers (parameter, N)."""

    param: np.ndarray
    kind: np.ndarray
    magnitude: np.ndarray
    onset: np.ndarray
    t1: np.ndarray
    noise: np.ndarray
    plant_scale: np.ndarray
    # The target (its registry code: parameter, sensor, actuator; -1 healthy), the mode
    # (MODE_LABELS code; -1 healthy), the sensor or source index (-1: none) and the absolute
    # size of a sensor or actuator fault (bias and offset: magnitude × the channel's healthy
    # RMS; gain and noise: the magnitude; 0 otherwise). Parametric-only studies: parameter
    # targets (see :func:`_parametric_targets`).
    target: np.ndarray | None = None
    mode: np.ndarray | None = None
    channel: np.ndarray | None = None
    value: np.ndarray | None = None
    process: np.ndarray | None = None  # process-noise σ (per √s; default 0)
    # The second and further simultaneous faults ([faults] count): (slot, N) records of
    # EXTRA_DTYPE, the first fault's columns for fault 2, 3, …; a slot without a fault has
    # param, kind, target, mode and channel -1, onset and t1 NaN. A scenario's faults are
    # numbered by onset (fault 1, the table's own fields, starts first). Default: no slot.
    extra: np.ndarray | None = None

    def __post_init__(self):
        if self.target is None:
            self.target, self.mode, self.channel, self.value = _parametric_targets(self.param)
        if self.process is None:
            self.process = np.zeros(self.param.shape)
        if self.extra is None:
            self.extra = np.zeros((0, self.param.size), EXTRA_DTYPE)

    def __len__(self) -> int:
        return self.param.size

    @property
    def healthy(self) -> np.ndarray:
        return self.target < 0

    @property
    def count(self) -> np.ndarray:
        """Each scenario's number of simultaneous faults (0: healthy)."""
        more = (self.extra["target"] >= 0).sum(axis=0)
        return np.where(self.healthy, 0, 1 + more)

    def fault(self, j: int) -> dict:
        """Fault ``j``'s columns (0: the first, the table's own fields) as {field: (N,)}."""
        if j == 0:
            return {f: getattr(self, f) for f in FAULT_FIELDS}
        return {f: self.extra[j - 1][f] for f in FAULT_FIELDS}


def generate_scenarios(
    study: Study, model, n: int | None = None, *, seed: int | None = None
) -> ScenarioTable:
    """Draw the study's scenarios (deterministic in ``study.seed``, or in ``seed`` where
    given: the calibration's own draws use ``study.seed + 1``, which need not be a valid study
    seed; scenario i is the same whatever chunking runs it)."""
    names = model.parameter_names
    n = study.scenarios if n is None else n
    rng = np.random.default_rng([study.seed if seed is None else seed, 0x57D])
    healthy = rng.random(n) < study.healthy_fraction
    pidx, kinds, mag, t0, t1 = _draw_fault(rng, study, names, n)
    noise = np.asarray(study.noise)[rng.integers(0, len(study.noise), n)]
    if study.uncertainty_distribution == "uniform":
        eps = rng.uniform(-study.uncertainty, study.uncertainty, (len(names), n))
    else:
        # Truncated at ±4 sd, so that validation can bound the plant's parameters.
        eps = np.clip(
            rng.normal(0.0, study.uncertainty, (len(names), n)),
            -4 * study.uncertainty,
            4 * study.uncertainty,
        )
    scale = 1.0 + eps
    table = ScenarioTable(*_masked(pidx, kinds, mag, t0, t1, healthy), noise, scale)
    if study.channel_targets and not healthy.all():
        table = _with_channel_targets(table, study, model, healthy, seed)
    if any(p > 0 for p in study.process):
        # An own stream of the seed: the other draws stay as they are.
        prng = np.random.default_rng([study.seed if seed is None else seed, 0x9C0])
        table.process = np.asarray(study.process)[prng.integers(0, len(study.process), n)]
    if study.max_count > 1:
        table = _with_more_faults(table, study, model, study.seed if seed is None else seed)
    return table


def _draw_fault(rng, study: Study, names, n: int):
    """One fault per scenario, drawn from ``rng``: its parameter index, profile code,
    relative magnitude, onset and drift end (before the healthy lanes are masked)."""
    allowed = list(study.parameters) if study.parameters else list(names)
    T = study.t_end
    onset = study.onset or (0.2 * T, 0.6 * T)
    dur = study.drift_duration or (0.05 * T, 0.3 * T)
    pidx = np.array([names.index(p) for p in allowed])[rng.integers(0, len(allowed), n)]
    kinds = np.array([KINDS[k] for k in study.kinds])[rng.integers(0, len(study.kinds), n)]
    if isinstance(study.magnitude, tuple):
        mag = np.asarray(study.magnitude)[rng.integers(0, len(study.magnitude), n)]
    else:
        mag = rng.uniform(study.magnitude["low"], study.magnitude["high"], n)
        if study.magnitude["symmetric"]:
            mag = mag * rng.choice([-1.0, 1.0], n)
    t0 = rng.uniform(onset[0], onset[1], n)
    t1 = t0 + rng.uniform(dur[0], dur[1], n)  # may end after T: the ramp is then cut off
    return pidx, kinds, mag, t0, t1


def _masked(pidx, kinds, mag, t0, t1, healthy):
    """A fault's draws with the lanes in ``healthy`` set to no fault (parameter and profile
    -1, magnitude 0, onset NaN; an abrupt fault's drift end is its onset)."""
    pidx = np.where(healthy, -1, pidx)
    kinds = np.where(healthy, -1, kinds)
    mag = np.where(healthy, 0.0, mag)
    t0 = np.where(healthy, np.nan, t0)
    t1 = np.where(healthy | (kinds == ABRUPT), t0, t1)
    return pidx, kinds, mag, t0, t1


def _parametric_targets(param: np.ndarray):
    """Target, mode, channel and value columns of a table with parameter faults only."""
    healthy = param < 0
    code = np.where(healthy, -1, TARGET_REGISTRY["parameter"].code)
    mode = np.where(healthy, -1, MODES["parameter"])
    return code, mode, np.full(param.shape, -1), np.zeros(param.shape)


def _with_channel_targets(table: ScenarioTable, study: Study, model, healthy, seed, stream=()):
    """Draw each faulty scenario's target uniformly among the study's targets, then its name,
    then its mode (an own stream of the seed, ``stream`` appended to its key: the parametric
    draws stay as they are); a sensor or actuator scenario has no parametric fault (``param``
    -1), a stuck one is abrupt."""
    rng = np.random.default_rng([study.seed if seed is None else seed, 0x5E7, *stream])
    n = len(table)
    by_key = {t.key: t for t in TARGET_REGISTRY.values()}
    targets = [by_key[t].code for t in study.targets]
    target = np.asarray(targets)[rng.integers(0, len(targets), n)]
    pools = {}
    for name in CHANNEL_TARGETS:
        t, names = TARGET_REGISTRY[name], target_names(name, model)
        drawn = getattr(study, t.key) or names
        pools[t.code] = ([names.index(s) for s in drawn], getattr(study, t.modes_key))
    channel = np.full(n, -1)
    mode = np.zeros(n, dtype=np.int64)
    pick_name, pick_mode = rng.random(n), rng.random(n)
    for code, (names, modes) in pools.items():
        m = target == code
        channel[m] = np.asarray(names)[(pick_name[m] * len(names)).astype(int)]
        mode[m] = np.asarray([MODES[x] for x in modes])[(pick_mode[m] * len(modes)).astype(int)]
    target = np.where(healthy, -1, target)
    mode = np.where(healthy, -1, mode)
    on_channel = np.isin(target, list(pools))
    channel = np.where(on_channel, channel, -1)
    param = np.where(target == TARGET_REGISTRY["parameter"].code, table.param, -1)
    kind = np.where(mode == MODES["stuck"], ABRUPT, table.kind)
    t1 = np.where(kind == ABRUPT, table.onset, table.t1)
    rms = channel_rms(study, model)
    scale = np.ones(n)
    for name in CHANNEL_TARGETS:
        t = TARGET_REGISTRY[name]
        m = (target == t.code) & np.isin(mode, [MODES["bias"], MODES["offset"]])
        scale[m] = rms[t.key][channel[m]]
    value = np.where(on_channel, table.magnitude * scale, 0.0)
    value = np.where(mode == MODES["stuck"], 0.0, value)
    return dataclasses.replace(
        table,
        param=param,
        kind=kind,
        t1=t1,
        target=target,
        mode=mode,
        channel=channel,
        value=value,
    )


def _with_more_faults(table: ScenarioTable, study: Study, model, seed: int) -> ScenarioTable:
    """Each faulty scenario's number of faults drawn from ``study.count``, its second and
    further faults each drawn as the first is (parameter or channel target, profile,
    magnitude, onset, drift end, mode), in own streams of the seed (the first fault's draws
    stay as they are), redrawn where a target repeats an earlier fault's; then the faults
    numbered by onset (fault 1, the table's own fields, starts first)."""
    n = len(table)
    counts = np.asarray([c for c, _ in study.count])
    probs = np.asarray([p for _, p in study.count])
    pick = np.random.default_rng([seed, 0xC07]).choice(len(counts), n, p=probs / probs.sum())
    count = np.where(table.healthy, 0, counts[pick])
    faults = [table.fault(0)]
    for j in range(1, study.max_count):
        active = count > j
        f = _extra_fault(table, study, model, seed, j, 0, active)
        for attempt in range(1, 10_000):
            clash = active & np.any([_same_target(f, g) for g in faults], axis=0)
            if not clash.any():
                break
            again = _extra_fault(table, study, model, seed, j, attempt, active)
            f = {k: np.where(clash, again[k], v) for k, v in f.items()}
        faults.append(f)
    onset = np.stack([np.where(np.isnan(f["onset"]), np.inf, f["onset"]) for f in faults])
    order = np.argsort(onset, axis=0, kind="stable")
    cols = {k: np.take_along_axis(np.stack([f[k] for f in faults]), order, 0) for k in faults[0]}
    extra = np.zeros((len(faults) - 1, n), EXTRA_DTYPE)
    for k, v in cols.items():
        extra[k] = v[1:]
    first = {k: v[0] for k, v in cols.items()}
    return dataclasses.replace(table, **first, extra=extra)


def _same_target(a: dict, b: dict) -> np.ndarray:
    """Whether faults ``a`` and ``b`` hit the same target (lanes)."""
    same_kind = (a["target"] == b["target"]) & (a["target"] >= 0)
    return same_kind & np.where(
        a["target"] == 0, a["param"] == b["param"], a["channel"] == b["channel"]
    )


def _extra_fault(table, study: Study, model, seed: int, j: int, attempt: int, active) -> dict:
    """Fault ``j + 1`` of every scenario (inactive where not ``active``), drawn as the first
    is, from the streams (seed, 0x57D, j, attempt) and, for channel targets, (seed, 0x5E7, j,
    attempt)."""
    n = len(table)
    rng = np.random.default_rng([seed, 0x57D, j, attempt])
    drawn = _masked(*_draw_fault(rng, study, model.parameter_names, n), ~active)
    t = ScenarioTable(*drawn, np.zeros(n), np.ones((0, n)))
    if study.channel_targets and active.any():
        t = _with_channel_targets(t, study, model, ~active, seed, (j, attempt))
    return t.fault(0)


_RMS: dict = {}


def channel_rms(study: Study, model) -> dict:
    """Each sensor's and source's RMS value over one nominal, noise-free, healthy run of the
    study's horizon (cached): what bias and offset magnitudes are relative to."""
    from .._simulate.single import run_single

    key = (model.name, repr(model.params), repr(model.sources), study.t_end, study.dt)
    if key not in _RMS:
        run = run_single(
            model, (), t_end=study.t_end, dt=study.dt, threshold=np.inf, iso_thresholds=np.inf
        )
        tr = run.trajectory
        if model.detector_names:
            sensed = tr["readings"]
        else:
            sensed = np.concatenate([tr["x_meas"], tr["y_meas"]], axis=1)
        _RMS[key] = {
            "sensors": np.sqrt(np.mean(np.square(sensed), axis=0)),
            "actuators": np.sqrt(np.mean(np.square(tr["u"]), axis=0)),
        }
    return _RMS[key]
