"""Identification on a recording: the fit window around the alarm, the weights from the noise
estimate, and each candidate's :class:`Estimate` (see :mod:`jfdi._identify.fit` for the
method).

**Windows.** Onsets are searched on the samples of [alarm − onset window, alarm] (default
onset window: a tenth of the record, at least 20 samples; without an alarm, the whole record).
The fit starts ``PAD`` samples before the earliest onset (so some healthy samples pin the
initial state) and ends ``fit_window`` seconds after the alarm (default: the end of the
record, at most ``MAX_FIT_SAMPLES`` samples after the alarm).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .._errors import JfdiInputError
from .._host import device_array
from .._registry import CHANNEL_TARGETS, TARGET_REGISTRY, target_names
from .._replay.inputs import RecordedInputs
from .._replay.noise import lead_sigma
from .._replay.padding import padded_length
from .._replay.recording import Recording
from .._scenario.faults import Mode
from .._simulate.defaults import default_max_step, default_window
from . import fit as F

PAD = 10  # samples before the earliest onset
MIN_ONSET_SAMPLES = 20
MAX_FIT_SAMPLES = 20_000  # the default fit window: to the end, at most this many samples


def channel_candidate(model, name: str) -> tuple[int, int, int] | None:
    """``(target, index, mode)`` of a sensor or actuator candidate ``NAME:MODE`` (``None``
    for a parameter name); a one-line error for a name or mode the model does not have."""
    if ":" not in name:
        return None
    what, _, mode = name.partition(":")
    pools = {t: target_names(t, model) for t in CHANNEL_TARGETS}
    hit = next((t for t, names in pools.items() if what in names), None)
    if hit is None:
        have = "; ".join(
            f"{TARGET_REGISTRY[t].words}: {', '.join(names)}" for t, names in pools.items()
        )
        raise JfdiInputError(
            f"identification: {name!r}: no sensor or source {what!r} in model {model.name!r} "
            f"({have})"
        )
    target, index = TARGET_REGISTRY[hit].code, pools[hit].index(what)
    modes = TARGET_REGISTRY[hit].identified
    if mode not in modes:
        raise JfdiInputError(
            f"identification: {name!r}: mode {mode!r} is not fitted (modes: {', '.join(modes)})"
        )
    return target, index, int(Mode[mode.upper()])


def all_channel_rows(model) -> list[tuple[int, int, int]]:
    """:func:`channel_candidate` of every sensor and actuator candidate of ``model``: each
    sensor in the fitted sensor modes, then each source in the fitted actuator modes."""
    names = [
        f"{n}:{m}"
        for t in CHANNEL_TARGETS
        for n in target_names(t, model)
        for m in TARGET_REGISTRY[t].identified
    ]
    return [channel_candidate(model, n) for n in names]


@dataclasses.dataclass(frozen=True)
class Estimate:
    """One candidate's identified fault.

    - ``parameter``, ``nominal``: the candidate and its nominal value.
    - ``value``, ``sd``, ``ci95``: the fitted faulty value, its standard deviation and 95 %
      interval (value ± 1.96·sd; ``None`` where the covariance is singular).
    - ``onset`` (s, the data's time) and ``onset_resolution`` (s: one sample); ``onset_at_edge``:
      the best onset is the earliest searched (the true one may lie before the search range).
    - ``cost``: Σ r², the residuals in units of each channel's noise σ̂ (floored);
      ``reduced_cost``: cost / (n − p), ≈ 1 when an abrupt fault of this parameter explains
      the record to its noise (≫ 1: another parameter, a drift, or an unmodelled effect).
    - ``converged``: the final Gauss–Newton step was negligible.
    - ``window``, ``onset_range``: the fitted span and the onsets searched (s); ``samples``:
      the fitted samples; ``initial_state``: the fitted state at the window's start;
      ``prediction``: the fitted model's channels over the window (channel, sample).
    """

    parameter: str
    nominal: float
    value: float
    sd: float
    ci95: tuple[float, float] | None
    onset: float
    onset_resolution: float
    onset_at_edge: bool
    cost: float
    reduced_cost: float
    converged: bool
    window: tuple[float, float]
    onset_range: tuple[float, float]
    samples: int
    initial_state: tuple[float, ...]
    prediction: np.ndarray = dataclasses.field(repr=False, compare=False)

    def to_json(self) -> dict:
        def num(v):
            return float(v) if v is not None and math.isfinite(v) else None

        return {
            "value": num(self.value),
            "ci95": None if self.ci95 is None else [num(self.ci95[0]), num(self.ci95[1])],
            "sd": num(self.sd),
            "nominal": num(self.nominal),
            "onset": num(self.onset),
            "onset_resolution": num(self.onset_resolution),
            "onset_at_edge": self.onset_at_edge,
            "cost": num(self.cost),
            "reduced_cost": num(self.reduced_cost),
            "converged": self.converged,
            "window": [num(self.window[0]), num(self.window[1])],
            "onset_range": [num(self.onset_range[0]), num(self.onset_range[1])],
            "samples": self.samples,
        }


def substeps(dt: float) -> int:
    """RK4 steps per sample: the simulation's rule (step ≤ min(dt, 1 ms))."""
    return max(1, math.ceil(dt / default_max_step(dt) - 1e-9))


def weights(rec: Recording, sigma) -> np.ndarray:
    """1/σ̂ per channel, σ̂ floored at ``WEIGHT_FLOOR`` × the channel's RMS."""
    ch = rec.channels
    rms = np.sqrt(np.mean(ch**2, axis=1))
    rms = np.where(rms > 0, rms, 1.0)
    return 1.0 / np.maximum(np.asarray(sigma, float), F.WEIGHT_FLOOR * rms)


def spans(rec: Recording, alarm, onset_window, fit_window) -> tuple[int, int, int, int]:
    """(window start, earliest onset, latest onset, window end) as sample indices."""
    last = rec.n_samples - 1
    for name, v in (("onset_window", onset_window), ("fit_window", fit_window)):
        if v is not None and not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise JfdiInputError(f"identification: {name} must be a positive number (got {v!r})")
    if alarm is None:
        lo, hi, end = 0, max(0, last - 1), last
    else:
        a = int(np.clip(round((float(alarm) - rec.t[0]) / rec.dt), 0, last))
        w = default_window(rec.horizon) if onset_window is None else onset_window
        lo, hi = max(0, a - max(MIN_ONSET_SAMPLES, round(w / rec.dt))), a
        after = MAX_FIT_SAMPLES if fit_window is None else max(1, round(fit_window / rec.dt))
        end = min(last, a + after)
    return max(0, lo - PAD), lo, hi, max(end, hi)


def window_of(
    model, rec: Recording, start: int, end: int, sigma, x0=None, channels=None
) -> F.Window:
    """The :class:`~jfdi._identify.fit.Window` of samples start..end of ``rec``;
    ``channels``: its sensor and actuator candidates' rows (``Window.channels``)."""
    shifted = RecordedInputs.of(model, rec, x0).shifted(start * rec.dt)
    meas = rec.channels[:, start : end + 1]
    n = model.n_states
    x_start = None
    if rec.sensed:
        states = rebuilt_states(model, meas)
        x_start = device_array(states[:, 0])
    else:
        states = meas[:n]
    scale = np.max(np.abs(states), axis=1) if n else np.zeros(0)
    scale = np.where(scale > 0, scale, 1.0)
    size = padded_length(meas.shape[1])
    mask = np.zeros(size)
    mask[: meas.shape[1]] = 1.0
    meas = np.pad(meas, ((0, 0), (0, size - meas.shape[1])))
    return F.Window(
        shifted,
        device_array(meas),
        device_array(weights(rec, sigma)),
        device_array(mask),
        device_array(scale),
        float(rec.dt),
        substeps(rec.dt),
        rec.sensed,
        x_start,
        None if channels is None else device_array(channels, np.int32),
    )


def rebuilt_states(model, readings) -> np.ndarray:
    """(state, sample): the states a sensed model's ``readings`` (detector, sample) rebuild
    with its nominal parameters; a state no reading determines stays at its initial value."""
    rebuilt = model.reconstruct_lanes([jnp.asarray(r) for r in readings], model.params)
    x0 = np.asarray(model.x0, float)
    m = readings.shape[1]
    return np.stack(
        [np.full(m, x0[i]) if v is None else np.asarray(v, float) for i, v in enumerate(rebuilt)]
    )


def identify_recording(
    model,
    rec: Recording,
    candidates,
    *,
    alarm: float | None = None,
    onset_window: float | None = None,
    fit_window: float | None = None,
    sigma=None,
    grid: int = F.GRID,
    max_steps: int = F.MAX_STEPS,
) -> list[Estimate]:
    """Fit each candidate's abrupt fault to ``rec``; estimates ordered by cost. A candidate
    is a parameter name, or a sensor's or source's ``NAME:MODE`` (sensor ``bias`` (absolute)
    or ``gain`` (relative); source ``gain`` or ``offset``), whose fitted value is the
    fault's size (nominal 0).

    - ``alarm``: the alarm time (s, the data's time); ``None``: search the whole record.
    - ``onset_window``, ``fit_window``: see the module; ``sigma``: noise σ per channel
      (default: :func:`~jfdi._replay.noise.lead_sigma` of the record).
    - ``grid``, ``max_steps``: onsets per profile level, Levenberg–Marquardt steps per fit.
    """
    names = model.parameter_names
    candidates = list(candidates)
    # Every channel candidate the model has, whichever are asked for: the fit's program then
    # depends on the model and the window's length only, so one compile serves every
    # candidate set (another log's class, an identify() of one parameter).
    rows = all_channel_rows(model)
    index = []
    for c in candidates:
        row = channel_candidate(model, c)
        if row is not None:
            index.append(len(names) + rows.index(row))
        elif c in names:
            index.append(names.index(c))
        else:
            raise JfdiInputError(
                f"identification: unknown parameter {c!r} (model {model.name!r} has "
                f"{', '.join(names)}; a sensor or actuator fault is NAME:MODE)"
            )
    for name, v, low in (("grid", grid, 2), ("max_steps", max_steps, 1)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
            raise JfdiInputError(f"identification: {name} must be a whole number >= {low}")
    if not candidates:
        return []
    sigma = lead_sigma(rec.channels) if sigma is None else np.asarray(sigma, float)
    start, lo, hi, end = spans(rec, alarm, onset_window, fit_window)
    w = window_of(model, rec, start, end, sigma, channels=rows or None)
    label = dict(zip(index, candidates, strict=True))
    fits = F.profile(
        w,
        index,
        lo - start,
        hi - start,
        grid=grid,
        max_steps=max_steps,
    )
    t = rec.t
    out = []
    for p in fits:
        name = label[p.index]
        nominal = float(model.params[name]) if p.index < len(names) else 0.0
        unit = nominal if p.index < len(names) else 1.0
        var = float(p.fit.cov[0, 0])
        sd = abs(unit) * math.sqrt(var) if math.isfinite(var) and var >= 0 else math.nan
        value = float(p.fit.y[0] * unit)
        ci = (value - F.Z95 * sd, value + F.Z95 * sd) if math.isfinite(sd) else None
        x0 = tuple(float(v) for v in p.fit.y[1:] * np.asarray(w.scale))
        pred = np.asarray(p.fit.pred)[:, : end - start + 1]
        out.append(
            Estimate(
                name,
                nominal,
                value,
                sd,
                ci,
                float(t[start + p.onset]),
                float(rec.dt),
                p.onset + start == lo and lo > 0,
                float(p.fit.cost),
                float(p.fit.cost)
                / max(1, (end - start + 1) * rec.channels.shape[0] - p.fit.y.size),
                bool(p.fit.converged),
                (float(t[start]), float(t[end])),
                (float(t[lo]), float(t[hi])),
                end - start + 1,
                x0,
                pred,
            )
        )
    return out


def fitted_channels(rec: Recording, est: Estimate) -> dict:
    """The channels ``est`` predicts over its window: ``{"t", "channels" (channel, sample),
    "parameter"}``."""
    start = int(round((est.window[0] - rec.t[0]) / rec.dt))
    t = rec.t[start : start + est.samples]
    return {"t": t, "channels": est.prediction, "parameter": est.parameter}
