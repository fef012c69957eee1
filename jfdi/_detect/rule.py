"""The detection rule, written once: which residual families' alarms count, how their scores
and alarms combine into the rule's, and which features the isolation pattern reads, in
which order. ``jfdi simulate``, studies (their chunks and calibration) and ``jfdi detect``
(with and without ``--study``) decide by it.

- **Alarm.** The paper's rule (``detect = ("energy",)`` with max|R_d|) is the monitor's
  score and alarm; a rule of one family is that family's own; a rule of several families
  is an OR: its score max_f score_f / threshold_f (> 1: an alarm), its alarm the earliest of
  the families' alarms (:func:`combined_score`, :func:`earliest_alarm`).
- **Isolation features** (:func:`joint_features`): the paper's rule isolates by the state
  residuals alone; any other rule by the joint pattern of its families that run
  (:func:`joint_families`), in :data:`~jfdi._registry.PATTERN_ORDER`, each family adding
  what its registry ``pattern`` says. The isolation decision that matches the features
  against signatures is :class:`~jfdi._detect.isolation.Isolator`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._registry import ISOLATING, PATTERN_ORDER, REGISTRY
from .._validate import DEFAULT_DETECT


def combined_score(scores: dict, thresholds: dict):
    """The rule's score over several families: max_f score_f / threshold_f."""
    return np.max(np.stack([np.asarray(scores[f]) / thresholds[f] for f in scores]), axis=0)


def earliest_alarm(alarms):
    """The OR of several families' alarms: the earliest (NaN or ``None``: no alarm). Arrays
    (family, scenario) give one per scenario; plain times give a time or ``None``."""
    if all(np.ndim(a) == 0 for a in alarms):
        times = [float(a) for a in alarms if a is not None and not np.isnan(a)]
        return min(times) if times else None
    return np.fmin.reduce(np.stack([np.asarray(a, float) for a in alarms]), axis=0)


def joint_families(detect, runs) -> tuple[str, ...]:
    """The families whose joint pattern isolates: none for the paper's rule (the state
    residuals alone); else those of ``detect`` that run, in
    :data:`~jfdi._registry.PATTERN_ORDER`, with the state residuals where none of them has
    a pattern beyond its alarm."""
    if tuple(detect) == DEFAULT_DETECT:
        return ()
    out = [f for f in PATTERN_ORDER if f in detect and f in runs]
    if all(REGISTRY[f].pattern == "alarm" for f in out):
        out = [f for f in PATTERN_ORDER if f in out or f == ISOLATING]
    return tuple(out)


def joint_features(joint, r_max, iso, peaks: dict, alarmed: dict, thresholds: dict):
    """``(values (feature, scenario), thresholds (feature,))``: the joint isolation pattern of
    the families ``joint`` (:data:`~jfdi._registry.PATTERN_ORDER`), each as its registry
    ``pattern`` says: max|r_i| per state (``r_max``, (state, scenario)) over its isolation
    threshold ``iso``; each component's statistic (``peaks[name]``, (component, scenario))
    over the family's threshold; the family's alarm (``alarmed[name]``, (scenario,)
    booleans) over ½."""
    values, thr = [], []
    for name in joint:
        pattern = REGISTRY[name].pattern
        if pattern == "isolation":
            v, t = np.asarray(r_max, float), np.asarray(iso, float)
        elif pattern == "components":
            v = np.asarray(peaks[name], float)
            t = np.full(len(v), thresholds[name])
        else:
            v, t = np.asarray(alarmed[name], float)[None], np.asarray([0.5])
        values.append(v)
        thr.append(t)
    return np.concatenate(values, axis=0), np.concatenate(thr)


@dataclasses.dataclass(frozen=True)
class DetectRule:
    """A rule: which residual families a run's summary holds (``families``, the loop's
    order), which of them count for detection (``detect``) and their resolved thresholds.
    ``DetectRule()`` is the paper's (R_d's alarm, the state residuals' pattern)."""

    families: tuple[str, ...] = ()
    detect: tuple[str, ...] = DEFAULT_DETECT
    thresholds: dict = dataclasses.field(default_factory=dict)
    energy_max: bool = True  # the energy family's statistic is the paper's max|R_d|

    @property
    def joint(self) -> tuple[str, ...]:
        """The families whose patterns isolate (:func:`joint_families`; ``()``: the paper's
        isolation by the state residuals alone)."""
        return joint_families(self.detect, self.families)

    @property
    def paper(self) -> bool:
        """Whether this is the paper's rule: the monitor's max|R_d| and its alarm."""
        return not self.families or (self.detect == DEFAULT_DETECT and self.energy_max)

    @classmethod
    def of(cls, study, runs) -> DetectRule:
        """The rule of a resolved ``study`` whose families ``runs`` run on its model
        (``jfdi._simulate.families.available_families``)."""
        names = tuple(runs)
        given = {n: study.given_threshold(n) for n in names}
        # An unresolved ("auto") threshold: no rule score from it (NaN), as before calibration.
        thr = {n: np.nan if isinstance(v, str) else float(v) for n, v in given.items()}
        return cls(names, tuple(study.detect), thr, study.energy.statistic == "max")

    def combine(self, scores: dict, alarms: dict, monitor):
        """``(score, alarm)`` of the rule from each family's (``scores``, ``alarms``: {family:
        value or (scenario,)}; ``monitor``: the paper's (score, alarm), for its rule)."""
        if self.paper:
            return monitor
        if len(self.detect) == 1:
            return scores[self.detect[0]], alarms[self.detect[0]]
        score = combined_score({n: scores[n] for n in self.detect}, self.thresholds)
        return score, earliest_alarm([alarms[n] for n in self.detect])

    def score_alarm(self, summary):
        """The rule's score and alarm (scenario,) from a batch's summary."""
        fam = {n: summary.families[i] for i, n in enumerate(self.families)}
        scores = {n: f.score for n, f in fam.items()}
        alarms = {n: f.alarm for n, f in fam.items()}
        return self.combine(scores, alarms, (summary.score, summary.alarm))

    def features(self, summary, iso):
        """(values (feature, scenario), thresholds) of a batch's isolation pattern: each
        family of :attr:`joint` (the state residuals' alone for the paper's rule) as its
        registry ``pattern`` says (:func:`joint_features`)."""
        fam = {n: summary.families[i] for i, n in enumerate(self.families)}
        peaks = {n: f.peaks for n, f in fam.items()}
        alarmed = {n: ~np.isnan(f.alarm) for n, f in fam.items()}
        joint = self.joint or (ISOLATING,)
        return joint_features(joint, summary.r_max, iso, peaks, alarmed, self.thresholds)
