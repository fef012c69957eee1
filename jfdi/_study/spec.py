"""Study specifications (TOML or Python) and scenario generation as arrays."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path
from typing import Any

from .._errors import JfdiInputError
from .._resources import builtin_names, looks_like_path, read_builtin

_TOP = {
    "name",
    "description",
    "model",
    "t_end",
    "dt",
    "max_step",
    "seed",
    "scenarios",
    "healthy_fraction",
    "dtype",
    "chunk",
    "faults",
    "noise",
    "uncertainty",
    "detector",
    "examples",
    "sources",
}
_FAULTS = {"parameters", "kinds", "magnitude", "onset", "drift_duration"}
_NOISE = {"sigma"}
_UNC = {"relative", "distribution"}
_DET = {
    "threshold",
    "target_false_alarm",
    "window",
    "form",
    "bias_correction",
    "isolation_thresholds",
    "isolation_quantile",
    "isolation_margin",
    "calibration",
    "grid",
}


@dataclasses.dataclass(frozen=True)
class Study:
    """A Monte Carlo fault study (see the README for every field and its default).

    Magnitudes are relative changes (θ_fault = θ_plant·(1 + m)); ``magnitude`` is a list (a
    grid, drawn uniformly) or ``{low, high}`` (uniform), optionally ``symmetric = true``
    (random sign). ``noise`` σ levels are drawn uniformly per scenario. ``uncertainty``
    draws each plant parameter as θ·(1 + ε), ε uniform in ±relative (or normal, sd relative).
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
    noise: tuple[float, ...] = (0.0,)
    uncertainty: float = 0.0
    uncertainty_distribution: str = "uniform"
    threshold: float | str = "auto"
    target_false_alarm: float = 0.01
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
    source: str = "<study>"

    # -- reading ---------------------------------------------------------------------------

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "<study>", base: Path | None = None) -> Study:
        def err(msg):
            return JfdiInputError(f"{source}: {msg}")

        def check_keys(table, allowed, where):
            if not isinstance(table, dict):
                raise err(f"'{where}' must be a table")
            bad = sorted(set(table) - allowed)
            if bad:
                raise err(f"unknown key {bad[0]!r}" + (f" in [{where}]" if where else ""))

        check_keys(d, _TOP, "")
        kw: dict[str, Any] = {"source": source}
        for k in ("name", "model"):
            if not isinstance(d.get(k), str) or not d.get(k):
                raise err(f"'{k}' must be a non-empty string")
            kw[k] = d[k]
        model = d["model"]
        if base is not None and (model.endswith(".toml") or "/" in model):
            kw["model"] = str((base / model).resolve()) if not Path(model).is_absolute() else model
        kw["description"] = str(d.get("description", ""))

        def num(table, key, where, *, positive=False, integer=False, default=None):
            if key not in table:
                return default
            v = table[key]
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or (integer and not isinstance(v, int)):
                raise err(
                    f"'{where}{key}' must be a finite {'integer' if integer else 'number'}"
                    f" (got {v!r})"
                )
            if positive and v <= 0:
                raise err(f"'{where}{key}' must be positive (got {v})")
            return v

        for key in ("t_end", "dt"):
            if key not in d:
                raise err(f"missing '{key}'")
            kw[key] = float(num(d, key, "", positive=True))
        if d.get("max_step") is not None:
            kw["max_step"] = float(num(d, "max_step", "", positive=True))
        n = num(d, "scenarios", "", integer=True, default=1000)
        if n <= 0:
            raise err(f"'scenarios' must be a positive integer (got {n})")
        kw["scenarios"] = n
        kw["seed"] = num(d, "seed", "", integer=True, default=0)
        if kw["seed"] < 0:
            raise err(f"'seed' must be >= 0 (got {kw['seed']})")
        hf = float(num(d, "healthy_fraction", "", default=0.5))
        if not 0 <= hf <= 1:
            raise err(f"'healthy_fraction' must be in [0, 1] (got {hf})")
        kw["healthy_fraction"] = hf
        kw["dtype"] = d.get("dtype", "float64")
        if kw["dtype"] not in ("float64", "float32"):
            raise err(f"'dtype' must be float64 or float32 (got {kw['dtype']!r})")
        kw["chunk"] = num(d, "chunk", "", integer=True, default=0)
        if kw["chunk"] < 0:
            raise err(f"'chunk' must be >= 0 (0: automatic; got {kw['chunk']})")
        src = d.get("sources", {})
        if not isinstance(src, dict):
            raise err("'sources' must be a table of source name = value")
        for k, v in src.items():
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)):
                raise err(f"'sources.{k}' must be a finite number (got {v!r})")
        kw["sources"] = tuple(sorted((str(k), float(v)) for k, v in src.items()))

        f = d.get("faults", {})
        check_keys(f, _FAULTS, "faults")
        params = f.get("parameters", "all")
        if params != "all":
            if not (
                isinstance(params, list) and params and all(isinstance(p, str) for p in params)
            ):
                raise err("'faults.parameters' must be \"all\" or a list of parameter names")
            kw["parameters"] = tuple(params)
        kinds = f.get("kinds", ["abrupt", "drift"])
        if not (isinstance(kinds, list) and kinds and set(kinds) <= {"abrupt", "drift"}):
            raise err(f"'faults.kinds' must be a non-empty list of abrupt/drift (got {kinds!r})")
        kw["kinds"] = tuple(kinds)
        mag = f.get("magnitude", [-0.5, -0.2, 0.2, 0.5])
        if isinstance(mag, list):
            if not mag or not all(isinstance(v, int | float) and math.isfinite(v) for v in mag):
                raise err("'faults.magnitude' list must hold finite numbers")
            if any(v == 0 for v in mag):
                raise err("'faults.magnitude' must not contain 0 (that is a healthy scenario)")
            kw["magnitude"] = tuple(float(v) for v in mag)
        elif isinstance(mag, dict):
            check_keys(mag, {"low", "high", "symmetric"}, "faults.magnitude")
            lo = float(num(mag, "low", "faults.magnitude."))
            hi = float(num(mag, "high", "faults.magnitude."))
            if not lo < hi:
                raise err(f"'faults.magnitude' needs low < high (got {lo}, {hi})")
            kw["magnitude"] = {
                "low": lo,
                "high": hi,
                "symmetric": bool(mag.get("symmetric", False)),
            }
        else:
            raise err("'faults.magnitude' must be a list or a {low, high} table")
        for key in ("onset", "drift_duration"):
            if key in f:
                v = f[key]
                if not (
                    isinstance(v, list)
                    and len(v) == 2
                    and all(isinstance(x, int | float) and math.isfinite(x) for x in v)
                    and v[0] <= v[1]
                ):
                    raise err(f"'faults.{key}' must be [low, high] with low <= high")
                if key == "drift_duration" and v[0] <= 0:
                    raise err(
                        "'faults.drift_duration' must be positive (a drift ends after it starts)"
                    )
                kw[key] = (float(v[0]), float(v[1]))

        nz = d.get("noise", {})
        check_keys(nz, _NOISE, "noise")
        sig = nz.get("sigma", [0.0])
        sig = sig if isinstance(sig, list) else [sig]
        if not sig or not all(isinstance(s, int | float) and math.isfinite(s) for s in sig):
            raise err("'noise.sigma' must be a number or a list of numbers")
        if any(s < 0 for s in sig):
            raise err(f"'noise.sigma' must be >= 0 (got {min(sig)})")
        kw["noise"] = tuple(float(s) for s in sig)

        un = d.get("uncertainty", {})
        check_keys(un, _UNC, "uncertainty")
        kw["uncertainty"] = float(num(un, "relative", "uncertainty.", default=0.0))
        if not 0 <= kw["uncertainty"] < 1:
            raise err(f"'uncertainty.relative' must be in [0, 1) (got {kw['uncertainty']})")
        kw["uncertainty_distribution"] = un.get("distribution", "uniform")
        if kw["uncertainty_distribution"] not in ("uniform", "normal"):
            raise err("'uncertainty.distribution' must be uniform or normal")

        de = d.get("detector", {})
        check_keys(de, _DET, "detector")
        thr = de.get("threshold", "auto")
        if thr != "auto":
            thr = float(num(de, "threshold", "detector.", positive=True))
        kw["threshold"] = thr
        far = float(num(de, "target_false_alarm", "detector.", default=0.01))
        if not 0 < far < 1:
            raise err(f"'detector.target_false_alarm' must be in (0, 1) (got {far})")
        kw["target_false_alarm"] = far
        if "window" in de:
            kw["window"] = float(num(de, "window", "detector."))
            if kw["window"] < 0:
                raise err("'detector.window' must be >= 0")
        kw["form"] = de.get("form", "measured")
        if kw["form"] not in ("measured", "parallel"):
            raise err("'detector.form' must be measured or parallel")
        kw["bias_correction"] = de.get("bias_correction", False)
        if not isinstance(kw["bias_correction"], bool):
            raise err("'detector.bias_correction' must be true or false")
        it = de.get("isolation_thresholds", "auto")
        if it != "auto":
            if not (isinstance(it, list) and all(isinstance(v, int | float) and v > 0 for v in it)):
                raise err(
                    "'detector.isolation_thresholds' must be \"auto\" or a list of "
                    "positive numbers, one per state"
                )
            it = tuple(float(v) for v in it)
        kw["isolation_thresholds"] = it
        kw["isolation_quantile"] = float(num(de, "isolation_quantile", "detector.", default=0.99))
        kw["isolation_margin"] = float(num(de, "isolation_margin", "detector.", default=1.5))
        if not 0 <= kw["isolation_quantile"] <= 1:
            raise err("'detector.isolation_quantile' must be in [0, 1]")
        if kw["isolation_margin"] <= 0:
            raise err("'detector.isolation_margin' must be positive")
        kw["calibration"] = int(num(de, "calibration", "detector.", integer=True, default=256))
        if kw["calibration"] < 1:
            raise err("'detector.calibration' must be at least 1")
        kw["grid"] = int(num(de, "grid", "detector.", integer=True, default=25))

        ex = d.get("examples", [])
        if not (isinstance(ex, list) and all(isinstance(e, str) for e in ex)):
            raise err("'examples' must be a list of fault specs (PARAM=VALUE@T0[:T1])")
        kw["examples"] = tuple(ex)
        return cls(**kw)

    @classmethod
    def from_file(cls, path) -> Study:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise JfdiInputError(f"{path}: no such study file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise JfdiInputError(f"{path}: cannot read study file ({e})") from None
        except tomllib.TOMLDecodeError as e:
            raise JfdiInputError(f"{path}: malformed TOML: {e}") from None
        return cls.from_dict(data, source=str(path), base=path.parent)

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
        d["faults"] = f
        d["noise"] = {"sigma": list(self.noise)}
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
        d["detector"] = det
        if self.examples:
            d["examples"] = list(self.examples)
        if self.sources:
            d["sources"] = dict(self.sources)
        return d

    def to_toml(self) -> str:
        """The study as a TOML study file."""
        return to_toml(self.to_dict())

    def replace(self, **kw) -> Study:
        return dataclasses.replace(self, **kw)


def to_toml(d: dict) -> str:
    """A small TOML writer for the resolved study (scalars, lists, one level of tables)."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(float(v)) if isinstance(v, float) else str(v)
        if isinstance(v, str):
            return json.dumps(v)  # a JSON string is a valid TOML basic string
        if isinstance(v, list | tuple):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{json.dumps(str(k))} = {val(x)}" for k, x in v.items()) + "}"
        raise TypeError(type(v))

    lines, tables = [], []
    for k, v in d.items():
        (tables if isinstance(v, dict) else lines).append((k, v))
    out = [f"{k} = {val(v)}" for k, v in lines]
    for k, t in tables:
        out += ["", f"[{k}]"] + [f"{json.dumps(str(kk))} = {val(vv)}" for kk, vv in t.items()]
    return "\n".join(out) + "\n"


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
    for p in study.parameters or names:
        if (1 + lo) * (1 - spread) <= 0:
            raise JfdiInputError(f"{src}: faults.magnitude {lo} makes parameter {p!r} non-positive")
    onset = study.onset or (0.2 * study.t_end, 0.6 * study.t_end)
    if onset[0] < 0 or onset[1] > study.t_end:
        raise JfdiInputError(f"{src}: faults.onset {list(onset)} outside [0, {study.t_end}]")
    from .._simulate.config import SimConfig
    from .._simulate.single import FaultSpec, check_faults

    try:
        SimConfig.make(study.t_end, study.dt, max_step=study.max_step)
    except JfdiInputError as e:
        raise JfdiInputError(f"{src}: {e}") from None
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
