"""A study's calibration: its detection, isolation and residual-family thresholds and the
families' healthy spreads, from healthy runs with their own seeds (the rules are
``jfdi._detect.calibration``'s)."""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np

from .._detect import calibration as C
from .._errors import JfdiInputError
from .._registry import REGISTRY, STATISTIC_REGISTRY
from .._simulate.status import STATUS
from .._stats import tail as T
from .generate import generate_scenarios
from .kernel import CALIBRATION_OFFSET, make_runner
from .spec import Study

# resolved.json's keys of the threshold method (``_method_record``).
METHOD_KEYS = (
    "threshold_method",
    "threshold_ci95",
    "false_alarm_rate_predicted",
    "false_alarm_predicted_ci95",
    "threshold_warnings",
    "tail",
)


@dataclasses.dataclass(frozen=True)
class Calibration:
    """``threshold`` (the energy family's, J for max), ``isolation`` (one per state) and
    ``families`` {family: {"threshold": float, "spread": [s_i]}} for every family that runs.
    A sensed model whose sensors do not determine every state runs neither the energy nor the
    state family: ``threshold`` and ``isolation`` are then ``None`` (the study's "auto")."""

    threshold: float | None
    isolation: list[float] | None
    families: dict
    # How the detect rule's thresholds were set (``_method_record``'s keys; empty for a
    # results folder calibrated before threshold methods).
    method: dict = dataclasses.field(default_factory=dict)

    def resolve(self, study: Study) -> Study:
        """``study`` with these thresholds and spreads (and the method that set them)."""
        kw = {}
        if self.threshold is not None:
            kw = {"threshold": self.threshold, "isolation_thresholds": tuple(self.isolation)}
        if self.method.get("threshold_method") in ("empirical", "tail"):
            kw["threshold_method"] = self.method["threshold_method"]
        for name, f in self.families.items():
            settings = study.family(name)
            new = {"spread": tuple(f["spread"])}
            if REGISTRY[name].own_threshold:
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
        # A residual per state is floored at the states' own scale.
        floor = x_scale if REGISTRY[name].components == "states" else None
        out[name] = C.healthy_spread(cat(lambda s, i=i: s.families[i].sumsq), samples, floor)
    return out


def _family_scores(study, model, size, cat, runner, names, spreads) -> dict:
    """Each family's healthy scores in its threshold's units: the max and moving mean are
    normalised afterwards (they scale with the residual), a normalised CUSUM (and a directed
    statistic) needs a second pass with the spreads in the loop."""
    scores = {}
    for i, name in enumerate(names):
        f = study.family(name)
        if STATISTIC_REGISTRY[f.statistic].accumulates and f.normalised(name):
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


class _Rule:
    """The threshold method of one calibration: which rule sets each threshold of the
    detect rule (``jfdi._stats.tail``), the tail fits made and the fallbacks taken."""

    def __init__(self, study: Study, runs: int):
        self.study, self.runs = study, runs
        self.method = T.resolve_method(
            study.threshold_method, study.calibration, study.target_false_alarm
        )
        self.fits: dict = {}
        self.warnings: list[str] = []
        self.factor = 1.0  # the joint rule's common factor c

    def fit(self, what: str, scores, target: float | None = None):
        """The tail fit of ``scores`` (``what``: the family, or "joint"), or None where the
        empirical rule sets the threshold: by the method, or as a fallback from a bad fit
        (an error where the study asked for the tail method)."""
        if self.method != "tail":
            return None
        target = self.study.target_false_alarm if target is None else target
        try:
            fit = T.fit_tail(scores, target)
        except T.BadFit as e:
            if self.study.threshold_method == "tail":
                raise JfdiInputError(
                    f"{self.study.source}: [detector] threshold_method = 'tail': the {what} "
                    f"tail fit is refused: {e}"
                ) from None
            self.warnings.append(
                f"{what}: the tail fit is refused ({e}); the empirical threshold is used, "
                f"whose false-alarm rate may reach 1/(calibration + 1) = "
                f"{1 / (self.runs + 1):.2g}, above the target {self.study.target_false_alarm:g}"
            )
            return None
        self.fits[what] = fit
        return fit


def _family_thresholds(study: Study, scores: dict, energy_threshold, rule: _Rule, floor) -> dict:
    """Each family's own threshold at the target false-alarm rate (the energy family's max:
    the study rule's, energy floor ``floor`` included), then the detect rule's common
    factor; a tail fit (``rule``) sets those of the detect rule where its method says so."""
    target = study.target_false_alarm
    out, fixed = {}, []
    detect = [f for f in study.detect if f in scores]
    for name, sc in scores.items():
        f = study.family(name)
        bad = ~np.isfinite(sc)
        if bad.any():
            raise JfdiInputError(
                f"{study.source}: calibration: {int(bad.sum())} of {sc.size} healthy runs "
                f"have a non-finite {name} family score"
            )
        given = study.given_threshold(name)
        fit = rule.fit(name, sc) if isinstance(given, str) and name in detect else None
        if not isinstance(given, str):
            out[name] = float(given)
            fixed.append(name)
        elif not f.normalised(name):  # R_d's max, in joules: the paper's threshold
            out[name] = energy_threshold if fit is None else max(fit.threshold, floor)
        elif fit is not None:
            out[name] = max(fit.threshold, C.THRESHOLD_FLOOR)
        else:
            out[name] = C.family_threshold(sc, target)
    if len(detect) > 1:

        def factor(combined, rate):
            fit = rule.fit("joint", combined, rate) if 0 < rate else None
            return fit.threshold if fit is not None else C.threshold_for_far(combined, rate)

        tail = rule.method == "tail" and len(fixed) < len(detect)
        joint = C.joint_thresholds(
            {f: scores[f] for f in detect}, out, target, fixed, factor if tail else None
        )
        free = [f for f in detect if f not in fixed]
        if free:
            rule.factor = joint[free[0]] / out[free[0]]
        out |= joint
    return out


