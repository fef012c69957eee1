"""Study specifications (TOML or Python): the fields, where each lives in a study file, and
their validation (through :mod:`jfdi._validate`, in ``Study.__post_init__``, so that a study
from a file and one built in Python pass the same checks)."""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .. import _validate as V
from .._detect.families import FamilySettings
from .._errors import JfdiInputError
from .._io import read_toml, to_toml
from .._registry import (
    CHANNEL_TARGETS,
    FAMILIES,
    REGISTRY,
    STATISTICS,
    TARGET_LABELS,
    TARGET_REGISTRY,
    target_names,
)
from .._resources import builtin_names, looks_like_path, read_builtin
from .._simulate.config import DTYPES, FORMS
from .._simulate.defaults import default_max_step
from .._stats.tail import (
    METHODS as THRESHOLD_METHODS,
    MIN_EXCEEDANCES,
    MIN_TARGET as MIN_TARGET_FALSE_ALARM,
    TOP_FRACTION,
    runs_needed,
    tail_runs_needed,
)
from .._validate import DEFAULT_DETECT

__all__ = ["Study", "apply_sources", "builtin_studies", "load_study", "to_toml"]

# Where each field lives in a study file: field -> (section, key); "" is the top level. The
# ``sources`` section is a table of source name = value (the whole section is the field).
_PLACE = {
    "name": ("", "name"),
    "description": ("", "description"),
    "model": ("", "model"),
    "t_end": ("", "t_end"),
    "dt": ("", "dt"),
    "max_step": ("", "max_step"),
    "seed": ("", "seed"),
    "scenarios": ("", "scenarios"),
    "healthy_fraction": ("", "healthy_fraction"),
    "dtype": ("", "dtype"),
    "chunk": ("", "chunk"),
    "examples": ("", "examples"),
    "parameters": ("faults", "parameters"),
    "kinds": ("faults", "kinds"),
    "magnitude": ("faults", "magnitude"),
    "onset": ("faults", "onset"),
    "drift_duration": ("faults", "drift_duration"),
    "targets": ("faults", "targets"),
    **{TARGET_REGISTRY[t].key: ("faults", TARGET_REGISTRY[t].key) for t in CHANNEL_TARGETS},
    **{
        TARGET_REGISTRY[t].modes_key: ("faults", TARGET_REGISTRY[t].modes_key)
        for t in CHANNEL_TARGETS
    },
    "count": ("faults", "count"),
    "noise": ("noise", "sigma"),
    "process": ("noise", "process"),
    "uncertainty": ("uncertainty", "relative"),
    "uncertainty_distribution": ("uncertainty", "distribution"),
    "threshold": ("detector", "threshold"),
    "target_false_alarm": ("detector", "target_false_alarm"),
    "threshold_method": ("detector", "threshold_method"),
    "window": ("detector", "window"),
    "form": ("detector", "form"),
    "bias_correction": ("detector", "bias_correction"),
    "isolation_thresholds": ("detector", "isolation_thresholds"),
    "isolation_quantile": ("detector", "isolation_quantile"),
    "isolation_margin": ("detector", "isolation_margin"),
    "calibration": ("detector", "calibration"),
    "grid": ("detector", "grid"),
    "detect": ("detector", "detect"),
    **{f: ("detector", f) for f in FAMILIES},
    "identify_enabled": ("identify", "enabled"),
    "identify_window": ("identify", "window"),
    "identify_iterations": ("identify", "iterations"),
}
_SECTIONS = {s: {k for s2, k in _PLACE.values() if s2 == s} for s, _ in _PLACE.values() if s}
_TOP = {k for s, k in _PLACE.values() if not s} | set(_SECTIONS) | {"sources"}
_REQUIRED = ("name", "model", "t_end", "dt")
KINDS = ("abrupt", "drift")
TARGETS = tuple(TARGET_REGISTRY[t].key for t in TARGET_LABELS)
DISTRIBUTIONS = ("uniform", "normal")


def _optional(check):
    def run(v):
        return None if v is None else check(v)

    return run


def _auto_or(check, what, auto="auto"):
    """``auto`` (as ``None`` when it is "all") or a value passing ``check``."""

    def run(v):
        if isinstance(v, str):
            if v != auto:
                raise V.Invalid(f"must be {auto!r} or {what} (got {v!r})")
            return None if auto == "all" else v
        return check(v)

    return run


