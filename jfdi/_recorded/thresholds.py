"""Where ``jfdi detect``'s thresholds come from: given (``--threshold``), a study's
(``--study``: its resolved thresholds and detection rule, calibrated as ``jfdi run`` does
where they are "auto"), or calibrated on healthy simulations of the record's horizon, inputs
and initial state at its estimated noise (``jfdi simulate``'s rule)."""

from __future__ import annotations

import math

import numpy as np

from .._errors import JfdiInputError
from .._registry import COMPONENT_WORDS, FAMILIES, REGISTRY
from .replay import model_arrs
from .study_rule import StudyRule

REPLICATES = 16  # healthy calibration runs with noise (jfdi simulate's number)


def parse_thresholds(model, given) -> dict:
    """``{family: value}`` (a one-residual family's, e.g. ``energy``: J; the others': one
    number or one per component, a state or an ARR) checked into ``{family: float}`` or
    ``{family: tuple per component}`` (missing families absent)."""
    from .._simulate.families import component_names, family_availability

    out = {}
    why = family_availability(model)
    for family, v in dict(given or {}).items():
        if family not in FAMILIES:
            raise JfdiInputError(
                f"--threshold: unknown family {family!r} (families: {', '.join(FAMILIES)})"
            )
        vals = list(v) if isinstance(v, list | tuple | np.ndarray) else [v]
        kind = REGISTRY[family].components
        one = kind == "one"
        if kind == "arrs" and why[family] is not None:
            raise JfdiInputError(f"--threshold {family}: model {model.name!r} has no ARRs")
        comps = () if one else component_names(model, family)
        if not one and len(vals) == 1:
            vals = vals * len(comps)
        want = 1 if one else len(comps)
        if len(vals) != want:
            raise JfdiInputError(
                f"--threshold {family}: needs one number or {want} (one per "
                f"{COMPONENT_WORDS[kind]} {', '.join(comps)}), got {len(vals)}"
            )
        for x in vals:
            if isinstance(x, bool) or not isinstance(x, int | float | np.floating | np.integer):
                raise JfdiInputError(f"--threshold {family}: must be a number (got {x!r})")
            if not (math.isfinite(x) and x > 0):
                raise JfdiInputError(f"--threshold {family}: must be a positive number (got {x})")
        out[family] = float(vals[0]) if one else tuple(float(x) for x in vals)
    return out


def _study_thresholds(study, model, rec):
    """A study's resolved thresholds (``jfdi run``'s calibration where they are "auto") and
    its detector settings, checked against the model and the record."""
    from .._study.calibrate import calibrate as calibrate_study
    from .._study.kernel import chunk_size
    from .._study.run import prepare

    study, smodel = prepare(study)
    src = study.source
    if smodel.name != model.name or tuple(smodel.state_names) != tuple(model.state_names):
        raise JfdiInputError(
            f"--study {src}: its model {smodel.name!r} is not the model {model.name!r}"
        )
    if abs(study.dt - rec.dt) > 1e-9 * rec.dt:
        raise JfdiInputError(
            f"--study {src}: its dt = {study.dt} is not the data's sampling period {rec.dt:.9g}"
        )
    # The detect rule's families (the others only isolate, with the per-residual maxima);
    # each runs on the model (prepare validated the study against it).
    names = list(study.detect)
    unresolved = [
        n
        for n in names
        if isinstance(study.given_threshold(n), str)
        or (study.family(n).normalised(n) and study.family(n).spread is None)
    ]
    if (
        isinstance(study.threshold, str)
        or isinstance(study.isolation_thresholds, str)
        or unresolved
    ):
        study = calibrate_study(study, smodel, chunk_size(study, smodel)).resolve(study)
        how = (
            f"study {study.name!r}: calibrated as jfdi run does ({study.calibration} healthy runs)"
        )
    else:
        how = f"study {study.name!r}: its thresholds"
    iso = [float(v) for v in study.isolation_thresholds]
    # max|R_d|'s threshold (J); a study whose energy statistic is another has none (its
    # threshold is that statistic's): calibrated by the single-run rule instead.
    thr = float(study.threshold) if study.energy.statistic == "max" else None
    if abs(study.t_end - rec.horizon) > 1e-9 * rec.horizon:
        how += f" (its horizon {study.t_end:g} s, the data's {rec.horizon:.6g} s)"
    settings = {"window": study.window, "form": study.form, "bias": study.bias_correction}
    return thr, tuple(iso), how, settings, StudyRule.of(study, smodel)


