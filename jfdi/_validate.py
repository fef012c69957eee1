"""One validation layer for every input: model files, study files, CLI flags and the Python
constructors (``BondGraph.add``, ``Study(...)``).

Two levels:

- **Value checks** (``number``, ``integer``, ``boolean``, ``choice``, ``text``, ``name``,
  ``state_name``, ``numbers``, ``choices``, ``names``, ``fault_spec``): one value in, the
  normalised value out (``1`` → ``1.0`` for a number, a list → a tuple), or :class:`Invalid`
  with the problem in words (``must be one of measured, parallel (got 'measurd')``). Strict:
  a boolean is not a number, a float is not a count, a string is not a boolean; numbers are
  finite and bounded (below).
- **Where a value comes from** (:class:`Where`): a file (or ``<study>``) and a section turn
  :class:`Invalid` into one line, ``FILE: [SECTION] FIELD: PROBLEM``, raised as
  :class:`JfdiInputError` (the CLI prints it and exits with status 2). :func:`arg` turns a
  value check into an ``argparse`` type for the CLI flags.

Bounds (documented in the README's formats):

- every number: finite and ``|v| ≤ MAX_ABS`` (10¹⁵⁰), so that squares and products of two
  inputs stay finite in float64 (σ = 10³⁰⁰ would turn every score into NaN);
- positive physical parameters (I, C, R, the TF/GY modulus): ``|v| ≥ MIN_ABS`` (10⁻¹⁵⁰) too,
  so that 1/θ stays finite;
- a float32 study: every number of the study and its model within ``MAX_ABS_FLOAT32`` (10¹⁸),
  parameters and the time step at least ``MIN_ABS_FLOAT32`` (10⁻¹⁸), thresholds (energies,
  only compared) up to float32's largest;
- counts (scenarios, calibration, grid, chunk, faults per scenario) and the work per
  scenario are bounded so that a typo cannot allocate terabytes or hang (``MAX_SCENARIOS``,
  ``MAX_CALIBRATION``, ``MAX_GRID``, ``MAX_CHUNK``, ``MAX_FAULT_COUNT``, ``MAX_PLANT_STEPS``).

Names: elements that carry a parameter, a port or a state (everything but junctions), states,
faulted parameters and source overrides follow one rule, :data:`NAME_RULE`; a class label
joins names with ``|`` and splits them back, so a name never contains one. State names must
not collide with the columns ``jfdi simulate`` writes (:data:`RESERVED_STATE_NAMES`,
:data:`RESERVED_STATE_PREFIXES`).

Nothing heavy is imported here: the CLI uses it before JAX starts.
"""

from __future__ import annotations

import math
import numbers as _numbers
import re
from collections.abc import Callable, Iterable
from typing import Any

from ._errors import JfdiInputError
from ._registry import DIRECTED_FAMILIES, STATISTIC_REGISTRY, STATISTICS

NAME_RULE = "[A-Za-z_][A-Za-z0-9_.]*"
_NAME = re.compile(NAME_RULE)
RESERVED_STATE_NAMES = ("t", "R_d")
RESERVED_STATE_PREFIXES = ("r_", "x_H_", "x_true_", "u_", "y_")

MAX_ABS = 1e150
MIN_ABS = 1e-150
# The same for a float32 study (float32 overflows at 3.4e38: squares of 1e18 stay finite).
MAX_ABS_FLOAT32 = 1e18
MIN_ABS_FLOAT32 = 1e-18
FLOAT32_MAX = 3.4028234663852886e38
MAX_SEED = 2**62
MAX_SCENARIOS = 10_000_000
MAX_CALIBRATION = 1_000_000
MAX_GRID = 1_000
# Lanes per chunk: every lane of a chunk is allocated (and padded to), whatever the study's size.
MAX_CHUNK = 65_536
# Plant steps per scenario (samples × RK4 substeps): 10⁸ is minutes per scenario already.
MAX_PLANT_STEPS = 100_000_000
# Simultaneous faults per scenario (a study's [faults] count): each is a fault slot of the
# kernel, and the isolation decision weighs every set of up to that many classes.
MAX_FAULT_COUNT = 4