def _magnitude(v):
    """A list of nonzero relative changes, or a ``{low, high, symmetric}`` table."""
    if isinstance(v, dict):
        bad = sorted(set(v) - {"low", "high", "symmetric"})
        if bad:
            raise V.Invalid(f"unknown key {bad[0]!r} (allowed: high, low, symmetric)")
        for k in ("low", "high"):
            if k not in v:
                raise V.Invalid(f"a {{low, high}} table needs {k!r}")
        out = {}
        for k in ("low", "high"):
            try:
                out[k] = V.number(v[k])
            except V.Invalid as e:
                raise V.Invalid(f"{k} {e}") from None
        if not out["low"] < out["high"]:
            raise V.Invalid(f"needs low < high (got {out['low']}, {out['high']})")
        try:
            out["symmetric"] = V.boolean(v.get("symmetric", False))
        except V.Invalid as e:
            raise V.Invalid(f"symmetric {e}") from None
        return out
    if not isinstance(v, list | tuple):
        raise V.Invalid(f"must be a list of numbers or a {{low, high}} table (got {v!r})")
    out = V.numbers(v)
    if 0 in out:
        raise V.Invalid("must not contain 0 (that is a healthy scenario)")
    return out


def _noise(v):
    return V.numbers(v if isinstance(v, list | tuple) else [v], low=0)


def _examples(v):
    specs = V.strings(v)
    for i, s in enumerate(specs):
        try:
            V.any_fault_spec(s)
        except V.Invalid as e:
            raise V.Invalid(f"item {i + 1}: {e}") from None
    return specs


def _sources(v):
    """Source overrides: a table (or pairs) of source name -> value, as sorted pairs."""
    pairs = v.items() if isinstance(v, dict) else v
    if not isinstance(pairs, Iterable):
        raise V.Invalid(f"must be a table of source name = value (got {v!r})")
    out = {}
    for item in pairs:
        if not (isinstance(item, list | tuple) and len(item) == 2):
            raise V.Invalid(f"must be a table of source name = value (got {v!r})")
        k, x = item
        try:
            out[V.name(k)] = V.number(x)
        except V.Invalid as e:
            raise V.Invalid(f"{k}: {e}") from None
    return tuple(sorted(out.items()))


def _family(family: str):
    """A ``[detector.FAMILY]`` table (or :class:`FamilySettings`) as FamilySettings; the
    window against dt and the horizon is checked with the other fields."""
    keys = ("statistic", "window", "drift", "spread", "parameter", "magnitude")
    keys += ("threshold",) if REGISTRY[family].own_threshold else ()
    options = REGISTRY[family].options
    keys += options

    def run(v):
        if isinstance(v, FamilySettings):
            v = {k: getattr(v, k) for k in keys if k not in options} | dict(v.options)
        if not isinstance(v, dict):
            raise V.Invalid(f"must be a table of {', '.join(keys)} (got {v!r})")
        bad = sorted(set(v) - set(keys))
        if bad:
            raise V.Invalid(f"unknown key {bad[0]!r} (allowed: {', '.join(sorted(keys))})")
        out = {}
        for k, check in (
            ("statistic", lambda x: V.choice(x, STATISTICS)),
            ("window", _optional(V.positive)),
            ("drift", lambda x: V.number(x, low=0)),
            ("threshold", _auto_or(V.threshold, "a positive number")),
            ("spread", _optional(V.thresholds)),
            ("parameter", _optional(V.name)),
            ("magnitude", _optional(V.number)),
        ):
            if k in v:
                try:
                    out[k] = check(v[k])
                except V.Invalid as e:
                    raise V.Invalid(f"{k}: {e}") from None
        given = []
        for k in sorted(set(options) & set(v)):
            try:
                given.append((k, V.sigmas(v[k])))
            except V.Invalid as e:
                raise V.Invalid(f"{k}: {e}") from None
        return FamilySettings(**out, options=tuple(given))

    return run


def _family_table(family: str, f: FamilySettings) -> dict:
    """A family's settings as its ``[detector.FAMILY]`` table: the resolved file writes it and
    the statistic's checks read it (:func:`jfdi._validate.statistic_settings`). ``window``,
    ``spread``, ``parameter`` and ``magnitude`` where given (a study that validates gives
    ``magnitude`` only with ``parameter``); ``threshold`` but for the energy family, whose
    threshold is ``[detector] threshold``."""
    t: dict[str, Any] = {"statistic": f.statistic, "drift": f.drift}
    if f.window is not None:
        t["window"] = f.window
    if REGISTRY[family].own_threshold:
        t["threshold"] = f.threshold
    if f.spread is not None:
        t["spread"] = list(f.spread)
    if f.parameter is not None or f.magnitude is not None:
        t["parameter"], t["magnitude"] = f.parameter, f.magnitude
    for k, values in f.options:
        t[k] = list(values)
    return t


def _detect(v):
    return V.choices(v, FAMILIES)


def _model(v):
    return V.text(os.fspath(v) if isinstance(v, os.PathLike) else v, nonempty=True)


