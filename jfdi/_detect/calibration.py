"""The calibration rule, shared by studies, ``jfdi simulate`` and ``jfdi detect``: thresholds
from healthy runs (fault-free scenarios with the study's or the run's noise, other seeds);
:func:`calibrate_healthy` takes a batch of them.

- Detection threshold on max|R_d|: the smallest value whose false-alarm rate on the healthy
  scores ("score > threshold") is at most ``target_false_alarm``; at least
  ``energy_floor`` × the median energy the healthy runs were supplied (∫|yᵀu|dt), the
  numerical floor of R_d: without noise every healthy score is that floor, and a fault that
  dissipates nothing (a gyrator's modulus) moves R_d only within it; and at least
  ``THRESHOLD_FLOOR``.
- Isolation thresholds, per state i: ``isolation_margin`` × the ``isolation_quantile`` of
  max|r_i| over the healthy runs, plus ``STATE_SCALE`` × the median of max|x_i| (a
  noise-free healthy residual is at the rounding floor: the margin alone would put the
  threshold there, where any rounding difference in a faulty run would cross it), floored
  at ``ISOLATION_FLOOR``.

A threshold is never non-finite: non-finite healthy results, or thresholds that overflow,
raise a one-line :class:`~jfdi._errors.JfdiInputError` (a study writes no ``threshold = nan``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._errors import JfdiInputError
from .._stats.metrics import threshold_for_far
from .rule import combined_score

TARGET_FALSE_ALARM = 0.01
ISOLATION_QUANTILE = 0.99
ISOLATION_MARGIN = 1.5
ENERGY_FLOOR = 1e-6
STATE_SCALE = 1e-4
THRESHOLD_FLOOR = 1e-12
ISOLATION_FLOOR = 1e-15


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """Calibrated thresholds: ``detection`` on |R_d| (J), ``isolation``, one per state, and
    ``arr``, one per ARR (``None``: not calibrated)."""

    detection: float
    isolation: tuple[float, ...]
    arr: tuple[float, ...] | None = None


def calibrate_thresholds(
    score,
    r_max,
    x_max,
    energy_in,
    *,
    target_false_alarm: float = TARGET_FALSE_ALARM,
    isolation_quantile: float = ISOLATION_QUANTILE,
    isolation_margin: float = ISOLATION_MARGIN,
    energy_floor: float = ENERGY_FLOOR,
    source: str | None = None,
) -> Thresholds:
    """Thresholds from the healthy runs that finished (failed runs left out by the caller).

    - ``score``: max|R_d| of each healthy run, shape (run,).
    - ``r_max``, ``x_max``: max|r_i| and max|x_i|, shape (state, run).
    - ``energy_in``: the energy each healthy run was supplied, shape (run,).
    - ``target_false_alarm``, ``isolation_quantile``, ``isolation_margin``, ``energy_floor``:
      see the module.
    - ``source``: the study (file) the errors name.

    Raises ``ValueError`` when there are no runs, and :class:`JfdiInputError` when a healthy
    result or a threshold is not finite.
    """
    where = f"{source}: calibration" if source else "calibration"
    score = np.asarray(score, float)
    if score.size == 0:
        raise ValueError("no healthy runs to calibrate on")
    for what, v in (
        ("max|R_d|", score),
        ("max|r_i|", r_max),
        ("max|x_i|", x_max),
        ("supplied energy", energy_in),
    ):
        bad = ~np.isfinite(np.asarray(v, float))
        if bad.any():
            n = int(bad.reshape(-1, score.size).any(axis=0).sum())
            raise JfdiInputError(
                f"{where}: {n} of {score.size} healthy runs have a non-finite {what}"
            )
    thr = threshold_for_far(score, target_false_alarm)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below
        thr = max(thr, detection_floor(energy_in, energy_floor))
        iso = isolation_margin * np.quantile(
            np.asarray(r_max, float), isolation_quantile, axis=1
        ) + STATE_SCALE * np.median(np.asarray(x_max, float), axis=1)
    iso = tuple(float(max(v, ISOLATION_FLOOR)) for v in iso)
    for what, v in [("detection threshold", thr)] + [
        (f"isolation threshold of state {i}", t) for i, t in enumerate(iso)
    ]:
        if not math.isfinite(v):
            raise JfdiInputError(
                f"{where}: the {what} overflows ({v}); the healthy runs are too large"
            )
    return Thresholds(float(thr), iso)


def calibrate_healthy(
    healthy, ok=None, *, energy: bool = True, arrs: bool = False, **settings
) -> Thresholds:
    """The calibration entry point: a batch of healthy runs (a loop summary, or anything with
    its fields ``score``, ``r_max``, ``x_max``, ``energy_in`` and, with ``arrs``,
    ``arr_max``; runs last) → R_d's detection threshold and the state residuals' isolation
    thresholds (:func:`calibrate_thresholds`, ``settings`` its keywords) and, with ``arrs``,
    the ARRs' (:func:`arr_thresholds`). ``ok``: the runs that finished (all by default).
    Without ``energy`` (the sensors do not determine the states: no R_d nor state
    residuals) the detection and isolation thresholds are NaN."""
    score = np.asarray(healthy.score, float)
    ok = np.ones(score.shape, bool) if ok is None else np.asarray(ok, bool)
    arr = None
    if arrs:
        a = np.asarray(healthy.arr_max)
        arr = arr_thresholds(a[:, ok]) if a.size else ()
    if not energy:
        return Thresholds(math.nan, (math.nan,) * np.shape(healthy.r_max)[0], arr)
    cal = calibrate_thresholds(
        score[ok],
        np.asarray(healthy.r_max)[:, ok],
        np.asarray(healthy.x_max)[:, ok],
        np.asarray(healthy.energy_in)[ok],
        **settings,
    )
    return Thresholds(cal.detection, cal.isolation, arr)


def arr_thresholds(arr_max) -> tuple[float, ...]:
    """Per ARR: the isolation thresholds' rule (``ISOLATION_MARGIN`` × the
    ``ISOLATION_QUANTILE`` of the healthy runs, floored at ``ISOLATION_FLOOR``) on the
    healthy runs' max|arr|, (ARR, run)."""
    a = np.asarray(arr_max, float)
    if not np.all(np.isfinite(a)):
        raise JfdiInputError("calibration: a healthy run has a non-finite ARR residual")
    thr = ISOLATION_MARGIN * np.quantile(a, ISOLATION_QUANTILE, axis=1)
    return tuple(float(max(v, ISOLATION_FLOOR)) for v in thr)


