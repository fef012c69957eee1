"""The fault vocabulary: what a fault acts on (its *target*), how it enters over time (its
*profile*: abrupt or drift), the readable fault specs of single runs, and the fault arrays the
time loop reads.

Two ways to give a fault's size, converted in one place (:func:`absolute_value`): single runs
give the faulty parameter's new value; studies give a magnitude relative to the plant's value,
value = plant value · (1 + magnitude).
"""

from __future__ import annotations

import dataclasses
import enum
import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, UInt32

from .. import _validate as V
from .._errors import JfdiInputError
from .._host import device_array
from .._registry import CHANNEL_TARGETS, TARGET_LABELS, TARGET_REGISTRY, target_names


class Profile(enum.IntEnum):
    """How a fault enters: a step to its value at t0, or a linear ramp from t0 to t1."""

    ABRUPT = 0
    DRIFT = 1

    @property
    def label(self) -> str:
        return self.name.lower()


# The profile codes as plain ints (what the fault arrays hold).
ABRUPT = int(Profile.ABRUPT)
DRIFT = int(Profile.DRIFT)
KINDS = {p.label: int(p) for p in Profile}
PROFILE_LABELS = tuple(p.label for p in Profile)  # indexed by code


# What a fault acts on (:data:`~jfdi._registry.TARGET_REGISTRY`): a parameter, a sensor (a
# detector, or a measured channel of a model without detectors) or an actuator (a source).
TargetKind = enum.Enum("TargetKind", {n.upper(): n for n in TARGET_LABELS})


class Mode(enum.IntEnum):
    """How a fault changes its target: a parameter's value, or a sensor's / actuator's
    signal (bias and offset add, gain multiplies by 1 + m, stuck freezes the signal at its
    value at the onset, noise multiplies the sensor's σ by 1 + m)."""

    PARAMETER = 0
    BIAS = 1
    GAIN = 2
    STUCK = 3
    NOISE = 4
    OFFSET = 5

    @property
    def label(self) -> str:
        return self.name.lower()


MODES = {m.label: int(m) for m in Mode}
MODE_LABELS = tuple(m.label for m in Mode)  # indexed by code


@dataclasses.dataclass(frozen=True)
class Target:
    """A fault's target: its kind and the name of the parameter (sensor, actuator) hit."""

    kind: TargetKind
    name: str

    @classmethod
    def parameter(cls, name: str) -> Target:
        return cls(TargetKind.PARAMETER, name)

    @classmethod
    def resolve(cls, model, name: str, mode: str = "parameter") -> Target:
        """The target a spec names: a parameter for the parametric form, else the first
        channel target with that name (a sensor, :func:`~jfdi._model.ph.sensor_names`, then
        a source)."""
        if mode == "parameter":
            return cls.parameter(name)
        kind = next((t for t in CHANNEL_TARGETS if name in target_names(t, model)), "actuator")
        return cls(TargetKind(kind), name)

    def index(self, model) -> int:
        """The target's index among the model's parameters (for a parameter target)."""
        return model.parameter_names.index(self.name)


