"""A study's scenarios as host arrays, drawn deterministically from its seed."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._scenario.faults import ABRUPT, KINDS
from .spec import Study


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

    def __len__(self) -> int:
        return self.param.size


def generate_scenarios(
    study: Study, model, n: int | None = None, *, seed: int | None = None
) -> ScenarioTable:
    """Draw the study's scenarios (deterministic in ``study.seed``, or in ``seed`` where
    given: the calibration's own draws use ``study.seed + 1``, which need not be a valid study
    seed; scenario i is the same whatever chunking runs it)."""
    names = model.parameter_names
    n = study.scenarios if n is None else n
    rng = np.random.default_rng([study.seed if seed is None else seed, 0x57D])
    allowed = list(study.parameters) if study.parameters else list(names)
    T = study.t_end
    onset = study.onset or (0.2 * T, 0.6 * T)
    dur = study.drift_duration or (0.05 * T, 0.3 * T)
    healthy = rng.random(n) < study.healthy_fraction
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
    pidx = np.where(healthy, -1, pidx)
    kinds = np.where(healthy, -1, kinds)
    mag = np.where(healthy, 0.0, mag)
    t0 = np.where(healthy, np.nan, t0)
    t1 = np.where(healthy | (kinds == ABRUPT), t0, t1)
    return ScenarioTable(pidx, kinds, mag, t0, t1, noise, scale)
