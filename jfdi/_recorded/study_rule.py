"""A study's detection rule on recorded data (``jfdi detect --study``): its ``detect``
families, each with its statistic, threshold and healthy spreads as ``jfdi run`` resolves them,
run over the replayed residuals by the study kernel's own loop part
(:func:`jfdi._detect.families.run_family`), and its isolation decision (the joint patterns of
a rule other than the paper's), both by the one rule (:mod:`jfdi._detect.rule`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._registry import ISOLATING, REGISTRY
from .._simulate.families import component_names
from .replay import model_arrs


@dataclasses.dataclass(frozen=True)
class StudyRule:
    """A resolved study's rule for recorded data.

    - ``detect``: the families whose alarms count (those of the study's that run).
    - ``settings``, ``thresholds``: per family of ``detect``, its :class:`FamilySettings`
      (spreads resolved) and threshold (a given ``--threshold energy`` replaces the energy
      family's when its statistic is ``max``: both are J).
    - ``joint``: the families whose joint pattern isolates (``()``: the paper's isolation by
      the state residuals); ``isolator``: that decision (``None`` with ``joint = ()``).
    - ``nominal``: the model's parameters (a directed statistic's designed change).
    """

    detect: tuple[str, ...]
    settings: dict
    thresholds: dict
    joint: tuple[str, ...] = ()
    isolator: object = None
    nominal: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, study, model) -> StudyRule:
        """The rule of a resolved ``study`` (thresholds and the spreads of its ``detect``
        families given) on its ``model``."""
        from .._study.executors import study_isolator
        from .._study.store import detect_rule

        names = tuple(study.detect)  # each runs on the model (the study's validation)
        joint = detect_rule(study, model).joint
        joint = () if joint == (ISOLATING,) else joint
        return cls(
            names,
            {n: study.family(n) for n in names},
            {n: float(study.given_threshold(n)) for n in names},
            joint,
            study_isolator(model, study) if joint else None,
            _nominal(model),
        )

    def with_energy(self, threshold: float) -> StudyRule:
        """The rule with a given energy threshold (J), where its energy family is max|R_d|."""
        f = self.settings.get("energy")
        if f is None or f.statistic != "max":
            return self
        return dataclasses.replace(self, thresholds=self.thresholds | {"energy": threshold})

    def to_json(self) -> dict:
        """``calibration.families``: each family's statistic, threshold and spreads."""
        return {
            n: {
                "statistic": f.statistic,
                "threshold": self.thresholds[n],
                "spread": None if f.spread is None else list(f.spread),
            }
            for n, f in self.settings.items()
        }

    def loop_families(self, model, dt: float) -> tuple:
        """The rule's directed family as a loop part for the replay, which then records
        the ARRs' sensitivities (``()`` without one)."""
        from .._detect.families import family_detector

        f = self.settings.get("arr")
        if f is None or f.statistic != "directed":
            return ()
        spread = f.spread if f.spread is not None else (1.0,) * len(model_arrs(model))
        return (family_detector("arr", f, np.inf, spread, dt, nominal=_nominal(model)),)

    def apply(self, families: dict, traj: dict, rec, window: int, stamp) -> tuple[dict, dict]:
        """Each family's statistic over the record, entered in ``families``: the energy
        family's alarm, score and threshold become its statistic's (the same for ``max``);
        the state and ARR families, which also isolate, keep their per-residual max and
        thresholds and gain a ``statistic`` entry.

        - ``traj``: the replay's trajectories; ``window``: the restart period in samples.
        - ``stamp``: the record's time of a time since its first sample (NaN: ``None``).

        **Returns:** each family's running score (sample,) and its residuals' statistics
        (component,)."""
        from .._detect.families import family_detector, run_family

        running, peaks = {}, {}
        for name, f in self.settings.items():
            values = traj.get(REGISTRY[name].trajectory)
            if values is None or name not in families:
                continue
            values = np.asarray(values, float).reshape(rec.n_samples, -1)
            thr = self.thresholds[name]
            spread = f.spread if f.spread is not None else (1.0,) * values.shape[1]
            det = family_detector(name, f, thr, spread, rec.dt, nominal=self.nominal)
            restart = window  # a family that never restarts ignores it
            regs = traj["sensitivity"] if det.design is not None else None
            out = run_family(det, values, rec.dt, restart, regs)
            score, alarm, peak = (np.asarray(v) for v in out)
            running[name], peaks[name] = score, peak
            entry = {
                "name": f.statistic,
                "alarm": stamp(float(alarm)),
                "score": float(score[-1]),
                "threshold": thr,
            }
            if REGISTRY[name].pattern == "alarm":  # no pattern: its statistic is its entry
                families[name] = {k: entry[k] for k in ("alarm", "score", "threshold")}
                families[name]["statistic"] = f.statistic
            else:
                families[name]["statistic"] = entry
        return running, peaks

    def alarm(self, families: dict) -> float | None:
        """The rule's alarm: the earliest of its families' statistic alarms (the rule's
        OR, :func:`~jfdi._detect.rule.earliest_alarm`)."""
        from .._detect.rule import earliest_alarm

        times = []
        for f in self.detect:
            entry = families.get(f, {})
            alarm_only = REGISTRY[f].pattern == "alarm"
            times.append(
                entry.get("alarm") if alarm_only else entry.get("statistic", {}).get("alarm")
            )
        return earliest_alarm(times)

    def isolate(self, model, families: dict, r_max, iso, peaks: dict):
        """(pattern, class as a set or ``None``) by the joint decision, the study's
        features: max|r_i| over the isolation thresholds (``"state"`` in :attr:`joint`), each
        ARR's statistic over the ARR family's threshold, R_d's alarm. The pattern names the
        residuals that crossed (a sensed model's ARRs, else the states), as without a study."""
        from .._detect.rule import joint_features

        peaks = {n: np.asarray(v, float)[:, None] for n, v in peaks.items()}
        alarmed = {
            n: [families[n]["alarm"] is not None]
            for n in self.joint
            if REGISTRY[n].pattern == "alarm"
        }
        r_max = np.asarray(r_max, float)[:, None]
        values, thr = joint_features(self.joint, r_max, iso, peaks, alarmed, self.thresholds)
        values = values[:, 0]
        names = []  # each feature's residual, in the features' order
        for name in self.joint:
            pattern = REGISTRY[name].pattern
            if pattern == "isolation":
                names += list(model.state_names)
            else:
                names += list(component_names(model, name))
        cls = int(self.isolator.classify(values[:, None], thr)[0])
        crossed = {n for n, v, t in zip(names, values, thr, strict=True) if v > t}
        order = component_names(model, "arr") if model.detector_names else model.state_names
        return tuple(n for n in order if n in crossed), self.isolator.class_set(cls)


def _nominal(model) -> dict:
    return {k: float(v) for k, v in model.params.items()}