# Each field's check (value in, normalised value out, or V.Invalid).
_CHECKS = {
    "name": lambda v: V.text(v, nonempty=True),
    "model": _model,
    "description": V.text,
    "t_end": V.positive,
    "dt": V.positive,
    "max_step": _optional(V.positive),
    "scenarios": lambda v: V.integer(v, low=1, high=V.MAX_SCENARIOS),
    "seed": lambda v: V.integer(v, low=0, high=V.MAX_SEED),
    "healthy_fraction": lambda v: V.number(v, low=0, high=1),
    "dtype": lambda v: V.choice(v, DTYPES),
    "chunk": lambda v: V.integer(v, low=0, high=V.MAX_CHUNK),
    "examples": _examples,
    "parameters": _optional(_auto_or(V.names, "a list of parameter names", auto="all")),
    "kinds": lambda v: V.choices(v, KINDS),
    "magnitude": _magnitude,
    "onset": _optional(lambda v: V.interval(v, low=0)),
    "drift_duration": _optional(lambda v: V.interval(v, low=0, low_open=True)),
    "targets": lambda v: V.choices(v, TARGETS),
    **{
        TARGET_REGISTRY[t].key: _optional(
            _auto_or(V.names, f"a list of {TARGET_REGISTRY[t].words[:-1]} names", auto="all")
        )
        for t in CHANNEL_TARGETS
    },
    **{
        TARGET_REGISTRY[t].modes_key: lambda v, t=t: V.choices(v, TARGET_REGISTRY[t].modes)
        for t in CHANNEL_TARGETS
    },
    "count": V.fault_count,
    "noise": _noise,
    "process": _noise,
    "uncertainty": lambda v: V.number(v, low=0, high=1, high_open=True),
    "uncertainty_distribution": lambda v: V.choice(v, DISTRIBUTIONS),
    "threshold": _auto_or(V.threshold, "a positive number"),
    "target_false_alarm": lambda v: V.number(v, low=MIN_TARGET_FALSE_ALARM, high=1, high_open=True),
    "threshold_method": lambda v: V.choice(v, THRESHOLD_METHODS),
    "window": _optional(lambda v: V.number(v, low=0)),
    "form": lambda v: V.choice(v, FORMS),
    "bias_correction": V.boolean,
    "isolation_thresholds": _auto_or(V.thresholds, "a list of positive numbers, one per state"),
    "isolation_quantile": lambda v: V.number(v, low=0, high=1),
    "isolation_margin": V.positive,
    "calibration": lambda v: V.integer(v, low=1, high=V.MAX_CALIBRATION),
    "grid": lambda v: V.integer(v, low=1, high=V.MAX_GRID),
    "sources": _sources,
    "detect": _detect,
    **{f: _family(f) for f in FAMILIES},
    "identify_enabled": V.boolean,
    "identify_window": _optional(V.positive),
    "identify_iterations": lambda v: V.integer(v, low=1, high=100),
}


def _where(source: str, field: str) -> tuple[V.Where, str]:
    """The place of a field in a study file: its section and its key."""
    if field == "sources":
        return V.Where(source, "[sources]"), ""
    if field in FAMILIES:  # a [detector.FAMILY] table: its errors name its keys
        return V.Where(source, f"[detector.{field}]"), ""
    section, key = _PLACE[field]
    return V.Where(source, f"[{section}]" if section else ""), key


