"""A study's calibration: its detection, isolation and residual-family thresholds and the
families' healthy spreads, from healthy runs with their own seeds (the rules are
``jfdi._detect.calibration``'s)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._detect import calibration as C
from .._errors import JfdiInputError
from .._simulate.status import STATUS
from .generate import generate_scenarios
from .kernel import CALIBRATION_OFFSET, make_runner
from .spec import Study


@dataclasses.dataclass(frozen=True)
class Calibration:
    """``threshold`` (the energy family's, J for max), ``isolation`` (one per state) and
    ``families`` {family: {"threshold": float, "spread": [s_i]}} for every family that runs."""

    threshold: float
    isolation: list[float]
    families: dict

    def resolve(self, study: Study) -> Study:
        """``study`` with these thresholds and spreads."""
        kw = {"threshold": self.threshold, "isolation_thresholds": tuple(self.isolation)}
        for name, f in self.families.items():
            settings = study.family(name)
            new = {"spread": tuple(f["spread"])}
            if name != "energy":
                new["threshold"] = f["threshold"]
            kw[name] = dataclasses.replace(settings, **new)
        return study.replace(**kw)


def _healthy_runs(study: Study, model, size: int, runner=None):
    """The calibration runs' summaries (status-ok lanes only) and the runner."""
    n = max(study.calibration, 1)
    # Their own seed (the study's + 1, past the seed bound for the largest seed: not a field).
    healthy = generate_scenarios(study.replace(healthy_fraction=1.0), model, n, seed=study.seed + 1)
    runner = make_runner(study, model, 1.0, size) if runner is None else runner
    parts, status = [], []
    for lo in range(0, n, size):
        s = runner.run(healthy, lo, min(lo + size, n), index_offset=CALIBRATION_OFFSET)
        status.append(s.status)
        parts.append(s)
    ok = np.concatenate([s.status == 0 for s in parts])
    if not ok.any():
        codes, counts = np.unique(np.concatenate(status), return_counts=True)
        why = STATUS[int(codes[np.argmax(counts)])]
        raise JfdiInputError(
            f"{study.source}: every calibration scenario failed (mostly: {why}); check dt, "
            "max_step, the noise and the model's values"
        )

    def cat(get):
        return np.concatenate([get(s) for s in parts], axis=-1)[..., ok]

    return cat, runner


def _spreads(study: Study, model, cat, names) -> dict:
    """Each family's healthy spreads (measured where the study gives none)."""
    samples = int(round(study.t_end / study.dt)) + 1
    x_scale = C.STATE_SCALE * np.median(cat(lambda s: s.x_max), axis=1)
    out = {}
    for i, name in enumerate(names):
        given = study.family(name).spread
        if given is not None:
            out[name] = np.asarray(given, float)
            continue
        if not study.family(name).normalised(name):  # max|R_d| stays in joules: no spread
            out[name] = np.ones(1)
            continue
        floor = x_scale if name == "state" else None
        out[name] = C.healthy_spread(cat(lambda s, i=i: s.families[i].sumsq), samples, floor)
    return out


def _family_scores(study, model, size, cat, runner, names, spreads) -> dict:
    """Each family's healthy scores in its threshold's units: the max and moving mean are
    normalised afterwards (they scale with the residual), a normalised CUSUM (and a directed
    statistic) needs a second pass with the spreads in the loop."""
    scores = {}
    for i, name in enumerate(names):
        f = study.family(name)
        if f.statistic in ("cusum", "directed") and f.normalised(name):
            continue
        peaks = cat(lambda s, i=i: s.families[i].peaks)
        if f.normalised(name):
            peaks = peaks / spreads[name][:, None]
        scores[name] = np.max(peaks, axis=0)
    if len(scores) < len(names):
        with_spread = study
        for name in names:
            with_spread = with_spread.replace(
                **{name: dataclasses.replace(study.family(name), spread=tuple(spreads[name]))}
            )
        cat2, _ = _healthy_runs(with_spread, model, size)
        for i, name in enumerate(names):
            if name not in scores:
                scores[name] = cat2(lambda s, i=i: s.families[i].score)
    return scores


def _family_thresholds(study: Study, scores: dict, energy_threshold) -> dict:
    """Each family's own threshold at the target false-alarm rate (the energy family's max:
    the study rule's, energy floor included), then the detect rule's common factor."""
    target = study.target_false_alarm
    out, fixed = {}, []
    for name, sc in scores.items():
        f = study.family(name)
        bad = ~np.isfinite(sc)
        if bad.any():
            raise JfdiInputError(
                f"{study.source}: calibration: {int(bad.sum())} of {sc.size} healthy runs "
                f"have a non-finite {name} family score"
            )
        given = study.threshold if name == "energy" else f.threshold
        if not isinstance(given, str):
            out[name] = float(given)
            fixed.append(name)
        elif name == "energy" and f.statistic == "max":
            out[name] = energy_threshold
        else:
            out[name] = C.family_threshold(sc, target)
    rule = [f for f in study.detect if f in out]
    if len(rule) > 1:
        joint = C.joint_thresholds({f: scores[f] for f in rule}, out, target, fixed)
        out |= joint
    return out


def calibrate(study: Study, model, size: int) -> Calibration:
    """The study's thresholds: its own where given, else calibrated on ``study.calibration``
    healthy scenarios with their own seeds and the study's noise and uncertainty; failed
    runs are left out (``jfdi._detect.calibration`` has the rules)."""
    from .._simulate.families import available_families, family_availability

    names = available_families(model)
    if "energy" not in names:  # the isolation decision and the resolved study need them
        why = family_availability(model)["energy"]
        raise JfdiInputError(
            f"{study.source}: model {model.name!r}: studies need the energy and state "
            f"families, which do not run: {why}"
        )
    cat, runner = _healthy_runs(study, model, size)
    ein = cat(lambda s: s.energy_in)
    cal = C.calibrate_thresholds(
        cat(lambda s: s.score),
        cat(lambda s: s.r_max),
        cat(lambda s: s.x_max),
        ein,
        target_false_alarm=study.target_false_alarm,
        isolation_quantile=study.isolation_quantile,
        isolation_margin=study.isolation_margin,
        source=study.source,
    )
    spreads = _spreads(study, model, cat, names)
    scores = _family_scores(study, model, size, cat, runner, names, spreads)
    fam_thr = _family_thresholds(study, scores, cal.detection)
    thr = fam_thr["energy"] if "energy" in fam_thr else cal.detection
    if study.threshold != "auto":
        thr = study.threshold
    iso = cal.isolation if study.isolation_thresholds == "auto" else study.isolation_thresholds
    thr, iso = float(thr), [float(v) for v in iso]
    families = {
        n: {"threshold": float(fam_thr[n]), "spread": [float(v) for v in spreads[n]]} for n in names
    }
    values = [thr, *iso, *(f["threshold"] for f in families.values())]
    values += [v for f in families.values() for v in f["spread"]]
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise JfdiInputError(
            f"{study.source}: calibration gave thresholds that are not positive finite numbers "
            f"(detection {thr}, isolation {iso}, families "
            f"{ {n: f['threshold'] for n, f in families.items()} }, or their healthy spreads); "
            "check the noise, "
            "uncertainty and dt"
        )
    return Calibration(thr, iso, families)