def detection_floor(energy_in, energy_floor: float = ENERGY_FLOOR) -> float:
    """The smallest detection threshold on max|R_d|: ``energy_floor`` × the median supplied
    energy, at least ``THRESHOLD_FLOOR`` (see the module)."""
    floor = energy_floor * float(np.median(np.asarray(energy_in, float)))
    return max(THRESHOLD_FLOOR, floor)


# -- residual families ---------------------------------------------------------------------------

SPREAD_FLOOR = 1e-12  # an absolute floor of a healthy spread (a noise-free residual's is ~0)


def healthy_spread(sumsq, samples: int, floor=None) -> np.ndarray:
    """Each residual's healthy spread s_i = √(mean over the runs of Σ_k r_i,k² / samples)
    (the RMS over every sample of every healthy run), at least ``floor`` (per residual) and
    ``SPREAD_FLOOR``.

    - ``sumsq``: (residual, run) Σ r² of each healthy run; ``samples``: samples per run.
    """
    sumsq = np.asarray(sumsq, float)
    s = np.sqrt(np.mean(sumsq, axis=1) / samples) if sumsq.shape[1] else np.ones(len(sumsq))
    if floor is not None:
        s = np.maximum(s, np.asarray(floor, float))
    return np.maximum(s, SPREAD_FLOOR)


def family_threshold(score, target_false_alarm: float, floor: float = THRESHOLD_FLOOR) -> float:
    """A family's threshold on its healthy scores: the smallest with a false-alarm rate at
    most the target, at least ``floor``."""
    score = np.asarray(score, float)
    if score.size == 0:
        raise ValueError("no healthy runs to calibrate on")
    return float(max(threshold_for_far(score, target_false_alarm), floor, THRESHOLD_FLOOR))


def joint_thresholds(
    scores: dict, thresholds: dict, target_false_alarm: float, fixed=(), factor=None
) -> dict:
    """Family thresholds for a rule of several families (an alarm of any counts): each
    family's own threshold times one common factor c, the smallest whose combined
    false-alarm rate on the healthy runs, ``max_f score_f / (c·threshold_f) > 1``, is at
    most the target. Families in ``fixed`` (given by the user) keep theirs and bound c from
    below through the combined rate only.

    - ``scores``: {family: healthy scores (run,)}; ``thresholds``: each family's own.
    - ``factor``: ``factor(scores, target)``, c from the combined scores of the runs the
      fixed families leave silent at the rate left to them, in place of the order
      statistic (a tail fit)."""
    free = [f for f in scores if f not in fixed]
    if not free:
        return dict(thresholds)
    # The combined FAR is non-increasing in c; with the fixed families' alarms counted as
    # they are, search c over the free families' normalised scores.
    fixed_alarm = np.zeros(len(next(iter(scores.values()))), bool)
    for f in fixed:
        fixed_alarm |= np.asarray(scores[f]) > thresholds[f]
    free_score = combined_score({f: scores[f] for f in free}, thresholds)
    n = free_score.size
    allowed = int(np.floor(target_false_alarm * n + 1e-9)) - int(fixed_alarm.sum())
    rest = np.sort(free_score[~fixed_alarm])[::-1]
    if allowed < 0:  # the fixed families alone exceed the target: the free ones stay silent
        c = float(rest[0]) if rest.size else 1.0
    elif factor is not None:  # another rule (a tail fit) at the rate the fixed ones leave
        c = float(factor(rest, (target_false_alarm * n - fixed_alarm.sum()) / max(rest.size, 1)))
    else:
        c = float(rest[allowed]) if allowed < rest.size else 0.0
    # A few ulps above the order statistic: score_f / (c·threshold_f) rounds differently
    # from (score_f / threshold_f) / c, which would put the run at c itself over the line.
    c = max(c * (1 + 16 * np.finfo(float).eps), THRESHOLD_FLOOR)
    return {f: (thresholds[f] * c if f in free else thresholds[f]) for f in scores}