@dataclasses.dataclass(frozen=True, init=False)
class Study:
    """A Monte Carlo fault study (see the README for every field and its default).

    Magnitudes are relative changes (θ_fault = θ_plant·(1 + m)); ``magnitude`` is a list (a
    grid, drawn uniformly) or ``{low, high}`` (uniform), optionally ``symmetric = true``
    (random sign). ``noise`` σ levels are drawn uniformly per scenario. ``uncertainty``
    draws each plant parameter as θ·(1 + ε), ε uniform in ±relative (or normal, sd relative).

    Every field is checked when a study is made (from a file or in Python): a bad value is a
    one-line :class:`JfdiInputError` naming the source, the section and the field.
    """

    name: str
    model: str
    t_end: float
    dt: float
    scenarios: int = 1000
    seed: int = 0
    healthy_fraction: float = 0.5
    description: str = ""
    max_step: float | None = None
    dtype: str = "float64"
    chunk: int = 0
    parameters: tuple[str, ...] | None = None  # None: all
    kinds: tuple[str, ...] = ("abrupt", "drift")
    magnitude: Any = (-0.5, -0.2, 0.2, 0.5)
    onset: tuple[float, float] | None = None  # default: [0.2 T, 0.6 T]
    drift_duration: tuple[float, float] | None = None  # default: [0.05 T, 0.3 T]
    targets: tuple[str, ...] = ("parameters",)  # and/or "sensors", "actuators"
    sensors: tuple[str, ...] | None = None  # None: all
    actuators: tuple[str, ...] | None = None  # None: all
    sensor_modes: tuple[str, ...] = TARGET_REGISTRY["sensor"].drawn
    actuator_modes: tuple[str, ...] = TARGET_REGISTRY["actuator"].drawn
    # Simultaneous faults per faulty scenario: (count, probability) pairs (see
    # ``jfdi._validate.fault_count``); the default, one fault, draws as studies always have.
    count: tuple[tuple[int, float], ...] = ((1, 1.0),)
    noise: tuple[float, ...] = (0.0,)
    uncertainty: float = 0.0
    uncertainty_distribution: str = "uniform"
    threshold: float | str = "auto"
    target_false_alarm: float = 0.01
    threshold_method: str = "auto"  # "empirical", "tail" or "auto" (jfdi._stats.tail)
    window: float | None = None
    form: str = "measured"
    bias_correction: bool = False
    isolation_thresholds: tuple[float, ...] | str = "auto"
    isolation_quantile: float = 0.99
    isolation_margin: float = 1.5
    calibration: int = 256
    grid: int = 25
    examples: tuple[str, ...] = ()
    sources: tuple[tuple[str, float], ...] = ()  # source name -> value (constant or offset)
    process: tuple[float, ...] = (0.0,)  # process-noise σ levels (per √s, state units)
    detect: tuple[str, ...] = DEFAULT_DETECT  # the families whose alarms count (OR)
    # Each family's [detector.FAMILY] settings, ((name, FamilySettings), ...) in FAMILIES
    # order: given by name (Study(state=...), replace(arr=...)), read as study.NAME or
    # study.family(NAME), so a registered family needs no field here.
    family_settings: tuple = ()
    identify_enabled: bool = False  # [identify]: fit each detected fault's size and onset
    identify_window: float | None = None  # its window (s; None: 100 samples, at most T/10)
    identify_iterations: int = 4  # its Levenberg–Marquardt steps per fit
    source: str = "<study>"

    def __init__(self, **kw):
        given = dict(kw.pop("family_settings", ()))
        given |= {n: kw.pop(n) for n in FAMILIES if n in kw}
        fields = {f.name: f for f in dataclasses.fields(Study) if f.name != "family_settings"}
        unknown = sorted(set(kw) - set(fields))
        if unknown:
            raise TypeError(f"Study() got an unexpected keyword argument {unknown[0]!r}")
        for name, f in fields.items():
            if name in kw:
                value = kw[name]
            elif f.default is not dataclasses.MISSING:
                value = f.default
            elif f.default_factory is not dataclasses.MISSING:
                value = f.default_factory()
            else:
                raise TypeError(f"Study() missing required keyword argument {name!r}")
            object.__setattr__(self, name, value)
        settings = {n: given.get(n, FamilySettings()) for n in FAMILIES}
        object.__setattr__(self, "family_settings", tuple(settings.items()))
        self.__post_init__()

    def __getattr__(self, name: str):
        # A family's settings by its name (study.energy, study.arr): family_settings.
        if name in REGISTRY:
            return dict(object.__getattribute__(self, "family_settings"))[name]
        raise AttributeError(f"'Study' object has no attribute {name!r}")

    def __post_init__(self):
        if not isinstance(self.source, str):
            object.__setattr__(self, "source", str(self.source))
        settings = dict(self.family_settings)
        for field, check in _CHECKS.items():
            where, key = _where(self.source, field)
            if field in REGISTRY:
                settings[field] = where.check(key, settings[field], check)
            else:
                object.__setattr__(self, field, where.check(key, getattr(self, field), check))
        object.__setattr__(self, "family_settings", tuple(settings.items()))
        self._check_together()

    def _check_together(self) -> None:
        """Checks across fields: dt within the horizon, the work per scenario bounded, the
        window and the onsets inside the horizon."""
        top = V.Where(self.source)
        if self.dt > self.t_end:
            raise top.error("dt", f"must not exceed t_end = {self.t_end} (got {self.dt})")
        # As floats: t_end / dt may overflow (10¹⁵⁰ / 10⁻³⁰⁰), which is refused, not rounded.
        samples = max(
            1.0, float(round(self.t_end / self.dt)) if self.t_end / self.dt < 1e300 else math.inf
        )
        max_step = self.max_step if self.max_step is not None else default_max_step(self.dt)
        ratio = self.dt / max_step
        substeps = max(1.0, float(math.ceil(ratio - 1e-9)) if ratio < 1e300 else math.inf)
        if samples * substeps > V.MAX_PLANT_STEPS:
            raise top.error(
                "max_step" if substeps > 1 else "dt",
                f"{samples:.3g} samples × {substeps:.3g} plant steps per sample = "
                f"{samples * substeps:.3g} steps per scenario; at most {V.MAX_PLANT_STEPS:.0e}",
            )
        det = V.Where(self.source, "[detector]")
        self._check_threshold_method(det)
        if self.window is not None:
            try:
                V.window(self.window, self.dt, self.t_end)
            except V.Invalid as e:
                raise det.error("window", str(e)) from None
        for fam in FAMILIES:
            table = _family_table(fam, getattr(self, fam))
            V.statistic_settings(
                V.Where(self.source, f"[detector.{fam}]"), table, self.dt, self.t_end, fam
            )
        if self.onset is not None and self.onset[1] > self.t_end:
            raise V.Where(self.source, "[faults]").error(
                "onset", f"must lie in [0, t_end = {self.t_end}] (got {list(self.onset)})"
            )
        if self.dtype == "float32":
            self._check_float32()

    def _check_threshold_method(self, det: V.Where) -> None:
        """A method with too few calibration runs, where it sets a threshold of the detect
        rule, is refused: the empirical rule would deliver a higher rate than the target,
        the tail fit would be refused after the calibration runs."""
        given = [self.given_threshold(f) for f in self.detect]
        if all(not isinstance(t, str) for t in given):
            return
        if self.threshold_method == "empirical":
            need = runs_needed(self.target_false_alarm)
            if self.calibration < need:
                raise det.error(
                    "threshold_method",
                    f"'empirical' needs calibration >= {need} runs for target_false_alarm = "
                    f"{self.target_false_alarm:g} (calibration x target >= 2; got "
                    f"{self.calibration}); raise calibration or use threshold_method = 'tail'",
                )
        elif self.threshold_method == "tail" and self.calibration < tail_runs_needed():
            raise det.error(
                "threshold_method",
                f"'tail' needs calibration >= {tail_runs_needed()} runs ({MIN_EXCEEDANCES} "
                f"scores above the top-{TOP_FRACTION:.0%} level; got {self.calibration})",
            )

    def _check_float32(self) -> None:
        """A float32 study: every number within float32's safe range (``MAX_ABS_FLOAT32``;
        the time step at least ``MIN_ABS_FLOAT32``; thresholds, energies, up to float32's
        largest), as float64's ``MAX_ABS`` bounds a float64 study (a σ of 10³⁰ is finite in
        float64 and NaN in every float32 score)."""
        lim, tiny = V.MAX_ABS_FLOAT32, V.MIN_ABS_FLOAT32
        mag = self.magnitude
        values = {
            "t_end": [self.t_end],
            "dt": [self.dt],
            "max_step": [self.max_step],
            "magnitude": list(mag) if isinstance(mag, tuple) else [mag["low"], mag["high"]],
            "onset": list(self.onset or ()),
            "drift_duration": list(self.drift_duration or ()),
            "noise": list(self.noise),
            "process": list(self.process),
            "threshold": [self.threshold if not isinstance(self.threshold, str) else None],
            "window": [self.window],
            "isolation_thresholds": (
                list(self.isolation_thresholds)
                if isinstance(self.isolation_thresholds, tuple)
                else []
            ),
        }
        values.update({("sources", k): [v] for k, v in self.sources})
        for field, xs in values.items():
            for x in xs:
                if x is None:
                    continue
                small = field in ("dt", "max_step") and abs(x) < tiny
                # Thresholds are energies (squares of the signals) and are only compared: a
                # calibrated one may exceed the signals' bound, up to float32's largest.
                high = V.FLOAT32_MAX if field in ("threshold", "isolation_thresholds") else lim
                if abs(x) > high or small:
                    if isinstance(field, tuple):  # a source: [sources] NAME
                        where, key = _where(self.source, "sources")[0], field[1]
                    else:
                        where, key = _where(self.source, field)
                    bound = f"at least {tiny:g}" if small else f"at most {high:.3g}"
                    raise where.error(
                        key, f"must be {bound} in magnitude with dtype = 'float32' (got {x!r})"
                    )

    # -- reading ---------------------------------------------------------------------------

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "<study>", base: Path | None = None) -> Study:
        """A study from the parsed contents of a study file: the structure (tables, unknown
        keys, required keys) here, every value in ``__post_init__``."""
        top = V.Where(source)
        top.table(d, _TOP)
        for key in _REQUIRED:
            if key not in d:
                raise top.error(None, f"missing {key!r}")
        kw: dict[str, Any] = {"source": source}
        for section in _SECTIONS:
            V.Where(source, f"[{section}]").table(d.get(section, {}), _SECTIONS[section])
        for field, (section, key) in _PLACE.items():
            table = d.get(section, {}) if section else d
            if key in table:
                kw[field] = table[key]
        if "sources" in d:
            if not isinstance(d["sources"], dict):
                raise V.Where(source, "[sources]").error(None, "must be a table of name = value")
            kw["sources"] = d["sources"]
        model = top.check("model", d["model"], V.text, nonempty=True)
        if base is not None and (model.endswith(".toml") or "/" in model):
            kw["model"] = str((base / model).resolve()) if not Path(model).is_absolute() else model
        return cls(**kw)

    @classmethod
    def from_file(cls, path) -> Study:
        path = Path(path)
        return cls.from_dict(read_toml(path, "study"), source=str(path), base=path.parent)

    # -- writing ---------------------------------------------------------------------------

    def to_dict(self) -> dict:
        """The study as a TOML-ready dict (the resolved study)."""
        d: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "model": self.model,
            "t_end": self.t_end,
            "dt": self.dt,
            "scenarios": self.scenarios,
            "seed": self.seed,
            "healthy_fraction": self.healthy_fraction,
            "dtype": self.dtype,
            "chunk": self.chunk,
        }
        if self.max_step is not None:
            d["max_step"] = self.max_step
        f: dict[str, Any] = {
            "parameters": list(self.parameters) if self.parameters else "all",
            "kinds": list(self.kinds),
        }
        f["magnitude"] = (
            list(self.magnitude) if isinstance(self.magnitude, tuple) else dict(self.magnitude)
        )
        if self.onset is not None:
            f["onset"] = list(self.onset)
        if self.drift_duration is not None:
            f["drift_duration"] = list(self.drift_duration)
        f |= self._channel_faults_dict()
        if self.count != ((1, 1.0),):  # a one-fault study's resolved file stays as it was
            f["count"] = self._count_value()
        d["faults"] = f
        d["noise"] = {"sigma": list(self.noise)}
        if self.process != (0.0,):
            d["noise"]["process"] = list(self.process)
        d["uncertainty"] = {
            "relative": self.uncertainty,
            "distribution": self.uncertainty_distribution,
        }
        det: dict[str, Any] = {
            "threshold": self.threshold,
            "target_false_alarm": self.target_false_alarm,
            "form": self.form,
            "bias_correction": self.bias_correction,
            "isolation_thresholds": (
                list(self.isolation_thresholds)
                if isinstance(self.isolation_thresholds, tuple)
                else self.isolation_thresholds
            ),
            "isolation_quantile": self.isolation_quantile,
            "isolation_margin": self.isolation_margin,
            "calibration": self.calibration,
            "grid": self.grid,
        }
        if self.window is not None:
            det["window"] = self.window
        if self.threshold_method != "auto":  # an "auto" study's spec.json (resume identity) stays
            det["threshold_method"] = self.threshold_method
        det |= self._families_dict()
        d["detector"] = det
        default = (False, None, 4)
        if (self.identify_enabled, self.identify_window, self.identify_iterations) != default:
            d["identify"] = {"enabled": self.identify_enabled}
            if self.identify_window is not None:
                d["identify"]["window"] = self.identify_window
            d["identify"]["iterations"] = self.identify_iterations
        if self.examples:
            d["examples"] = list(self.examples)
        if self.sources:
            d["sources"] = dict(self.sources)
        return d

    def _families_dict(self) -> dict:
        """``detect`` and the ``[detector.FAMILY]`` tables, only where they differ from the
        defaults (a default study's resolved file, and its hash, stay as they were)."""
        out: dict[str, Any] = {}
        if self.detect != DEFAULT_DETECT:
            out["detect"] = list(self.detect)
        for fam in FAMILIES:
            f = getattr(self, fam)
            if f != FamilySettings():
                out[fam] = _family_table(fam, f)
        return out

    def _count_value(self):
        """``count`` as a study file writes it: a count, a list (uniform) or a table."""
        counts = [c for c, _ in self.count]
        if len(counts) == 1:
            return counts[0]
        if all(abs(p - 1 / len(counts)) < 1e-12 for _, p in self.count):
            return counts
        return {str(c): p for c, p in self.count}

    @property
    def max_count(self) -> int:
        """The largest number of simultaneous faults a scenario of the study has."""
        return max(c for c, _ in self.count)

    def family(self, name: str) -> FamilySettings:
        """The settings of family ``name`` (one of :data:`~jfdi._registry.FAMILIES`)."""
        return dict(self.family_settings)[name]

    def given_threshold(self, name: str) -> float | str:
        """Family ``name``'s threshold as the study gives it (``"auto"``: calibrated):
        ``[detector.NAME] threshold``, or ``[detector] threshold`` for a family without its
        own (the energy family's, the paper's)."""
        return self.family(name).threshold if REGISTRY[name].own_threshold else self.threshold

    @property
    def channel_targets(self) -> bool:
        """Whether the study draws sensor or actuator faults."""
        return self.targets != ("parameters",)

    def _channel_faults_dict(self) -> dict:
        """The ``[faults]`` keys of sensor and actuator faults, only where the study has them
        (a parametric study's resolved file, and its hash, stay as they were)."""
        if not self.channel_targets:
            return {}
        channels = [TARGET_REGISTRY[t] for t in CHANNEL_TARGETS]
        out: dict = {"targets": list(self.targets)}
        for t in channels:
            out[t.key] = list(getattr(self, t.key) or ()) or "all"
        for t in channels:
            out[t.modes_key] = list(getattr(self, t.modes_key))
        return out

    def to_toml(self) -> str:
        """The study as a TOML study file."""
        return to_toml(self.to_dict())

    def replace(self, **kw) -> Study:
        return dataclasses.replace(self, **kw)