class Invalid(ValueError):
    """A value that breaks a rule; the message is the problem (``must be ... (got ...)``)."""


def _got(v: Any) -> str:
    return f"(got {v!r})"


def _is_bool(v: Any) -> bool:
    return isinstance(v, bool) or type(v).__name__ == "bool_"  # numpy booleans too


# -- scalars -------------------------------------------------------------------------------------


def number(
    v: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    nonzero: bool = False,
    tiny: bool = False,
) -> float:
    """A finite real number (not a boolean, not a string) with ``|v| ≤ MAX_ABS``, in the
    given range (``low``/``high``, open ends with ``low_open``/``high_open``); ``nonzero``
    refuses 0, ``tiny`` also refuses ``0 < |v| < MIN_ABS``."""
    if _is_bool(v) or not isinstance(v, _numbers.Real):
        raise Invalid(f"must be a finite number {_got(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise Invalid(f"must be a finite number {_got(v)}")
    if abs(x) > MAX_ABS:
        raise Invalid(f"must be at most {MAX_ABS:g} in magnitude {_got(v)}")
    if low is not None and (x <= low if low_open else x < low):
        if low == 0 and low_open:
            raise Invalid(f"must be positive {_got(v)}")
        raise Invalid(f"must be {'>' if low_open else '>='} {low:g} {_got(v)}")
    if high is not None and (x >= high if high_open else x > high):
        raise Invalid(f"must be {'<' if high_open else '<='} {high:g} {_got(v)}")
    if nonzero and x == 0:
        raise Invalid(f"must be nonzero {_got(v)}")
    if tiny and 0 < abs(x) < MIN_ABS:
        raise Invalid(f"must be at least {MIN_ABS:g} in magnitude {_got(v)}")
    return x


def positive(v: Any) -> float:
    """A number > 0 (and ≤ MAX_ABS)."""
    return number(v, low=0, low_open=True)


def threshold(v: Any) -> float:
    """A finite number > 0 without the ``MAX_ABS`` bound: thresholds are energies (or
    residuals) that scale as squares of the signals and are only compared, never
    multiplied."""
    if _is_bool(v) or not isinstance(v, _numbers.Real) or not math.isfinite(float(v)):
        raise Invalid(f"must be a finite number {_got(v)}")
    if float(v) <= 0:
        raise Invalid(f"must be positive {_got(v)}")
    return float(v)


def integer(v: Any, *, low: int | None = None, high: int | None = None) -> int:
    """A whole number given as an integer (``1.0`` is refused: a float is not a count; a
    boolean is not a number), in ``[low, high]``."""
    if _is_bool(v) or not isinstance(v, _numbers.Integral):
        raise Invalid(f"must be an integer {_got(v)}")
    n = int(v)
    if low is not None and n < low:
        raise Invalid(("must be positive " if low == 1 else f"must be >= {low} ") + _got(v))
    if high is not None and n > high:
        raise Invalid(f"must be at most {high:,} {_got(v)}".replace(",", " "))
    return n


def fault_count(v: Any) -> tuple[tuple[int, float], ...]:
    """How many simultaneous faults a faulty scenario has: a count (``2``), a list of counts
    drawn uniformly (``[1, 2]``) or a table count = probability (``{1 = 0.7, 2 = 0.3}``,
    summing to 1); each count an integer in [1, ``MAX_FAULT_COUNT``]. Returns the sorted
    (count, probability) pairs (which it also accepts)."""

    def one(c, what=""):
        if isinstance(c, str):
            if not re.fullmatch(r"[0-9]+", c):
                raise Invalid(f"{what} must be an integer (got {c!r})".strip())
            c = int(c)
        try:
            return integer(c, low=1, high=MAX_FAULT_COUNT)
        except Invalid as e:
            raise Invalid(f"{what} {e}".strip()) from None

    if isinstance(v, dict) or (
        isinstance(v, list | tuple) and v and all(isinstance(x, list | tuple) for x in v)
    ):
        pairs = list(v.items()) if isinstance(v, dict) else list(v)
        if not pairs:
            raise Invalid("must list at least one count")
        out: dict[int, float] = {}
        for item in pairs:
            if len(item) != 2:
                raise Invalid(f"must be a table of count = probability {_got(v)}")
            c = one(item[0], "count")
            if c in out:
                raise Invalid(f"lists count {c} twice")
            try:
                out[c] = number(item[1], low=0, high=1, low_open=True)
            except Invalid as e:
                raise Invalid(f"probability of {c} {e}") from None
        total = math.fsum(out.values())
        if abs(total - 1) > 1e-9:
            raise Invalid(f"probabilities must sum to 1 (got {total:g})")
        return tuple(sorted(out.items()))
    if isinstance(v, list | tuple):
        if not v:
            raise Invalid(
                "must be a count, a non-empty list of counts or a table count = probability"
            )
        counts = []
        for i, c in enumerate(v):
            c = one(c, f"item {i + 1}:")
            if c in counts:
                raise Invalid(f"lists {c} twice (a duplicate would weight the draws)")
            counts.append(c)
        return tuple((c, 1 / len(counts)) for c in sorted(counts))
    if _is_bool(v) or not isinstance(v, _numbers.Integral):
        raise Invalid(
            "must be a count, a non-empty list of counts or a table count = probability " + _got(v)
        )
    return ((one(v), 1.0),)


def boolean(v: Any) -> bool:
    """``true`` or ``false`` (not ``0``, not ``"false"``)."""
    if not _is_bool(v):
        raise Invalid(f"must be true or false {_got(v)}")
    return bool(v)


def text(v: Any, *, nonempty: bool = False) -> str:
    if not isinstance(v, str):
        raise Invalid(f"must be a string {_got(v)}")
    if nonempty and not v:
        raise Invalid("must be a non-empty string")
    return v


def choice(v: Any, allowed: Iterable[str]) -> str:
    """One of the ``allowed`` strings; the error names them."""
    allowed = tuple(allowed)
    if not isinstance(v, str) or v not in allowed:
        raise Invalid(f"must be one of {', '.join(allowed)} {_got(v)}")
    return v


def name(v: Any) -> str:
    """A name following :data:`NAME_RULE` (elements, parameters, sources, states)."""
    if not isinstance(v, str) or not _NAME.fullmatch(v):
        raise Invalid(
            f"must be a name matching {NAME_RULE} (an ASCII identifier, dots allowed) {_got(v)}"
        )
    return v


def state_name(v: Any) -> str:
    """A :func:`name` that is none of the columns ``jfdi simulate`` generates."""
    name(v)
    if v in RESERVED_STATE_NAMES or v.startswith(RESERVED_STATE_PREFIXES):
        raise Invalid(
            f"{v!r} is reserved: jfdi simulate writes the columns "
            f"{', '.join(RESERVED_STATE_NAMES)} and "
            f"{', '.join(p + '*' for p in RESERVED_STATE_PREFIXES)}; choose another state name"
        )
    return v


# -- lists ---------------------------------------------------------------------------------------


def _items(v: Any, check: Callable[[Any], Any], *, length, nonempty, unique, what) -> tuple:
    if not isinstance(v, list | tuple):
        raise Invalid(f"must be a list of {what} {_got(v)}")
    if length is not None and len(v) != length:
        raise Invalid(f"must be a list of {length} {what} {_got(v)}")
    if nonempty and not v:
        raise Invalid(f"must be a non-empty list of {what}")
    out = []
    for i, x in enumerate(v):
        try:
            out.append(check(x))
        except Invalid as e:
            raise Invalid(f"item {i + 1}: {e}") from None
    if unique:
        seen = set()
        for x in out:
            if x in seen:
                raise Invalid(f"lists {x!r} twice (a duplicate would weight the draws)")
            seen.add(x)
    return tuple(out)


def numbers(
    v: Any, *, length: int | None = None, nonempty: bool = True, unique: bool = False, **kw
) -> tuple[float, ...]:
    """A list of :func:`number` (each with the ranges of ``kw``), as a tuple of floats."""

    def one(x):
        return number(x, **kw)

    return _items(v, one, length=length, nonempty=nonempty, unique=unique, what="numbers")


def thresholds(v: Any) -> tuple[float, ...]:
    """A list of :func:`threshold`, as a tuple of floats."""
    return _items(v, threshold, length=None, nonempty=True, unique=False, what="numbers")


def sigmas(v: Any) -> tuple[float, ...]:
    """A noise σ: one non-negative number, or a list of them (one per state), as a tuple."""

    def one(x):
        return number(x, low=0)

    if isinstance(v, list | tuple):
        return _items(v, one, length=None, nonempty=True, unique=False, what="numbers")
    return (one(v),)


def choices(v: Any, allowed: Iterable[str], *, unique: bool = True) -> tuple[str, ...]:
    allowed = tuple(allowed)

    def one(x):
        return choice(x, allowed)

    return _items(v, one, length=None, nonempty=True, unique=unique, what="strings")


def names(v: Any, *, unique: bool = True) -> tuple[str, ...]:
    return _items(v, name, length=None, nonempty=True, unique=unique, what="names")


def strings(v: Any) -> tuple[str, ...]:
    return _items(v, text, length=None, nonempty=False, unique=False, what="strings")


def interval(v: Any, **kw) -> tuple[float, float]:
    """``[low, high]`` with ``low <= high``, each a :func:`number` with the ranges of ``kw``."""
    lo, hi = numbers(v, length=2, **kw)
    if lo > hi:
        raise Invalid(f"must be [low, high] with low <= high {_got(v)}")
    return lo, hi


# -- fault specs ---------------------------------------------------------------------------------

FAULT_FORMAT = "PARAM=VALUE@T0 (abrupt) or PARAM=VALUE@T0:T1 (drift)"
_FAULT = re.compile(r"\s*([^=\s]*)\s*=\s*([^@]+)@([^:]+)(?::(.+))?\s*")


def _spec_numbers(groups) -> list:
    """VALUE, T0 and T1 of a fault spec (``None`` where absent), each a checked number."""
    out = []
    for label, s in zip(("VALUE", "T0", "T1"), groups, strict=True):
        if s is None:
            out.append(None)
            continue
        try:
            x = float(s)
        except ValueError:
            raise Invalid(f"VALUE, T0 and T1 must be numbers ({label} got {s.strip()!r})") from None
        try:
            out.append(number(x))
        except Invalid as e:
            raise Invalid(f"{label} {e}") from None
    return out


def fault_spec(v: Any) -> tuple[str, float, float, float | None]:
    """``PARAM=VALUE@T0`` or ``PARAM=VALUE@T0:T1`` → (param, value, t0, t1 or None); PARAM a
    :func:`name`, the numbers finite and bounded."""
    if not isinstance(v, str):
        raise Invalid(f"must be a fault spec {FAULT_FORMAT} {_got(v)}")
    m = _FAULT.fullmatch(v)
    if not m:
        raise Invalid(f"expected {FAULT_FORMAT} {_got(v)}")
    try:
        param = name(m.group(1))
    except Invalid as e:
        raise Invalid(f"PARAM {e}") from None
    out = _spec_numbers(m.group(2, 3, 4))
    return param, out[0], out[1], out[2]


# Sensor and actuator fault modes (the vocabulary's, jfdi._scenario.faults): which take a
# value, which have a drift form.
CHANNEL_MODES = ("bias", "gain", "stuck", "noise", "offset")
CHANNEL_FAULT_FORMAT = "NAME:MODE=VALUE@T0, NAME:MODE=VALUE@T0:T1 or NAME:stuck@T0"
_CHANNEL_FAULT = re.compile(
    r"\s*([^=:@\s]*)\s*:\s*([A-Za-z_]*)\s*(?:=\s*([^@]+))?@([^:]+)(?::(.+))?\s*"
)


def any_fault_spec(v: Any) -> tuple[str, str, float, float, float | None]:
    """A parametric spec (:func:`fault_spec`) or a sensor/actuator spec
    ``NAME:MODE=VALUE@T0[:T1]`` / ``NAME:stuck@T0`` → (name, mode, value, t0, t1 or None),
    mode ``"parameter"`` for the first form; ``stuck`` takes no value and has no drift form."""
    if not (isinstance(v, str) and ":" in v.split("@", 1)[0]):
        param, value, t0, t1 = fault_spec(v)
        return param, "parameter", value, t0, t1
    m = _CHANNEL_FAULT.fullmatch(v)
    if not m:
        raise Invalid(f"expected {CHANNEL_FAULT_FORMAT} {_got(v)}")
    try:
        nm = name(m.group(1))
    except Invalid as e:
        raise Invalid(f"NAME {e}") from None
    mode = m.group(2)
    if mode not in CHANNEL_MODES:
        raise Invalid(f"unknown mode {mode!r} (modes: {', '.join(CHANNEL_MODES)})")
    if mode == "stuck" and m.group(3) is not None:
        raise Invalid("stuck takes no value (NAME:stuck@T0)")
    if mode == "stuck" and m.group(5) is not None:
        raise Invalid("stuck has no drift form (NAME:stuck@T0)")
    if mode != "stuck" and m.group(3) is None:
        raise Invalid(f"mode {mode} needs a value (NAME:{mode}=VALUE@T0[:T1])")
    out = _spec_numbers(m.group(3, 4, 5))
    return nm, mode, 0.0 if out[0] is None else out[0], out[1], out[2]


# -- residual statistics ---------------------------------------------------------------------

DEFAULT_DETECT = ("energy",)  # the families whose alarms count when a study names none
DEFAULT_DRIFT = 0.5


def statistic_settings(
    where: Where, table: dict, dt: float, t_end: float, family: str | None = None
) -> dict:
    """The statistic keys of a ``[detector.FAMILY]`` table (``where`` names file and section;
    its other keys are the caller's): ``statistic``, one of :data:`STATISTICS` (default
    ``"max"``); ``window`` (s), the moving mean's, required by ``"mean"``: > 0, at least one
    sample ``dt`` and at most ``t_end``; ``drift``, CUSUM's allowance per sample in units of
    the healthy spread, ≥ 0 (default :data:`DEFAULT_DRIFT`); ``"directed"`` (the ARR family
    only: ``family``) needs ``parameter`` (a name) and ``magnitude`` (the designed fault's
    relative size, θ·(1 + magnitude): finite, ≠ 0, > −1), which no other statistic takes.
    Returns ``{"statistic", "window", "drift", "parameter", "magnitude"}`` (``None`` where
    not given)."""
    stat = where.check("statistic", table.get("statistic", "max"), choice, STATISTICS)
    designed = _designed_fault(where, table, stat, family)
    window = table.get("window")
    if window is not None:
        window = where.check("window", window, positive)
        if window < dt * (1 - 1e-9):
            raise where.error("window", f"must be at least one sample, dt = {dt} {_got(window)}")
        if window > t_end:
            raise where.error("window", f"must be at most t_end = {t_end} {_got(window)}")
    elif STATISTIC_REGISTRY[stat].window:
        raise where.error(None, "missing 'window' (the moving mean's, in seconds)")
    drift = where.check("drift", table.get("drift", DEFAULT_DRIFT), number, low=0)
    return {"statistic": stat, "window": window, "drift": drift, **designed}


def _designed_fault(where: Where, table: dict, stat: str, family: str | None) -> dict:
    """``parameter`` and ``magnitude`` of a ``"directed"`` statistic (else both absent)."""
    given = [k for k in ("parameter", "magnitude") if table.get(k) is not None]
    if not STATISTIC_REGISTRY[stat].designed:
        if given:
            raise where.error(given[0], 'is only for statistic = "directed"')
        return {"parameter": None, "magnitude": None}
    if family is not None and family not in DIRECTED_FAMILIES:
        raise where.error(
            "statistic", f'"directed" is for the {", ".join(DIRECTED_FAMILIES)} family only'
        )
    for k in ("parameter", "magnitude"):
        if k not in given:
            raise where.error(
                None, f"missing {k!r} (the fault a directed statistic is designed for)"
            )
    parameter = where.check("parameter", table["parameter"], name)
    magnitude = where.check("magnitude", table["magnitude"], number, low=-1.0)
    if magnitude in (0.0, -1.0):
        raise where.error("magnitude", f"must be > -1 and not 0 {_got(magnitude)}")
    return {"parameter": parameter, "magnitude": magnitude}


# -- where a value comes from ---------------------------------------------------------------------


def window(w: float, dt: float, t_end: float, *, dt_name: str = "dt", t_end_name: str = "t_end"):
    """The state residuals' restart window (s): 0 (never restart) or in [dt, t_end]; a
    window shorter than one sample would silently mean "never". Returns it."""
    if 0 < w < dt:
        raise Invalid(f"must be 0 (no restart) or at least {dt_name} = {dt} {_got(w)}")
    if w > t_end:
        raise Invalid(f"must be at most {t_end_name} = {t_end}, or 0 for no restart {_got(w)}")
    return w


class Where:
    """A place values come from: ``source`` (a file, ``<study>``, ``<bond graph 'x'>``) and a
    ``section`` (``"[detector]"``, ``"element 'R1':"``, or ``""`` for the top level). Turns a
    value check's :class:`Invalid` into the one-line :class:`JfdiInputError`
    ``SOURCE: SECTION FIELD: PROBLEM``."""

    def __init__(self, source: str, section: str = "", error=JfdiInputError):
        self.source = source
        self.section = section
        self.error_class = error

    def sub(self, section: str) -> Where:
        return Where(self.source, section, self.error_class)

    def error(self, field: str | None, problem: str) -> JfdiInputError:
        parts = [p for p in (self.section, f"{field}:" if field else "") if p]
        return self.error_class(f"{self.source}: {' '.join(parts + [problem])}")

    def check(self, field: str, v: Any, check: Callable[..., Any], *args, **kw) -> Any:
        """``check(v, *args, **kw)``, or the one-line error naming ``field``."""
        try:
            return check(v, *args, **kw)
        except Invalid as e:
            raise self.error(field, str(e)) from None

    def table(self, v: Any, allowed: Iterable[str], field: str | None = None) -> dict:
        """``v`` as a table whose keys are all among ``allowed`` (the error names them)."""
        if not isinstance(v, dict):
            raise self.error(field, f"must be a table {_got(v)}")
        allowed = tuple(allowed)
        for k in v:
            if k not in allowed:
                where = f" in {self.section}" if self.section.startswith("[") else ""
                problem = f"unknown key {k!r}{where} (allowed: {', '.join(sorted(allowed))})"
                raise (self.sub("") if where else self).error(field, problem)
        return v


def arg(check: Callable[..., Any], convert: Callable[[str], Any] = float, **kw):
    """A value check as an ``argparse`` type: the flag's text through ``convert`` (``float``
    or ``int``), then ``check``; a bad value is argparse's one-line error (exit status 2)."""
    import argparse

    def parse(s: str):
        try:
            v = convert(s)
        except ValueError:
            kind = "an integer" if convert is int else "a number"
            raise argparse.ArgumentTypeError(f"must be {kind} (got {s!r})") from None
        try:
            return check(v, **kw)
        except Invalid as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    parse.__name__ = getattr(check, "__name__", "value")
    return parse