def absolute_value(plant_value, magnitude):
    """The faulty value of a parameter whose plant value is ``plant_value``, for a fault of
    relative ``magnitude`` (studies): plant value · (1 + magnitude)."""
    return plant_value * (1 + magnitude)


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    """A fault. Parametric (``mode == "parameter"``): ``param`` goes to ``value`` at ``t0``
    (abrupt, ``t1 is None``) or ramps linearly from its nominal value at ``t0`` to ``value``
    at ``t1`` (drift). Sensor / actuator (``param`` names the sensor or source, ``mode`` one
    of its target's ``modes``, :data:`~jfdi._registry.TARGET_REGISTRY`): the mode's change
    of size ``value`` (absolute for bias and offset, relative for gain and noise; none for
    stuck) switches on at ``t0`` or ramps in from zero between ``t0`` and ``t1``."""

    param: str
    value: float
    t0: float
    t1: float | None = None
    mode: str = "parameter"

    @property
    def target(self) -> Target:
        return Target.parameter(self.param)

    @property
    def parametric(self) -> bool:
        return self.mode == "parameter"

    @property
    def profile(self) -> Profile:
        return Profile.ABRUPT if self.t1 is None else Profile.DRIFT

    @property
    def kind(self) -> str:
        """The profile's name: ``"abrupt"`` or ``"drift"``."""
        return self.profile.label

    def __str__(self) -> str:
        end = f":{self.t1}" if self.t1 is not None else ""
        if self.mode == "parameter":
            return f"{self.param}={self.value}@{self.t0}{end}"
        if self.mode == "stuck":
            return f"{self.param}:stuck@{self.t0}"
        return f"{self.param}:{self.mode}={self.value}@{self.t0}{end}"

    @classmethod
    def parse(cls, spec: str) -> FaultSpec:
        """``PARAM=VALUE@T0`` (abrupt) or ``PARAM=VALUE@T0:T1`` (drift); for a sensor or
        actuator ``NAME:MODE=VALUE@T0[:T1]`` or ``NAME:stuck@T0``, by the validation layer's
        rule (:func:`jfdi._validate.any_fault_spec`: names by the names rule, the numbers
        finite and bounded), the rule of ``--fault`` and of study examples."""
        try:
            param, mode, value, t0, t1 = V.any_fault_spec(spec)
        except V.Invalid as e:
            raise JfdiInputError(f"fault {spec!r}: {e}") from None
        return cls(param, value, t0, t1, mode)


def check_faults(model, faults, t_end: float, where: str = "fault") -> None:
    """Validate fault specs against a model and horizon (raises JfdiInputError): a known
    parameter; finite, bounded numbers; a faulty value that keeps the sign of the nominal
    value and is not zero or tiny (an I, C or R stays positive, a TF/GY modulus never goes
    through zero: the model-file rule for the same values); the onset in [0, t_end]; a drift
    ending after it starts."""
    for f in faults:
        label = f"{where} {f}"
        if not f.parametric:
            _check_channel_fault(model, f, t_end, label)
            continue
        if f.param not in model.params:
            raise JfdiInputError(
                f"{label}: unknown parameter {f.param!r} (model "
                f"{model.name!r} has {', '.join(model.parameter_names)})"
            )
        _check_numbers(f, label)
        nominal = float(model.params[f.param])
        if f.value <= 0 and _positive(model, f.param):
            raise JfdiInputError(f"{label}: {f.param} must stay positive (got {f.value})")
        if f.value == 0 or (f.value > 0) != (nominal > 0):
            raise JfdiInputError(
                f"{label}: {f.param} must keep the sign of its nominal value {nominal:g} and "
                f"not be zero (got {f.value})"
            )
        if abs(f.value) < V.MIN_ABS:
            raise JfdiInputError(
                f"{label}: {f.param} must be at least {V.MIN_ABS:g} in magnitude (got {f.value})"
            )
        _check_times(f, t_end, label)


def _check_channel_fault(model, f: FaultSpec, t_end: float, label: str) -> None:
    """A sensor or actuator fault: a known sensor or source, a mode that fits it, finite
    numbers, a gain or noise factor 1 + m not negative, the onset in [0, t_end]."""
    pools = {t: target_names(t, model) for t in CHANNEL_TARGETS}
    kind = next((t for t, names in pools.items() if f.param in names), None)
    if kind is None:
        have = "; ".join(
            f"{TARGET_REGISTRY[t].key} {', '.join(names) or 'none'}" for t, names in pools.items()
        )
        raise JfdiInputError(
            f"{label}: unknown sensor or actuator {f.param!r} (model {model.name!r} has {have})"
        )
    modes = TARGET_REGISTRY[kind].modes
    if f.mode not in modes:
        raise JfdiInputError(
            f"{label}: mode {f.mode!r} does not fit {kind} {f.param!r} ({kind}s take "
            f"{', '.join(modes)})"
        )
    if f.mode == "stuck" and f.t1 is not None:
        raise JfdiInputError(f"{label}: stuck has no drift form")
    _check_numbers(f, label)
    if f.mode in ("gain", "noise") and f.value < -1:
        raise JfdiInputError(f"{label}: a {f.mode} change must be >= -1 (got {f.value})")
    _check_times(f, t_end, label)