def builtin_studies() -> list[str]:
    """Names of the built-in studies."""
    return builtin_names("jfdi.studies")


def load_study(study) -> Study:
    """A :class:`Study`, a study file path, or a built-in study name."""
    if isinstance(study, Study):
        return study
    if looks_like_path(study):
        return Study.from_file(Path(study))
    if str(study) in builtin_studies():
        text = read_builtin("jfdi.studies", str(study))
        return Study.from_dict(tomllib.loads(text), source=f"<built-in study {study}>")
    raise JfdiInputError(
        f"{study}: no such study file or built-in study (built-ins: {', '.join(builtin_studies())})"
    )


def apply_sources(study: Study, model):
    """The model with the study's source overrides (each source's ``value``: its constant, its
    value after a step, or its sine's offset)."""
    if not study.sources:
        return model
    import equinox as eqx

    value = model.sources.value
    for name, v in study.sources:
        value = value.at[model.input_names.index(name)].set(v)
    return eqx.tree_at(lambda m: m.sources.value, model, value)


def validate_against_model(study: Study, model) -> None:
    """Checks that need the model: parameter names, magnitudes keeping values positive,
    onsets inside the horizon."""
    src = study.source
    names = model.parameter_names
    for k, _ in study.sources:
        if k not in model.input_names:
            raise JfdiInputError(
                f"{src}: sources: {k!r} is no source of model {model.name!r} "
                f"(sources: {', '.join(model.input_names)})"
            )
    for p in study.parameters or ():
        if p not in names:
            raise JfdiInputError(
                f"{src}: faults.parameters: unknown parameter {p!r} (model "
                f"{model.name!r} has {', '.join(names)})"
            )
    if isinstance(study.magnitude, tuple):
        lo = min(study.magnitude)
    else:
        lo = -study.magnitude["high"] if study.magnitude["symmetric"] else study.magnitude["low"]
        lo = min(lo, study.magnitude["low"])
    # Every parameter keeps its sign (a TF/GY modulus through zero would divide by zero):
    # the plant's value θ(1+ε)(1+m) must stay on θ's side of zero for the worst draws.
    spread = study.uncertainty * (1 if study.uncertainty_distribution == "uniform" else 4)
    if spread >= 1:
        raise JfdiInputError(
            f"{src}: uncertainty.relative {study.uncertainty} lets parameters "
            f"reach zero ({study.uncertainty_distribution} draws)"
        )
    if (1 + lo) * (1 - spread) <= 0:
        faulted = ", ".join(study.parameters or names)
        raise JfdiInputError(
            f"{src}: faults.magnitude {lo} makes the faulted parameters non-positive ({faulted})"
        )
    from .._scenario.faults import FaultSpec, check_faults
    from .._simulate.config import SimConfig

    _validate_channel_targets(study, model)
    _validate_count(study, model)
    _validate_families(study, model)
    if study.dtype == "float32":
        _model_float32(study, model)

    try:
        SimConfig.make(study.t_end, study.dt, max_step=study.max_step or default_max_step(study.dt))
    except JfdiInputError as e:
        raise JfdiInputError(f"{src}: {e}") from None
    from .._plant.events import square_waves

    try:
        square_waves(model, study.dt)
    except JfdiInputError as e:
        raise JfdiInputError(f"{src}: model {model.name!r}: {e}") from None
    for spec in study.examples:
        try:
            check_faults(model, [FaultSpec.parse(spec)], study.t_end)
        except JfdiInputError as e:
            raise JfdiInputError(f"{src}: examples: {e}") from None
    if (
        isinstance(study.isolation_thresholds, tuple)
        and len(study.isolation_thresholds) != model.n_states
    ):
        raise JfdiInputError(
            f"{src}: detector.isolation_thresholds needs one value per state "
            f"({', '.join(model.state_names)})"
        )