def _calibrated(model, rec, sigma, window, form, bias):
    """Thresholds by the single-run rule: ``jfdi simulate``'s healthy replicates (16 with the
    record's estimated noise, 1 when it is noise-free; seeds 1, index i) of the record's
    horizon, inputs and initial state, one batch without trajectories, then
    :func:`~jfdi._detect.calibration.calibrate_healthy`."""

    from .._detect.calibration import calibrate_healthy
    from .._host import device_array
    from .._model.ph import states_measured
    from .._replay.padding import padded_grid
    from .._simulate.config import Detector, SimConfig
    from .._simulate.defaults import default_max_step
    from .._simulate.single import healthy_summary

    noisy = bool(np.any(sigma > 0))
    n = REPLICATES if noisy else 1
    # The horizon padded as the record's samples are (the reductions stop at its last
    # sample), the window as data: records of any length in a bucket share the program.
    steps, end = padded_grid(rec.n_samples)
    config = SimConfig.make(steps * rec.dt, rec.dt, max_step=default_max_step(rec.dt), noise=noisy)
    detector = Detector(
        device_array(np.inf),
        device_array(np.zeros(0)),
        window=device_array(int(round(window / rec.dt)), np.int32),
        form=form,
        bias_correction=bias,
    )
    healthy = healthy_summary(model, sigma, n, config, detector, end=device_array(end, np.int32))
    ok = np.asarray(healthy.status) == 0
    if not ok.any():
        raise JfdiInputError(f"{rec.source}: every healthy calibration run failed; check dt")
    cal = calibrate_healthy(
        healthy, ok, energy=states_measured(model), arrs=rec.sensed, source=rec.source
    )
    return cal.detection, cal.isolation, cal.arr, _CALIBRATED.format(n=n)


_CALIBRATED = (
    "calibrated on {n} healthy simulation(s) of the record's horizon, inputs and initial "
    "state at the noise estimated from its first samples (jfdi simulate's rule)"
)


def resolve_thresholds(model, rec, sigma, study, given, window, form, bias):
    """(thresholds ``{family: number, or one per component}``, calibration dict, settings,
    the study's detection rule or ``None``)."""
    given = parse_thresholds(model, given)
    settings = {"window": window, "form": form, "bias": bias}
    how = []
    thr = iso = rule = None
    if study is not None:
        thr, iso, text, s, rule = _study_thresholds(study, model, rec)
        settings = {k: (settings[k] if settings[k] is not None else s[k]) for k in settings}
        how.append(text)
    settings["form"] = settings["form"] or "measured"
    settings["bias"] = bool(settings["bias"])
    from .._simulate.defaults import default_window

    if settings["window"] is None:
        settings["window"] = default_window(rec.horizon)
    thr = given.get("energy", thr)
    iso = given.get("state", iso)
    if rule is not None and "energy" in given:
        rule = rule.with_energy(thr)
    arr = given.get("arr", None if rec.sensed else ())
    if given:
        how.append("given: " + ", ".join(sorted(given)))
    if thr is None or iso is None or arr is None:
        c_thr, c_iso, c_arr, text = _calibrated(
            model, rec, sigma, settings["window"], settings["form"], settings["bias"]
        )
        thr, iso = c_thr if thr is None else thr, c_iso if iso is None else iso
        arr = c_arr if arr is None else arr
        how.append(text)
    if study is None and not given:
        method = "calibrated"
    elif len(given) == (3 if rec.sensed else 2):
        method = "given"
    else:
        method = "study" if study is not None else "given+calibrated"
    calibration = {
        "method": method,
        "description": "; ".join(how),
        "energy": thr,
        "state": dict(zip(model.state_names, iso, strict=True)),
    }
    if rec.sensed:
        calibration["arr"] = dict(zip(model_arrs(model), arr, strict=True))
    if rule is not None:
        calibration["families"] = rule.to_json()
    thresholds = {"energy": thr, "state": tuple(iso), "arr": tuple(arr)}
    return thresholds, calibration, settings, rule
