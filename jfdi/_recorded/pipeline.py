"""Detection, isolation and identification on recorded data, end to end (``jfdi detect``,
:func:`detect`, :func:`identify`): read and check the record, obtain the thresholds (given, a
study's, or calibrated on healthy simulations at the record's estimated noise), replay the
residual families over it, isolate, identify the isolated class's parameters, and write
``residuals.parquet``, ``detection.json`` and ``figures/detection.png``."""

from __future__ import annotations

from pathlib import Path

from .._errors import JfdiInputError
from .._registry import ISOLATING, MONITORED
from .._timings import Clock
from .decision import default_alarm, default_isolation, family_results, stamp
from .identification import identify_isolated
from .replay import initial_state, measured_states, replay_record, residual_frame
from .result import Detection, check_out, write_outputs
from .thresholds import resolve_thresholds


def _check_families_run(model) -> None:
    """Refuse a model on which no residual family runs (nothing could detect a fault)."""
    from .._simulate.families import family_availability

    why = family_availability(model)
    if all(v is not None for v in why.values()):
        reasons = "; ".join(dict.fromkeys(why.values()))
        raise JfdiInputError(f"model {model.name!r}: no residual family runs on it ({reasons})")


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
    - ``window``, ``form``, ``bias_correction``: the state residuals' restart window (s,
      default T/10), form and the noise-bias correction (default: the study's, else
      ``"measured"``, off).
    - ``fit_window``, ``onset_window``, ``identify``: identification (see
      ``jfdi._identify.recorded``).

    **Returns:** a :class:`Detection`.
    """
    import jax.numpy as jnp

    from .. import _validate as V
    from .._detect.families import part_options
    from .._detect.isolation import class_label
    from .._replay.inputs import RecordedInputs
    from .._replay.noise import ESTIMATOR, lead_sigma
    from .._replay.recording import channel_names, read_recording
    from .._simulate.config import Detector

    clock = Clock()
    model = _model(model)
    _check_families_run(model)
    if out is not None:
        check_out(out)
    rec = read_recording(model, data)
    if window is not None:
        try:
            V.window(window, rec.dt, rec.horizon)
        except V.Invalid as e:
            raise JfdiInputError(f"window: {e}") from None
    sigma = lead_sigma(rec.channels)
    play = RecordedInputs.of(model, rec, x0=initial_state(model, rec, sigma))
    with clock.phase("calibration"):
        thresholds, calibration, settings, rule = resolve_thresholds(
            play, rec, sigma, study, thresholds, window, form, bias_correction
        )
    detector = Detector(
        jnp.asarray(thresholds[MONITORED], float),
        jnp.zeros((0,)),
        # Data, not a constant of the program: a tenth of each record by default.
        window=jnp.asarray(int(round(settings["window"] / rec.dt)), jnp.int32),
        form=settings["form"],
        bias_correction=settings["bias"],
        families=() if rule is None else rule.loop_families(model, rec.dt),
        residuals=() if rule is None else tuple(rule.detect),
        options=() if rule is None else part_options(rule.settings),
    )
    with clock.phase("replay"):
        summary, traj = replay_record(play, rec, detector, sigma)
    families = family_results(model, rec, summary, traj, thresholds)
    running = {}
    if rule is not None:
        running, peaks = rule.apply(families, traj, rec, detector.window, lambda t: stamp(rec, t))
        settings["detect"] = list(rule.detect)
    alarm = default_alarm(families) if rule is None else rule.alarm(families)
    if rule is not None and rule.joint:
        iso = thresholds[ISOLATING]
        pattern, cls_set = rule.isolate(model, families, summary.r_max, iso, peaks)
    else:
        pattern, cls_set = default_isolation(model, families)
    cls_set = cls_set if alarm is not None else None
    isolated = None if alarm is None else ("unknown" if cls_set is None else class_label(cls_set))
    estimate, ident, fitted = ({}, {"skipped": "not asked"}, None)
    if identify:
        with clock.phase("identification"):
            estimate, ident, fitted = identify_isolated(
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
        residuals=residual_frame(model, rec, traj, running),
        measured=measured_states(model, rec, traj),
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
    from .._identify.recorded import identify_recording
    from .._replay.recording import read_recording

    model = _model(model)
    rec = read_recording(model, data)
    cands = [candidates] if isinstance(candidates, str) else list(candidates)
    kw = {k: v for k, v in (("grid", grid), ("max_steps", max_steps)) if v is not None}
    return identify_recording(
        model, rec, cands, alarm=alarm, onset_window=onset_window, fit_window=fit_window, **kw
    )


def _model(model):
    if isinstance(model, str | Path):
        from .._bondgraph.library import load_model

        return load_model(str(model))
    return model