def _validate_families(study: Study, model) -> None:
    """The detect rule's families run on the model; given spreads, one per residual; a
    family's σ options, one or one per state."""
    from .._simulate.families import family_availability, family_sizes

    why = family_availability(model)
    for f in study.detect:
        if why[f] is not None:
            raise JfdiInputError(
                f"{study.source}: [detector] detect: the {f} family does not run on model "
                f"{model.name!r}: {why[f]}"
            )
    sizes = family_sizes(model)
    for f in FAMILIES:
        spread = study.family(f).spread
        if spread is not None and len(spread) != sizes[f]:
            raise JfdiInputError(
                f"{study.source}: [detector.{f}] spread: needs {sizes[f]} values, one per "
                f"residual of model {model.name!r} (got {len(spread)})"
            )
        for key, values in study.family(f).options:
            if len(values) not in (1, model.n_states):
                raise JfdiInputError(
                    f"{study.source}: [detector.{f}] {key}: needs one σ or {model.n_states}, "
                    f"one per state of model {model.name!r} (got {len(values)})"
                )
    arr = study.family("arr")
    if arr.statistic == "directed":
        from .._bondgraph.arrs import derive_arrs

        sig = derive_arrs(model).signatures() if why["arr"] is None else {}
        seen = sorted({p for s in sig.values() for p in s})
        if arr.parameter not in seen:
            raise JfdiInputError(
                f"{study.source}: [detector.arr] parameter: {arr.parameter!r} enters no ARR "
                f"of model {model.name!r} (the ARRs' parameters: {', '.join(seen) or 'none'})"
            )


