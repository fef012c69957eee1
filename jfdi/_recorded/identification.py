"""Identification on a recorded fault: the candidates of an isolated class and pattern (its
parameters, and the sensor and actuator faults whose residual signature is the pattern), fitted
by :func:`jfdi._identify.recorded.identify_recording`."""

from __future__ import annotations


def channel_candidates(model, pattern) -> list[str]:
    """The sensor and actuator faults (``NAME:MODE``, the modes a fit sizes) whose residual
    signature is ``pattern``: the states whose state residual crossed, or a sensed
    model's ARRs (``jfdi._bondgraph.fault_signatures``)."""
    from .._bondgraph.fault_signatures import fault_signatures
    from .._registry import TARGET_REGISTRY

    if not pattern:
        return []
    sensed = bool(model.detector_names)
    family, want = ("arr", set(pattern)) if sensed else ("state", {f"r_{s}" for s in pattern})
    out = []
    for target, faults in fault_signatures(model).items():
        modes = TARGET_REGISTRY[target].identified
        out += [f"{n}:{m}" for n, sig in faults.items() if set(sig[family]) == want for m in modes]
    return out


def identify_isolated(model, rec, cls_set, pattern, alarm, sigma, onset_window, fit_window):
    """(estimates by cost, the identification dict, the best fit's channels or None): the
    isolated class's parameters and the sensor and actuator faults of the same pattern."""
    from .._identify.recorded import fitted_channels, identify_recording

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
        from .._identify.recorded import rebuilt_states

        fitted["channels"] = rebuilt_states(model, fitted["channels"])
    return {e.parameter: e for e in est}, info, fitted
