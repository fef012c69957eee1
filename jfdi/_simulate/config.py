"""Settings of a simulation: the time grid and plant integrator, and the detector (their
shared defaults: ``defaults.py``)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._errors import JfdiInputError

PLANTS = ("rk4", "diffrax")
FORMS = ("measured", "parallel")
QUADRATURES = ("auto", "corrected", "trapezoid")
DTYPES = ("float64", "float32")  # the study file's order (README, its messages)


def _choice(owner: str, name: str, value, allowed: tuple) -> None:
    if not (isinstance(value, str) and value in allowed):
        raise JfdiInputError(f"{owner}.{name}: unknown {value!r} (allowed: {', '.join(allowed)})")


def _is_bool(value) -> bool:
    # A boolean is not a number: True would run as 1. Arrays (also traced ones) by dtype.
    return isinstance(value, bool | np.bool_) or getattr(value, "dtype", None) == np.bool_


def _number(owner: str, name: str, value, *, positive: bool = False) -> None:
    ok = (
        not _is_bool(value)
        and isinstance(value, int | float | np.integer | np.floating)
        and math.isfinite(value)
        and (value > 0 or not positive)
    )
    if not ok:
        what = "a positive finite number" if positive else "a finite number"
        raise JfdiInputError(f"{owner}.{name} must be {what} (got {value!r})")


def _count(owner: str, name: str, value, minimum: int) -> None:
    if _is_bool(value) or not isinstance(value, int | np.integer) or value < minimum:
        raise JfdiInputError(f"{owner}.{name} must be a whole number >= {minimum} (got {value!r})")


def _window(value):
    """``Detector.window`` as an int (a NumPy integer too: static either way) or an array
    (data); anything else is left for the check to name."""
    if isinstance(value, np.integer) and not _is_bool(value):
        return int(value)
    return value


def _flag(owner: str, name: str, value) -> None:
    if not isinstance(value, bool | np.bool_):
        raise JfdiInputError(f"{owner}.{name} must be true or false (got {value!r})")


class SimConfig(eqx.Module):
    """Time grid and plant integrator (all static: they shape the compiled loop).

    - ``t_end``, ``dt``: the horizon and the sample period (s).
    - ``substeps``: RK4 steps per sample interval for the plant (intervals that contain a
      fault or source-jump instant are split there instead, so nothing is smeared across a
      step).
    - ``plant``: ``"rk4"`` (fused fixed-step RK4, the study engine's) or ``"diffrax"``
      (adaptive Tsit5 with the fault instants as jump times; the plant is solved first and
      then sampled).
    - ``noise``: whether noise is generated at all (σ = 0 everywhere → ``False``).
    - ``process``: whether the plant gets process noise (the scenarios' ``process`` σ; off
      by default, and then the compiled loop has none of it); the RK4 plant only.
    - ``dtype``: ``"float64"`` or ``"float32"``.
    - ``rtol``, ``atol``: the adaptive plant's tolerances.
    """

    t_end: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    substeps: int = eqx.field(static=True, default=1)
    plant: str = eqx.field(static=True, default="rk4")
    noise: bool = eqx.field(static=True, default=True)
    dtype: str = eqx.field(static=True, default="float64")
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-12)
    process: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        _number("SimConfig", "t_end", self.t_end, positive=True)
        _number("SimConfig", "dt", self.dt, positive=True)
        _count("SimConfig", "substeps", self.substeps, 1)
        _choice("SimConfig", "plant", self.plant, PLANTS)
        _flag("SimConfig", "noise", self.noise)
        # SimConfig's message has always listed them sorted (float32, float64).
        _choice("SimConfig", "dtype", self.dtype, tuple(sorted(DTYPES)))
        _number("SimConfig", "rtol", self.rtol, positive=True)
        _number("SimConfig", "atol", self.atol, positive=True)
        _flag("SimConfig", "process", self.process)
        if self.process and self.plant != "rk4":
            raise JfdiInputError(
                f"SimConfig.process: the {self.plant} plant has no process noise (use plant 'rk4')"
            )

    @property
    def n_steps(self) -> int:
        return int(round(self.t_end / self.dt))

    @staticmethod
    def make(t_end: float, dt: float, *, max_step: float | None = None, **kw) -> SimConfig:
        """Validated config; ``max_step`` (default dt) sets ``substeps = ceil(dt/max_step)``."""
        for name, v in (("t_end", t_end), ("dt", dt)):
            if _is_bool(v) or not (isinstance(v, int | float) and math.isfinite(v)):
                raise JfdiInputError(f"{name} must be a finite number (got {v!r})")
        if max_step is not None:
            _number("SimConfig", "max_step", max_step, positive=True)
        if dt <= 0:
            raise JfdiInputError(f"dt must be positive (got {dt})")
        if t_end <= 0:
            raise JfdiInputError(f"the horizon must be positive (got {t_end})")
        if dt > t_end:
            raise JfdiInputError(f"dt ({dt}) must not exceed the horizon ({t_end})")
        n = t_end / dt
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise JfdiInputError(f"the horizon {t_end} is not a whole number of dt = {dt}")
        substeps = kw.pop("substeps", None)
        if substeps is None:
            substeps = 1 if max_step is None else max(1, math.ceil(dt / max_step - 1e-9))
        _count("SimConfig", "substeps", substeps, 1)
        return SimConfig(float(t_end), float(dt), int(substeps), **kw)


class Detector(eqx.Module):
    """Detector settings.

    - ``threshold``: alarm when |R_d| exceeds it (J).
    - ``grid``: extra thresholds whose first crossing times are recorded too (threshold
      sweeps without re-simulating).
    - ``window``: restart period of the state residuals in samples (0: never): an int, which
      the compiled loop holds, or an integer array, data (``jfdi detect``: records of any
      length, whose default window is a tenth of each, share one program).
    - ``form``: ``"measured"`` (nominal vector field on the measured state, the form under
      which a single fault shows exactly its signature) or ``"parallel"`` (free-running
      nominal model driven by the measured inputs; faults spread through the coupling).
    - ``bias_correction``: remove the mean dissipated-power bias that measurement noise adds.
    - ``quadrature``: ``"trapezoid"``, ``"corrected"`` (with the Euler–Maclaurin end
      correction, fourth order for smooth signals, at the cost of a few extra operations per
      sample; see ``jfdi._residuals.quadrature``) or ``"auto"`` (corrected in float64; the
      plain trapezoid in float32, where the correction's gain is below the rounding floor).
    - ``families``: residual families reduced side by side (``FamilyDetector`` of
      ``jfdi._detect.families``; default none: only the monitor's max|R_d|).
    """

    threshold: Float[Array, ""]
    grid: Float[Array, " grid"]
    window: int | Int[Array, ""] = eqx.field(default=0, converter=_window)
    form: str = eqx.field(static=True, default="measured")
    bias_correction: bool = eqx.field(static=True, default=False)
    quadrature: str = eqx.field(static=True, default="auto")
    families: tuple = ()
    # Families whose residuals run beyond those that always do (``Family.always``) and those
    # ``families`` reduce: a recorded rule's, whose statistics are taken afterwards.
    residuals: tuple = eqx.field(static=True, default=())
    # The families' part settings (``[detector.NAME]`` options, ``Family.options``):
    # ``((family, ((key, σ array), ...)), ...)``, read by their parts (``PartContext.options``).
    # The σ are arrays, arguments of the compiled program: a new tuning compiles nothing.
    options: tuple = ()

    def __check_init__(self):
        for name in ("threshold", "grid"):
            if _is_bool(getattr(self, name)):
                raise JfdiInputError(f"Detector.{name} must be a number, not a boolean")
        if isinstance(self.window, int) or not hasattr(self.window, "shape"):
            _count("Detector", "window", self.window, 0)
        elif not (
            self.window.shape == ()
            and jnp.issubdtype(self.window.dtype, jnp.integer)
            and (isinstance(self.window, jax.core.Tracer) or int(self.window) >= 0)
        ):
            raise JfdiInputError(
                f"Detector.window must be a whole number >= 0 (got {self.window!r})"
            )
        _choice("Detector", "form", self.form, FORMS)
        _flag("Detector", "bias_correction", self.bias_correction)
        _choice("Detector", "quadrature", self.quadrature, QUADRATURES)
        _options(self.options)


def _options(options) -> None:
    """``Detector.options``: ``((family, ((key, σ), ...)), ...)`` with each family's own keys
    (``Family.options``)."""
    from .._registry import REGISTRY

    def pairs(x):
        return isinstance(x, tuple) and all(isinstance(e, tuple) and len(e) == 2 for e in x)

    ok = pairs(options) and all(
        f in REGISTRY and pairs(given) and all(k in REGISTRY[f].options for k, _ in given)
        for f, given in options
    )
    if not ok:
        raise JfdiInputError(
            "Detector.options must be ((family, ((key, sigma), ...)), ...) with a family's own "
            f"option keys (got {options!r})"
        )
