"""The calibration rule, shared by studies and ``jfdi simulate``: thresholds from healthy
runs (fault-free scenarios with the study's or the run's noise, other seeds).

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

TARGET_FALSE_ALARM = 0.01
ISOLATION_QUANTILE = 0.99
ISOLATION_MARGIN = 1.5
ENERGY_FLOOR = 1e-6
STATE_SCALE = 1e-4
THRESHOLD_FLOOR = 1e-12
ISOLATION_FLOOR = 1e-15


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """Calibrated thresholds: ``detection`` on |R_d| (J) and ``isolation``, one per state."""

    detection: float
    isolation: tuple[float, ...]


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
        floor = energy_floor * float(np.median(np.asarray(energy_in, float)))
        thr = max(thr, THRESHOLD_FLOOR, floor)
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