def _check_numbers(f: FaultSpec, label: str) -> None:
    """A fault spec's numbers (value, t0, t1 where given): finite and at most
    :data:`~jfdi._validate.MAX_ABS` in magnitude."""
    for name, v in (("value", f.value), ("t0", f.t0), ("t1", f.t1)):
        if v is None:
            continue
        if V._is_bool(v) or not isinstance(v, int | float) or not math.isfinite(v):
            raise JfdiInputError(f"{label}: {name} must be finite (got {v!r})")
        if abs(v) > V.MAX_ABS:
            raise JfdiInputError(
                f"{label}: {name} must be at most {V.MAX_ABS:g} in magnitude (got {v!r})"
            )


def _check_times(f: FaultSpec, t_end: float, label: str) -> None:
    """The onset in [0, t_end]; a drift's end after its onset."""
    if not 0 <= f.t0 <= t_end:
        raise JfdiInputError(f"{label}: onset {f.t0} outside [0, {t_end}]")
    if f.t1 is not None and not f.t1 > f.t0:
        raise JfdiInputError(f"{label}: drift end t1 = {f.t1} must be after t0 = {f.t0}")


def _positive(model, name) -> bool:
    """Whether parameter ``name`` must stay positive (storage and resistor values)."""
    graph = getattr(model, "graph", None)
    if graph is None:
        return True
    return graph.elements[name].type in ("I", "C", "R")


def make_faults(model, faults, n_slots: int | None = None) -> Faults:
    """Fault specs → fault arrays (padded with inactive slots to ``n_slots``)."""
    faults = [f for f in faults if f.parametric]
    n = max(1, len(faults)) if n_slots is None else n_slots
    pad = n - len(faults)
    idx = [f.target.index(model) for f in faults] + [0] * pad
    kind = [int(f.profile) for f in faults] + [ABRUPT] * pad
    value = [f.value for f in faults] + [0.0] * pad
    t0 = [f.t0 for f in faults] + [0.0] * pad
    t1 = [f.t0 if f.t1 is None else f.t1 for f in faults] + [0.0] * pad
    active = [True] * len(faults) + [False] * pad
    return Faults(
        device_array(idx),
        device_array(kind),
        device_array(value, float),
        device_array(t0, float),
        device_array(t1, float),
        device_array(active),
    )