def _method_record(study: Study, rule: _Rule, thresholds: dict) -> dict:
    """resolved.json's record of the method: ``threshold_method`` of the detect rule
    ("tail", "empirical", or "given" where the study gives its thresholds), its
    ``threshold_ci95`` and predicted false-alarm rate (tail only), the warnings of fits
    that fell back, and each fit (``tail``: {family or "joint": fit})."""
    detect = [f for f in study.detect if f in thresholds]
    given = [study.given_threshold(f) for f in detect]
    key = detect[0] if len(detect) == 1 else "joint"
    fit = rule.fits.get(key)
    rec = {
        "threshold_method": "given" if not any(isinstance(t, str) for t in given) else "empirical",
        "threshold_ci95": None,
        "false_alarm_rate_predicted": None,
        "false_alarm_predicted_ci95": None,
        "threshold_warnings": list(rule.warnings),
    }
    if fit is not None:
        # The rule's threshold: the family's own, or the joint rule's 1 at c.
        z = thresholds[key] if key != "joint" else rule.factor
        scale = 1.0 if key != "joint" else 1 / rule.factor
        rec["threshold_method"] = "tail"
        rec["threshold_ci95"] = _finite([v * scale for v in fit.threshold_ci95])
        rec["false_alarm_rate_predicted"] = fit.rate(z)
        rec["false_alarm_predicted_ci95"] = list(fit.rate_ci95(z))
    rec["tail"] = {
        name: f.to_dict()
        | {
            "target": f.target,
            "threshold": f.threshold,
            "threshold_ci95": _finite(f.threshold_ci95),
            "scores": list(f.scores),
        }
        for name, f in rule.fits.items()
    }
    return rec


def _finite(values) -> list:
    """JSON-ready bounds: an unbounded one (a profile that never falls far enough) as null."""
    return [float(v) if math.isfinite(v) else None for v in values]


def calibrate(study: Study, model, size: int) -> Calibration:
    """The study's thresholds: its own where given, else calibrated on ``study.calibration``
    healthy scenarios with their own seeds and the study's noise and uncertainty; failed
    runs are left out (``jfdi._detect.calibration`` has the rules)."""
    from .._simulate.families import available_families

    names = available_families(model, study.detect)
    cat, runner = _healthy_runs(study, model, size)
    ein = cat(lambda s: s.energy_in)
    if "energy" in names:
        fields = ("score", "r_max", "x_max")
        healthy = {k: cat(lambda s, k=k: getattr(s, k)) for k in fields} | {"energy_in": ein}
        cal = C.calibrate_healthy(
            types.SimpleNamespace(**healthy),
            target_false_alarm=study.target_false_alarm,
            isolation_quantile=study.isolation_quantile,
            isolation_margin=study.isolation_margin,
            source=study.source,
        )
    else:  # the sensors do not determine every state: no energy or state thresholds
        cal = None

    spreads = _spreads(study, model, cat, names)
    scores = _family_scores(study, model, size, cat, runner, names, spreads)
    rule = _Rule(study, ein.size)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below
        floor = C.detection_floor(ein) if cal is not None else math.nan
    fam_thr = _family_thresholds(study, scores, None if cal is None else cal.detection, rule, floor)
    families = {
        n: {"threshold": float(fam_thr[n]), "spread": [float(v) for v in spreads[n]]} for n in names
    }
    values = [f["threshold"] for f in families.values()]
    thr = iso = None
    if cal is not None:
        thr = fam_thr["energy"] if "energy" in fam_thr else cal.detection
        if study.threshold != "auto":
            thr = study.threshold
        iso = cal.isolation if study.isolation_thresholds == "auto" else study.isolation_thresholds
        thr, iso = float(thr), [float(v) for v in iso]
        values += [thr, *iso]
    values += [v for f in families.values() for v in f["spread"]]
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise JfdiInputError(
            f"{study.source}: calibration gave thresholds that are not positive finite numbers "
            f"(detection {thr}, isolation {iso}, families "
            f"{ {n: f['threshold'] for n, f in families.items()} }, or their healthy spreads); "
            "check the noise, "
            "uncertainty and dt"
        )
    return Calibration(thr, iso, families, _method_record(study, rule, fam_thr))