def _validate_channel_targets(study: Study, model) -> None:
    """Sensor and actuator targets the model has: known names, and some to draw from."""
    src = study.source
    for target in CHANNEL_TARGETS:
        key, what = TARGET_REGISTRY[target].key, TARGET_REGISTRY[target].words
        allowed = target_names(target, model)
        for name in getattr(study, key) or ():
            if name not in allowed:
                raise JfdiInputError(
                    f"{src}: faults.{key}: unknown {target} {name!r} (model {model.name!r} "
                    f"has {what} {', '.join(allowed) or 'none'})"
                )
        if f"{key}" in study.targets and not allowed:
            raise JfdiInputError(
                f"{src}: faults.targets: model {model.name!r} has no {what} to fault"
            )


def fault_targets(study: Study, model) -> int:
    """How many distinct targets the study's faults draw from (its parameters, sensors and
    actuators, where its targets name them)."""
    pools = {
        t.key: getattr(study, t.key) or target_names(t.name, model)
        for t in TARGET_REGISTRY.values()
    }
    return sum(len(pools[t]) for t in study.targets)


def _validate_count(study: Study, model) -> None:
    """Every count of simultaneous faults finds that many distinct targets; no
    identification of simultaneous faults (it fits one fault)."""
    if study.max_count == 1:
        return
    where = V.Where(study.source, "[faults]")
    n = fault_targets(study, model)
    if study.max_count > n:
        raise where.error(
            "count",
            f"{study.max_count} simultaneous faults need as many distinct targets; the study "
            f"draws from {n} (model {model.name!r}, targets {', '.join(study.targets)})",
        )
    if study.identify_enabled:
        raise V.Where(study.source, "[identify]").error(
            "enabled",
            f"identification fits one fault; [faults] count draws up to {study.max_count}",
        )