class Faults(eqx.Module):
    """Parametric faults, one per entry of the ``fault`` axis (any trailing batch axes).

    ``param`` indexes the model's parameters (the target); ``kind`` is the :class:`Profile`
    code, ``ABRUPT`` (step to ``value`` at ``t0``) or ``DRIFT`` (linear ramp from the plant's
    value at ``t0`` to ``value`` at ``t1``, held after); ``value`` is absolute; ``active``
    switches an entry off (healthy scenarios keep the same shapes).
    """

    param: Int[Array, " fault *batch"]
    kind: Int[Array, " fault *batch"]
    value: Float[Array, " fault *batch"]
    t0: Float[Array, " fault *batch"]
    t1: Float[Array, " fault *batch"]
    active: Bool[Array, " fault *batch"]

    @classmethod
    def none(cls, n: int = 1) -> Faults:
        """``n`` inactive fault slots (a healthy scenario)."""
        z = jnp.zeros((n,))
        return cls(jnp.zeros((n,), int), jnp.zeros((n,), int), z, z, z, jnp.zeros((n,), bool))

    @classmethod
    def relative(cls, plant_values, param, kind, magnitude, onset, t1) -> Faults:
        """One fault slot per lane from a study's scenario arrays (lanes last): ``param``
        (-1: healthy), ``kind`` (-1: healthy), relative ``magnitude``, ``onset`` and ``t1``
        (NaN when healthy); ``plant_values`` (parameter, lanes) are the plant's values the
        magnitudes are relative to (see :func:`absolute_value`)."""
        idx = jnp.maximum(param, 0)
        base = jnp.take_along_axis(plant_values, idx[None], axis=0)[0]
        return cls(
            param=idx[None],
            kind=jnp.maximum(kind, 0)[None],
            value=absolute_value(base, magnitude)[None],
            t0=jnp.nan_to_num(onset)[None],
            t1=jnp.nan_to_num(t1)[None],
            active=(param >= 0)[None],
        )

    @property
    def n(self) -> int:
        return self.param.shape[0]

    def params_at(self, nominal: dict, names: tuple[str, ...], t, t_side=None) -> dict:
        """Plant parameters at time ``t``. Abrupt faults switch on at ``t_side >= t0``
        (``t_side`` defaults to ``t``): integrating a step that ends exactly on an onset
        passes the substep's midpoint, so the step sees the value on its own side."""
        return self.profile(nominal, names).at(t, t_side)

    def profile(self, nominal: dict, names: tuple[str, ...]) -> FaultProfile:
        """The faults as per-lane coefficients, computed once outside the time loop, so that
        each parameter at a time costs one multiply-add per fault slot."""
        dtype = self.value.dtype
        onset, inv, w_abrupt, w_drift, delta = [], [], [], [], []
        for j in range(self.n):
            t0, t1 = self.t0[j], self.t1[j]
            on = self.active[j]
            onset.append(t0)
            inv.append(1 / jnp.where(t1 > t0, t1 - t0, 1.0))
            w_abrupt.append((on & (self.kind[j] == ABRUPT)).astype(dtype))
            w_drift.append((on & (self.kind[j] != ABRUPT)).astype(dtype))
            delta.append(
                {
                    name: jnp.where(on & (self.param[j] == i), self.value[j] - nominal[name], 0.0)
                    for i, name in enumerate(names)
                }
            )
        base = {name: nominal[name] for name in names}
        return FaultProfile(base, onset, inv, w_abrupt, w_drift, delta)


class FaultProfile(eqx.Module):
    """Parameters as functions of time: θ(t) = θ_plant + Σ_j s_j(t)·Δ_j, with s_j the fault
    slot's switch (abrupt: a step at t0; drift: a ramp from t0 to t1), Δ_j its change."""

    base: dict
    onset: list
    inv_duration: list
    w_abrupt: list
    w_drift: list
    delta: list

    def at(self, t, t_side=None) -> dict:
        ts = t if t_side is None else t_side
        dtype = next(iter(self.base.values())).dtype if self.base else jnp.float64
        # Blends of 0/1 weights, not selects: the batch loop body stays arithmetic.
        steps = []
        for j in range(len(self.onset)):
            t0 = self.onset[j]
            ramp = jnp.clip((t - t0) * self.inv_duration[j], 0.0, 1.0)
            steps.append(self.w_abrupt[j] * (ts >= t0).astype(dtype) + self.w_drift[j] * ramp)
        out = {}
        for name, base in self.base.items():
            v = base
            for j, sj in enumerate(steps):
                v = v + sj * self.delta[j][name]
            out[name] = v
        return out


def make_channel_faults(model, faults, n_slots: int | None = None):
    """The sensor and actuator faults among ``faults`` as ``(sensor, actuator)``
    :class:`ChannelFaults` (``None`` for a kind with none, unless ``n_slots`` asks for that
    many inactive slots of each: the shapes a healthy replicate shares with its scenario)."""
    out = []
    for target in CHANNEL_TARGETS:
        names = target_names(target, model)
        fs = [f for f in faults if not f.parametric and f.param in names]
        n = len(fs) if n_slots is None else max(n_slots, len(fs))
        out.append(None if n == 0 else ChannelFaults.of(fs, names, n))
    return tuple(out)


