"""Detection, isolation and identification on recorded data, end to end (``jfdi detect``,
:func:`detect`, :func:`identify`): read and check the record, obtain the thresholds (given, a
study's, or calibrated on healthy simulations at the record's estimated noise), replay the
residual families over it, isolate, identify the isolated class's parameters, and write
``residuals.parquet``, ``detection.json`` and ``figures/detection.png``.

It sits above the study stage (whose calibration a ``--study`` uses) and the report stage (the
figure), like :mod:`jfdi._run`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np

from ._errors import JfdiInputError
from ._io import atomic_write_bytes, atomic_write_text, writable_folder
from ._recorded_rule import StudyRule, model_arrs
from ._timings import Clock, cache_report
from ._validate import FAMILIES

REPLICATES = 16  # healthy calibration runs with noise (jfdi simulate's number)
PHASES = ("calibration", "replay", "identification", "report")  # detection.json's timings


@dataclasses.dataclass
class Detection:
    """What :func:`detect` found (the content of ``detection.json``, plus the residuals).

    - ``detected``, ``alarm`` (s, the data's time, ``None`` without an alarm), ``isolated``
      (class label as in a study's ``isolated`` column, ``"unknown"``, or ``None`` without an
      alarm), ``pattern`` (the states whose isolation residual crossed its threshold).
    - ``families``: per family (``energy``: R_d; ``state``: the isolation residuals), its
      ``alarm``, ``score`` and ``threshold``.
    - ``estimate``: identified candidates (:class:`~jfdi._identify.recorded.Estimate`),
      ordered by cost; ``identification``: how (window, onsets searched) or why not.
    - ``calibration``: how the thresholds were obtained; ``noise``: σ̂ per channel.
    - ``inputs``: per source, ``"recorded"`` or ``"model"``; ``ignored_columns``.
    - ``residuals``: DataFrame of t, R_d, r_<state>, x_H_<state>, score (running max|R_d|),
      r_max_<state> (running max|r_i|); ``measured``: t and the measured states.
    """

    model: str
    source: str
    detected: bool
    alarm: float | None
    isolated: str | None
    pattern: tuple[str, ...]
    families: dict
    estimate: dict
    identification: dict
    calibration: dict
    noise: dict
    inputs: dict
    ignored_columns: tuple[str, ...]
    settings: dict
    residuals: object = dataclasses.field(repr=False)
    measured: dict = dataclasses.field(repr=False)
    fitted: dict | None = dataclasses.field(default=None, repr=False)
    units: dict = dataclasses.field(default_factory=dict, repr=False)  # state -> its unit

    def to_json(self) -> dict:
        """The ``detection.json`` object (NaN as ``null``)."""
        d = {
            "model": self.model,
            "data": self.source,
            "detected": self.detected,
            "alarm": self.alarm,
            "isolated": self.isolated,
            "pattern": list(self.pattern),
            "families": self.families,
            "estimate": {k: e.to_json() for k, e in self.estimate.items()},
            "estimates": [{"parameter": k, **e.to_json()} for k, e in self.estimate.items()],
            "identification": self.identification,
            "calibration": self.calibration,
            "noise": self.noise,
            "inputs": self.inputs,
            "ignored_columns": list(self.ignored_columns),
            "settings": self.settings,
        }
        return _finite(d)


def _finite(v):
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def parse_thresholds(model, given) -> dict:
    """``{family: value}`` (``energy``: J; ``state``: one number or one per state) checked
    into ``{"energy": float, "state": tuple per state}`` (missing families absent); a
    sensed model's ``arr``: one number or one per ARR."""
    out = {}
    arrs = _arr_names(model)
    for family, v in dict(given or {}).items():
        if family not in FAMILIES:
            raise JfdiInputError(
                f"--threshold: unknown family {family!r} (families: {', '.join(FAMILIES)})"
            )
        vals = list(v) if isinstance(v, list | tuple | np.ndarray) else [v]
        if family == "arr" and not arrs:
            raise JfdiInputError(f"--threshold arr: model {model.name!r} has no ARRs")
        each = ("ARR", arrs) if family == "arr" else ("state", tuple(model.state_names))
        if family != "energy" and len(vals) == 1:
            vals = vals * len(each[1])
        want = 1 if family == "energy" else len(each[1])
        if len(vals) != want:
            raise JfdiInputError(
                f"--threshold {family}: needs one number or {want} (one per {each[0]} "
                f"{', '.join(each[1])}), got {len(vals)}"
            )
        for x in vals:
            if isinstance(x, bool) or not isinstance(x, int | float | np.floating | np.integer):
                raise JfdiInputError(f"--threshold {family}: must be a number (got {x!r})")
            if not (math.isfinite(x) and x > 0):
                raise JfdiInputError(f"--threshold {family}: must be a positive number (got {x})")
        out[family] = float(vals[0]) if family == "energy" else tuple(float(x) for x in vals)
    return out


_arr_names = model_arrs  # a sensed model's ARR names (lane order); () without detectors


def _study_thresholds(study, model, rec):
    """A study's resolved thresholds (``jfdi run``'s calibration where they are "auto") and
    its detector settings, checked against the model and the record."""
    from ._study.calibrate import calibrate as calibrate_study
    from ._study.kernel import chunk_size
    from ._study.run import prepare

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
        if isinstance(study.threshold if n == "energy" else study.family(n).threshold, str)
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
    :func:`~jfdi._detect.calibration.calibrate_thresholds`."""
    import jax.numpy as jnp

    from ._detect.calibration import calibrate_thresholds
    from ._simulate.config import Detector, SimConfig
    from ._simulate.defaults import default_max_step
    from ._simulate.single import healthy_summary

    noisy = bool(np.any(sigma > 0))
    n = REPLICATES if noisy else 1
    config = SimConfig.make(rec.horizon, rec.dt, max_step=default_max_step(rec.dt), noise=noisy)
    detector = Detector(
        jnp.asarray(np.inf),
        jnp.zeros((0,)),
        window=int(round(window / rec.dt)),
        form=form,
        bias_correction=bias,
    )
    healthy = healthy_summary(model, sigma, n, config, detector)
    ok = np.asarray(healthy.status) == 0
    if not ok.any():
        raise JfdiInputError(f"{rec.source}: every healthy calibration run failed; check dt")
    arr = None
    if rec.sensed:
        from ._replay.sensed import arr_thresholds

        arr = arr_thresholds(np.asarray(healthy.arr_max)[:, ok]) if healthy.arr_max.size else ()
    if not np.all(np.isfinite(np.asarray(healthy.score)[ok])):  # no energy family
        return math.nan, (math.nan,) * model.n_states, arr, _CALIBRATED.format(n=n)
    cal = calibrate_thresholds(
        np.asarray(healthy.score)[ok],
        np.asarray(healthy.r_max)[:, ok],
        np.asarray(healthy.x_max)[:, ok],
        np.asarray(healthy.energy_in)[ok],
    )
    return cal.detection, cal.isolation, arr, _CALIBRATED.format(n=n)


_CALIBRATED = (
    "calibrated on {n} healthy simulation(s) of the record's horizon, inputs and initial "
    "state at the noise estimated from its first samples (jfdi simulate's rule)"
)


def _thresholds(model, rec, sigma, study, given, window, form, bias):
    """(detection threshold, isolation thresholds, ARR thresholds (``()`` without detectors),
    calibration dict, settings, the study's detection rule or ``None``)."""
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
    from ._simulate.defaults import default_window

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
        calibration["arr"] = dict(zip(_arr_names(model), arr, strict=True))
    if rule is not None:
        calibration["families"] = rule.to_json()
    return thr, iso, tuple(arr), calibration, settings, rule


def _replay_record(play, rec, detector, sigma):
    """``(summary, max|arr| per ARR, trajectory)`` of the residual families over ``rec``."""
    if rec.sensed:
        from ._replay.sensed import replay_sensed

        return replay_sensed(play, rec.readings, _sample_inputs(play, rec), rec.dt, detector, sigma)
    from ._replay.loop import replay

    u = _sample_inputs(play, rec)
    summary, traj = replay(play, rec.states, rec.outputs, u, rec.dt, detector, sigma)
    return summary, np.zeros(0), traj


def _alarm(families) -> float | None:
    """The detection alarm: the energy family's; a sensed model's, the earlier of the energy
    and the ARR families' (the state family only isolates)."""
    times = [families[f]["alarm"] for f in ("energy", "arr") if f in families]
    times = [t for t in times if t is not None]
    return min(times) if times else None


def _isolate(model, summary, arr_max, iso, arr_thr):
    """(pattern, isolated class as a set or ``None``): a sensed model's ARRs over their
    thresholds against the ARR signatures, else the isolation residuals' states against the
    isolation table."""
    if model.detector_names:
        from ._replay.sensed import arr_isolator

        isolator, names = arr_isolator(model)
        values, thresholds = np.asarray(arr_max), np.asarray(arr_thr)
    else:
        from ._bondgraph.signatures import isolation_table
        from ._detect.isolation import Isolator

        isolator = Isolator.of(isolation_table(model), model.parameter_names)
        names, values, thresholds = model.state_names, np.asarray(summary.r_max), np.asarray(iso)
    cls = int(isolator.classify(values[:, None], thresholds)[0])
    pattern = tuple(s for s, r, v in zip(names, values, thresholds, strict=True) if r > v)
    return pattern, isolator.class_set(cls)


def _measured(model, rec, traj) -> dict:
    """t and the measured states (a sensed model: those its readings rebuild) for the
    figure."""
    if not rec.sensed:
        return {"t": rec.t, **{s: rec.states[i] for i, s in enumerate(model.state_names)}}
    if "x_meas" not in traj or traj["x_meas"].shape[1] == 0:
        return {"t": rec.t}
    return {"t": rec.t, **{s: traj["x_meas"][:, i] for i, s in enumerate(model.state_names)}}


def _initial_state(model, rec, sigma) -> np.ndarray:
    """The record's first state: the first sample when noise-free, else a local quadratic
    fit over the first 21 samples (what healthy calibration runs start from); a sensed
    model's, rebuilt from its readings."""
    if rec.sensed:
        from ._replay.sensed import rebuilt_initial_state

        return rebuilt_initial_state(model, rec, sigma)
    n = rec.states.shape[0]
    if not np.any(sigma[:n] > 0):
        return rec.states[:, 0].copy()
    m = min(21, rec.n_samples)
    t = np.arange(m) * rec.dt
    deg = min(2, m - 1)
    return np.array([np.polyval(np.polyfit(t, x[:m], deg), 0.0) for x in rec.states])


def _sample_inputs(play, rec) -> np.ndarray:
    """(source, sample): the recorded column where there is one, else the model's signal."""
    import jax
    import jax.numpy as jnp

    m = len(play.input_names)
    if not m:
        return np.zeros((0, rec.n_samples))
    ts = jnp.arange(rec.n_samples) * rec.dt
    own = np.asarray(jax.vmap(play.inputs)(ts)).reshape(rec.n_samples, m).T
    return np.stack([rec.inputs.get(s, own[k]) for k, s in enumerate(play.input_names)])


def _model(model):
    if isinstance(model, str | Path):
        from ._bondgraph.library import load_model

        return load_model(str(model))
    return model


def _residual_frame(model, rec, traj, running=None):
    import pandas as pd

    cols = {"t": rec.t}
    if "R_d" in traj:
        cols |= _state_columns(model, traj)
    for i, a in enumerate(_arr_names(model) if rec.sensed else ()):
        cols[f"arr_{a}"] = traj["arr"][:, i]
    for i, a in enumerate(_arr_names(model) if "sensitivity" in traj else ()):
        cols[f"sensitivity_arr_{a}"] = traj["sensitivity"][:, i]  # ∂arr/∂θ (directed)
    for family, values in (running or {}).items():
        cols[f"statistic_{family}"] = values
    return pd.DataFrame(cols)


def _state_columns(model, traj) -> dict:
    cols = {"R_d": traj["R_d"]}
    for i, s in enumerate(model.state_names):
        cols[f"r_{s}"] = traj["r"][:, i]
    for i, s in enumerate(model.state_names):
        cols[f"x_H_{s}"] = traj["x_H"][:, i]
    cols["score"] = traj["score"]
    for i, s in enumerate(model.state_names):
        cols[f"r_max_{s}"] = traj["r_max"][:, i]
    return cols


def _stamp(rec, t_rel: float) -> float | None:
    """The record's time stamp of the sample at ``t_rel`` s after its first (NaN: None)."""
    if not math.isfinite(t_rel):
        return None
    return float(rec.t[int(round(t_rel / rec.dt))])


def _first_over(rec, r, thresholds) -> float | None:
    """The record's time of the first sample where any |r_i| (sample, i) exceeds its
    threshold (``None``: never)."""
    if r.shape[1] == 0:
        return None
    over = np.any(np.abs(r) > np.asarray(thresholds)[None, :], axis=1)
    return float(rec.t[int(np.argmax(over))]) if over.any() else None


def _arr_family(model, rec, arr_max, traj, arr_thr) -> dict:
    """The ARR family: alarm (the first |arr| over its threshold), score (max|arr|) and
    threshold, per ARR."""
    names = _arr_names(model)
    return {
        "alarm": _first_over(rec, traj["arr"], arr_thr),
        "score": {a: float(v) for a, v in zip(names, arr_max, strict=True)},
        "threshold": {a: float(v) for a, v in zip(names, arr_thr, strict=True)},
    }


def _families(model, rec, summary, traj, thr, iso, arr_max=None, arr_thr=()):
    names = model.state_names
    arr = {"arr": _arr_family(model, rec, arr_max, traj, arr_thr)} if rec.sensed else {}
    if rec.sensed and "R_d" not in traj:
        return arr
    state_alarm = _first_over(rec, traj["r"], iso) if names else None
    return {
        "energy": {
            "alarm": _stamp(rec, float(summary.alarm)),
            "score": float(summary.score),
            "threshold": float(thr),
        },
        "state": {
            "alarm": state_alarm,
            "score": {s: float(v) for s, v in zip(names, summary.r_max, strict=True)},
            "threshold": {s: float(v) for s, v in zip(names, iso, strict=True)},
        },
    } | arr


def channel_candidates(model, pattern) -> list[str]:
    """The sensor and actuator faults (``NAME:MODE``, the modes a fit sizes) whose residual
    signature is ``pattern``: the states whose isolation residual crossed, or a sensed
    model's ARRs (``jfdi._bondgraph.fault_signatures``)."""
    from ._bondgraph.fault_signatures import fault_signatures
    from ._identify.recorded import IDENTIFIED_ACTUATOR_MODES, IDENTIFIED_SENSOR_MODES

    if not pattern:
        return []
    sensed = bool(model.detector_names)
    family, want = ("arr", set(pattern)) if sensed else ("state", {f"r_{s}" for s in pattern})
    sensors, actuators = fault_signatures(model)
    out = []
    identified = ((sensors, IDENTIFIED_SENSOR_MODES), (actuators, IDENTIFIED_ACTUATOR_MODES))
    for faults, modes in identified:
        out += [f"{n}:{m}" for n, sig in faults.items() if set(sig[family]) == want for m in modes]
    return out


def _identification(model, rec, cls_set, pattern, alarm, sigma, onset_window, fit_window):
    """(estimates by cost, the identification dict, the best fit's channels or None): the
    isolated class's parameters and the sensor and actuator faults of the same pattern."""
    from ._identify.recorded import fitted_channels, identify_recording

    if alarm is None:
        return {}, {"skipped": "no alarm"}, None
    cands = sorted(cls_set or ()) + channel_candidates(model, pattern)
    if not cands:
        return {}, {"skipped": "the isolated class is unknown"}, None
    est = identify_recording(
        model,
        rec,
        cands,
        alarm=alarm,
        onset_window=onset_window,
        fit_window=fit_window,
        sigma=sigma,
    )
    info = {
        "candidates": cands,
        "method": "abrupt fault (a parameter's value, a sensor's bias or gain, a source's "
        "gain or offset); Levenberg-Marquardt on its size and the window's initial state "
        "through the RK4 plant; onset profiled on the samples (coarse to fine)",
        "window": list(est[0].window),
        "onset_range": list(est[0].onset_range),
        "onset_window": onset_window,
        "fit_window": fit_window,
    }
    fitted = fitted_channels(rec, est[0])
    if rec.sensed:  # the fitted readings as the states they rebuild (the figure's)
        from ._identify.recorded import rebuilt_states

        fitted["channels"] = rebuilt_states(model, fitted["channels"])
    return {e.parameter: e for e in est}, info, fitted


def detect(
    model,
    data,
    *,
    out=None,
    study=None,
    thresholds: dict | None = None,
    window: float | None = None,
    form: str | None = None,
    bias_correction: bool | None = None,
    fit_window: float | None = None,
    onset_window: float | None = None,
    identify: bool = True,
) -> Detection:
    """Detect, isolate and identify a fault in recorded measurements.

    **Arguments:**

    - ``model``: a model or a built-in name / model file; ``data``: a DataFrame or a CSV or
      Parquet path (columns: see ``jfdi._replay.recording``).
    - ``out``: a folder to write ``residuals.parquet``, ``detection.json`` and
      ``figures/detection.png`` into (nothing is written when any check fails).
    - ``study``: a study (file, name or :class:`Study`) whose resolved thresholds and
      detector settings to use; ``thresholds``: ``{"energy": J, "state": J or one per
      state}``, overriding; without either, calibrated on healthy simulations at the noise
      estimated from the record's first 10 %.
    - ``window``, ``form``, ``bias_correction``: the isolation residuals' restart window (s,
      default T/10), form and the noise-bias correction (default: the study's, else
      ``"measured"``, off).
    - ``fit_window``, ``onset_window``, ``identify``: identification (see
      ``jfdi._identify.recorded``).

    **Returns:** a :class:`Detection`.
    """
    import jax.numpy as jnp

    from . import _validate as V
    from ._detect.isolation import class_label
    from ._replay.inputs import RecordedInputs
    from ._replay.noise import ESTIMATOR, lead_sigma
    from ._replay.recording import channel_names, read_recording
    from ._simulate.config import Detector

    clock = Clock()
    model = _model(model)
    if out is not None:
        check_out(out)
    rec = read_recording(model, data)
    if window is not None:
        try:
            V.window(window, rec.dt, rec.horizon)
        except V.Invalid as e:
            raise JfdiInputError(f"window: {e}") from None
    sigma = lead_sigma(rec.channels)
    play = RecordedInputs.of(model, rec, x0=_initial_state(model, rec, sigma))
    with clock.phase("calibration"):
        thr, iso, arr_thr, calibration, settings, rule = _thresholds(
            play, rec, sigma, study, thresholds, window, form, bias_correction
        )
    detector = Detector(
        jnp.asarray(thr, float),
        jnp.zeros((0,)),
        window=int(round(settings["window"] / rec.dt)),
        form=settings["form"],
        bias_correction=settings["bias"],
        families=() if rule is None else rule.loop_families(model, rec.dt),
    )
    with clock.phase("replay"):
        summary, arr_max, traj = _replay_record(play, rec, detector, sigma)
    families = _families(model, rec, summary, traj, thr, iso, arr_max, arr_thr)
    running = {}
    if rule is not None:
        running, peaks = rule.apply(families, traj, rec, detector.window, lambda t: _stamp(rec, t))
        settings["detect"] = list(rule.detect)
    alarm = _alarm(families) if rule is None else rule.alarm(families)
    if rule is not None and rule.joint:
        pattern, cls_set = rule.isolate(
            model, families, summary.r_max, iso, peaks, _arr_names(model)
        )
    else:
        pattern, cls_set = _isolate(model, summary, arr_max, iso, arr_thr)
    cls_set = cls_set if alarm is not None else None
    isolated = None if alarm is None else ("unknown" if cls_set is None else class_label(cls_set))
    estimate, ident, fitted = ({}, {"skipped": "not asked"}, None)
    if identify:
        with clock.phase("identification"):
            estimate, ident, fitted = _identification(
                model, rec, cls_set, pattern, alarm, sigma, onset_window, fit_window
            )
    settings |= {"fit_window": fit_window, "onset_window": onset_window}
    det = Detection(
        model=model.name,
        source=rec.source,
        detected=alarm is not None,
        alarm=alarm,
        isolated=isolated,
        pattern=pattern,
        families=families,
        estimate=estimate,
        identification=ident,
        calibration=calibration,
        noise={
            "estimator": ESTIMATOR,
            "sigma": dict(zip(channel_names(model), map(float, sigma), strict=True)),
        },
        inputs=play.input_sources(),
        ignored_columns=rec.ignored,
        settings=settings,
        residuals=_residual_frame(model, rec, traj, running),
        measured=_measured(model, rec, traj),
        fitted=fitted,
        units=dict(zip(model.state_names, model.state_units(), strict=True)),
    )
    if out is not None:
        write_outputs(det, out, clock)
    return det


def identify(
    model,
    data,
    candidates,
    *,
    alarm: float | None = None,
    onset_window: float | None = None,
    fit_window: float | None = None,
    grid: int | None = None,
    max_steps: int | None = None,
):
    """Identify an abrupt fault of each candidate parameter in recorded data.

    - ``model``: a model or a built-in name / model file; ``data``: a DataFrame or a path.
    - ``candidates``: parameter names, or sensor / source faults ``NAME:MODE`` (sensor
      ``bias`` or ``gain``, source ``gain`` or ``offset``), or one of them.
    - ``alarm``: the alarm time (s); onsets are searched in ``onset_window`` before it and the
      fit runs ``fit_window`` past it (default: to the end). Without an alarm the whole record
      is searched.
    - ``grid``, ``max_steps``: onsets fitted side by side per profile level (16) and
      Levenberg–Marquardt steps per fit (16).

    **Returns:** a list of :class:`~jfdi._identify.recorded.Estimate`, best (lowest cost) first.
    """
    from ._identify.recorded import identify_recording
    from ._replay.recording import read_recording

    model = _model(model)
    rec = read_recording(model, data)
    cands = [candidates] if isinstance(candidates, str) else list(candidates)
    kw = {k: v for k, v in (("grid", grid), ("max_steps", max_steps)) if v is not None}
    return identify_recording(
        model, rec, cands, alarm=alarm, onset_window=onset_window, fit_window=fit_window, **kw
    )


def check_out(out) -> None:
    """Refuse an output folder that cannot be written (before anything is computed)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise JfdiInputError(f"--out {out}: exists and is not a folder")
    writable_folder(out, "--out")


def write_outputs(det: Detection, out, clock: Clock | None = None) -> None:
    """The three files, each built in memory first and then written atomically;
    ``detection.json`` with the run's ``compilation_cache`` and ``timings`` where a ``clock``
    timed it (see ``jfdi._timings``)."""
    from ._report.detection import detection_png

    out = Path(out)
    with contextlib.nullcontext() if clock is None else clock.phase("report"):
        buf = io.BytesIO()
        det.residuals.to_parquet(buf, index=False)
        png = detection_png(det)
    d = det.to_json()
    if clock is not None:
        d["compilation_cache"] = cache_report(clock)
        d["timings"] = clock.timings(PHASES)
    text = json.dumps(d, indent=2, allow_nan=False) + "\n"
    atomic_write_bytes(out / "residuals.parquet", buf.getvalue())
    atomic_write_text(out / "detection.json", text)
    atomic_write_bytes(out / "figures" / "detection.png", png)