def _model_float32(study: Study, model) -> None:
    """A float32 study's model: parameters, initial states and source values within float32's
    safe range (parameters at least ``MIN_ABS_FLOAT32`` in magnitude too: they divide)."""
    lim, tiny = V.MAX_ABS_FLOAT32, V.MIN_ABS_FLOAT32
    src = f"{study.source}: dtype = 'float32': model {model.name!r}"
    for p in model.parameter_names:
        v = abs(float(model.params[p]))
        if not tiny <= v <= lim:
            raise JfdiInputError(
                f"{src}: parameter {p!r} = {float(model.params[p])!r} is outside "
                f"[{tiny:g}, {lim:g}] in magnitude; use dtype = 'float64'"
            )
    graph = getattr(model, "graph", None)
    for e in graph.elements.values() if graph is not None else ():
        sig = e.signal
        nums = {"initial": e.initial, "process_noise": e.process_noise}
        if sig is not None:
            nums.update(value=sig.value, before=sig.before, amplitude=sig.amplitude)
            nums.update(frequency=sig.frequency, at=sig.at)
        for key, v in nums.items():
            if abs(v) > lim:
                raise JfdiInputError(
                    f"{src}: element {e.name!r}: {key} = {v!r} is above {lim:g} in "
                    f"magnitude; use dtype = 'float64'"
                )