class ChannelFaults(eqx.Module):
    """Sensor or actuator faults, one per entry of the ``fault`` axis (trailing batch axes):
    ``index`` the channel (a sensor in :func:`~jfdi._model.ph.sensor_names` order, or a
    source), ``mode`` the :class:`Mode` code, ``kind`` the :class:`Profile` code, ``value``
    the mode's size (bias and offset absolute; gain and noise relative; stuck none),
    ``t0``/``t1`` the onset and drift end, ``active`` switching an entry off."""

    index: Int[Array, " fault *batch"]
    mode: Int[Array, " fault *batch"]
    kind: Int[Array, " fault *batch"]
    value: Float[Array, " fault *batch"]
    t0: Float[Array, " fault *batch"]
    t1: Float[Array, " fault *batch"]
    active: Bool[Array, " fault *batch"]

    @classmethod
    def of(cls, faults, names: tuple[str, ...], n: int) -> ChannelFaults:
        pad = n - len(faults)
        return cls(
            device_array([names.index(f.param) for f in faults] + [0] * pad),
            device_array([MODES[f.mode] for f in faults] + [0] * pad),
            device_array([int(f.profile) for f in faults] + [ABRUPT] * pad),
            device_array([f.value for f in faults] + [0.0] * pad, float),
            device_array([f.t0 for f in faults] + [0.0] * pad, float),
            device_array([f.t0 if f.t1 is None else f.t1 for f in faults] + [0.0] * pad, float),
            device_array([True] * len(faults) + [False] * pad),
        )

    @classmethod
    def lanes(cls, index, mode, kind, value, onset, t1, active) -> ChannelFaults:
        """One slot per lane from a study's arrays (lanes last; inactive lanes any index)."""
        return cls(
            jnp.maximum(index, 0)[None],
            jnp.maximum(mode, 0)[None],
            jnp.maximum(kind, 0)[None],
            jnp.where(active, value, 0.0)[None],
            jnp.nan_to_num(onset)[None],
            jnp.nan_to_num(t1)[None],
            active[None],
        )

    @property
    def n(self) -> int:
        return self.index.shape[0]

    def astype(self, dtype) -> ChannelFaults:
        return eqx.tree_at(
            lambda f: (f.value, f.t0, f.t1),
            self,
            (self.value.astype(dtype), self.t0.astype(dtype), self.t1.astype(dtype)),
        )

    def switch(self, j: int, t, t_side=None):
        """Slot ``j``'s switch s(t) as a number: abrupt, a step at t0 (taken at ``t_side``);
        drift, the ramp (t − t0)/(t1 − t0) clipped to [0, 1]; 0 when inactive."""
        ts = t if t_side is None else t_side
        t0, t1 = self.t0[j], self.t1[j]
        dtype = self.value.dtype
        step = (ts >= t0).astype(dtype)
        ramp = jnp.clip((t - t0) / jnp.where(t1 > t0, t1 - t0, 1.0), 0.0, 1.0)
        s = jnp.where(self.kind[j] == ABRUPT, step, ramp)
        return jnp.where(self.active[j], s, 0.0)

    def hits(self, j: int, channel: int, mode: int):
        """Whether slot ``j`` is an active ``mode`` fault of ``channel`` (lanes)."""
        return self.active[j] & (self.index[j] == channel) & (self.mode[j] == mode)


class Scenario(eqx.Module):
    """One scenario (or a batch, with trailing batch axes on every leaf).

    ``plant_params``: the plant's own parameter values before any fault (the model's values,
    or drawn around them for model uncertainty; the detector always uses the model's);
    ``faults``; ``sigma``: noise σ per measured channel (states, then port outputs);
    ``key``: the scenario's noise key (see ``scenario_keys``); ``process``: the process-noise
    level σ (per √s, in state units; read where ``SimConfig.process`` is on; ``None``: 0).
    """

    plant_params: dict[str, Float[Array, " *batch"]]
    faults: Faults
    sigma: Float[Array, " channel *batch"]
    key: UInt32[Array, " 2 *batch"]
    process: Float[Array, " *batch"] | None = None
    sensor: ChannelFaults | None = None  # sensor faults (None: none, today's kernel)
    actuator: ChannelFaults | None = None  # actuator faults (None: none)
