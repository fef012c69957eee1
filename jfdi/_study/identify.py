"""Identification in a study: every detected faulty scenario's fault size and onset fitted
in the batch (vmapped fits, a fixed iteration budget), and the accuracy of those estimates.

The study's chunks keep no trajectories, so the detected faulty lanes are re-simulated with
their measurements recorded (:func:`measure_scenarios`); each is then fitted like one record
(:mod:`jfdi._identify.fit`: an abrupt fault of the true fault's parameter, the value and the
window's initial state the unknowns, weights 1/σ of the scenario's noise) on a window of the
same length for every lane: ``PAD`` samples before the onset search range [alarm − ``window``,
alarm], and ``window`` seconds after the alarm. The onset is profiled on that range with
``ONSETS`` onsets side by side per level, the same number of levels for every lane (down to
single samples, then one level between the samples: a study's onsets lie anywhere, and the
plant splits its step at an onset as a simulation does), each fit at most ``iterations``
Levenberg–Marquardt steps; all lanes of a level are one vmapped call.

Columns (:func:`identify_scenarios`): ``estimate_value``, ``estimate_sd``,
``estimate_rel_error`` = (estimate − true)/(true − nominal), ``estimate_onset`` (s),
``estimate_ok`` (the true value inside the 95 % interval). Summary
(:func:`identification_summary`): ``median_abs_rel_error``, ``p90_abs_rel_error``,
``coverage`` (share of true values inside their interval), ``by_fault``.

Scope: models without detectors (a sensed model's readings are not recorded here yet).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import JfdiInputError
from .._identify import fit as F

PAD = 10  # samples before the earliest onset
ONSETS = 8  # onsets fitted side by side per profile level
ITERATIONS = 8  # Levenberg–Marquardt steps per fit (the study's fixed budget)


@dataclasses.dataclass(frozen=True)
class IdentifySettings:
    """A study's ``[identify]``: ``enabled`` (default false), ``window`` (s: the onset search
    range before the alarm and the fitted span after it; ``None``: T/20) and ``iterations``
    (Levenberg–Marquardt steps per fit)."""

    enabled: bool = False
    window: float | None = None
    iterations: int = ITERATIONS


def parse_identify(table: dict | None, source: str = "study") -> IdentifySettings:
    """The ``[identify]`` section of a study file (a dict; ``None``: the defaults)."""
    table = dict(table or {})
    unknown = sorted(set(table) - {"enabled", "window", "iterations"})
    if unknown:
        raise JfdiInputError(
            f"{source}: [identify] has no key {unknown[0]!r} (keys: enabled, window, iterations)"
        )
    enabled = table.get("enabled", False)
    if not isinstance(enabled, bool):
        raise JfdiInputError(f"{source}: [identify] enabled must be true or false")
    window = table.get("window")
    if window is not None and (
        isinstance(window, bool)
        or not isinstance(window, int | float)
        or not (math.isfinite(window) and window > 0)
    ):
        raise JfdiInputError(f"{source}: [identify] window must be a positive number of seconds")
    it = table.get("iterations", ITERATIONS)
    if isinstance(it, bool) or not isinstance(it, int) or not 1 <= it <= 100:
        raise JfdiInputError(f"{source}: [identify] iterations must be a whole number in 1..100")
    return IdentifySettings(enabled, None if window is None else float(window), it)


def measure_scenarios(model, batch, config, detector):
    """Re-simulate a batch of scenarios (lanes last) keeping their measurements: ``(summary,
    meas)``, meas (lane, channel, sample) the measured states then port outputs."""
    from .._simulate.single import _simulate_jit

    summary, traj = _simulate_jit(model, batch, config, detector, record=("x_meas", "y_meas"))
    meas = jnp.concatenate([traj["x_meas"], traj["y_meas"]], axis=1)  # (sample, channel, lane)
    return summary, np.asarray(jnp.transpose(meas, (2, 1, 0)))


@eqx.filter_jit
def _fit_all(w0: F.Window, meas, weight, scale, offset, index, onset, y0, steps: int):
    def one(m, wt, sc, off, i, o, y):
        w = eqx.tree_at(lambda v: (v.meas, v.weight, v.scale), w0, (m, wt, sc))
        w = eqx.tree_at(lambda v: v.model.offset, w, off)
        fit = F._fit(w, i, o, y, steps)
        return fit.y, fit.cost, fit.cov[0, 0]

    return jax.vmap(one)(meas, weight, scale, offset, index, onset, y0)


def _template(model, n_samples: int, dt: float, length: int) -> F.Window:
    from .._identify.recorded import substeps
    from .._replay.inputs import RecordedInputs
    from .._replay.recording import Recording

    t = np.arange(n_samples) * dt
    rec = Recording(t, dt, np.zeros((0, n_samples)), np.zeros((0, n_samples)), {}, (), "study")
    play = RecordedInputs.of(model, rec)
    ch = model.n_states + model.n_inputs
    return F.Window(
        play,
        jnp.zeros((ch, length)),
        jnp.ones((ch,)),
        jnp.ones((length,)),
        jnp.ones((model.n_states,)),
        float(dt),
        substeps(dt),
    )


def identify_scenarios(model, meas, alarm, param, sigma, dt: float, settings: IdentifySettings):
    """Fit each lane's fault (abrupt, parameter index ``param``) to its measurements.

    - ``meas``: (lane, channel, sample); ``alarm``: (lane,) alarm times (s, finite);
      ``param``: (lane,) parameter indices; ``sigma``: (lane, channel) the noise σ.

    **Returns:** dict of (lane,) arrays: ``value``, ``sd``, ``onset`` (s), ``cost``.
    """
    meas = np.asarray(meas, float)
    lanes, ch, n_samples = meas.shape
    horizon = (n_samples - 1) * dt
    span = max(ONSETS, round((settings.window or horizon / 20) / dt))
    length = PAD + 2 * span + 1
    if length > n_samples:
        span = max(1, (n_samples - 1 - PAD) // 2)
        length = PAD + 2 * span + 1
    a = np.clip(np.round(np.asarray(alarm, float) / dt).astype(int), 0, n_samples - 1)
    start = np.clip(a - span - PAD, 0, n_samples - length)
    lo, hi = np.maximum(a - span, start + 1) - start, a - start  # window indices
    idx = start[:, None] + np.arange(length)[None, :]
    win = np.take_along_axis(meas, idx[:, None, :].repeat(ch, axis=1), axis=2)
    rms = np.sqrt(np.mean(win**2, axis=2))
    weight = 1.0 / np.maximum(np.asarray(sigma, float), F.WEIGHT_FLOOR * np.where(rms > 0, rms, 1))
    n = model.n_states
    scale = np.max(np.abs(win[:, :n]), axis=2)
    scale = np.where(scale > 0, scale, 1.0)
    w0 = _template(model, n_samples, dt, length)
    y_best = np.concatenate([np.ones((lanes, 1)), win[:, :n, 0] / scale], axis=1)
    best = np.full(lanes, np.inf)
    onset, value_var, y_out = lo.astype(float), np.full(lanes, np.nan), y_best.copy()
    g = ONSETS

    def level(pts):  # (lane, g) onsets in window samples: fit them, keep each lane's best
        nonlocal best, onset, value_var, y_out
        rep = np.repeat
        ys, cost, var = _fit_all(
            w0,
            jnp.asarray(rep(win, g, axis=0)),
            jnp.asarray(rep(weight, g, axis=0)),
            jnp.asarray(rep(scale, g, axis=0)),
            jnp.asarray(rep(start * dt, g)),
            jnp.asarray(rep(np.asarray(param), g)),
            jnp.asarray(pts.reshape(-1) * dt),
            jnp.asarray(rep(y_out, g, axis=0)),
            settings.iterations,
        )
        cost = np.where(np.isfinite(cost), np.asarray(cost), np.inf).reshape(lanes, g)
        take = np.arange(lanes), np.argmin(cost, axis=1)
        better = cost[take] <= best
        best = np.where(better, cost[take], best)
        onset = np.where(better, pts[take], onset)
        value_var = np.where(better, np.asarray(var).reshape(lanes, g)[take], value_var)
        y_out = np.where(better[:, None], np.asarray(ys).reshape(lanes, g, -1)[take], y_out)

    ranges = np.stack([lo, hi], axis=1)
    while True:  # on the samples, coarse to fine
        level(np.stack([np.round(np.linspace(r0, r1, g)) for r0, r1 in ranges]))
        width = ranges[:, 1] - ranges[:, 0]
        if np.all(width + 1 <= g):
            break
        step = np.ceil(width / (g - 1)).astype(int)
        c = onset.astype(int)
        ranges = np.stack([np.maximum(lo, c - step), np.minimum(hi, c + step)], axis=1)
    # Between the samples: a study's onsets lie anywhere (the plant splits its step there).
    level(np.clip(onset[:, None] + np.linspace(-1, 1, g)[None, :], lo[:, None], hi[:, None]))
    nominal = np.asarray([float(model.params[k]) for k in model.parameter_names])[param]
    sd = np.abs(nominal) * np.sqrt(np.where(value_var >= 0, value_var, np.nan))
    return {"value": y_out[:, 0] * nominal, "sd": sd, "onset": (start + onset) * dt, "cost": best}


def estimate_columns(est: dict, true_value, nominal) -> dict:
    """The scenarios.parquet columns of :func:`identify_scenarios`'s estimates."""
    v, sd = est["value"], est["sd"]
    true_value, nominal = np.asarray(true_value, float), np.asarray(nominal, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = (v - true_value) / (true_value - nominal)
    ok = np.abs(v - true_value) <= F.Z95 * sd
    return {
        "estimate_value": v,
        "estimate_sd": sd,
        "estimate_rel_error": rel,
        "estimate_onset": est["onset"],
        "estimate_ok": ok & np.isfinite(sd),
    }


def identification_summary(frame) -> dict:
    """summary.json's ``identification`` from the identified rows (``fault`` names the
    faulty parameter)."""

    def stats(df) -> dict:
        e = np.abs(df["estimate_rel_error"].to_numpy(float))
        e = e[np.isfinite(e)]
        return {
            "identified": int(len(df)),
            "median_abs_rel_error": float(np.median(e)) if e.size else None,
            "p90_abs_rel_error": float(np.quantile(e, 0.9)) if e.size else None,
            "coverage": float(df["estimate_ok"].mean()) if len(df) else None,
        }

    out = stats(frame)
    out["by_fault"] = {str(k): stats(g) for k, g in frame.groupby("fault", sort=True)}
    return out
