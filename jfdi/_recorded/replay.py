"""The residual families replayed over a recording: its first state, its inputs per sample
(the recorded column, else the model's signal), the replay (a sensed model's over its
readings, :mod:`jfdi._replay.sensed`; else over the measured states, :mod:`jfdi._replay.loop`),
and the trajectories as the figure's measured states and ``residuals.parquet``'s frame."""

from __future__ import annotations

import numpy as np


def model_arrs(model) -> tuple[str, ...]:
    """A sensed model's ARR names, in the replay's lane order (``()`` without detectors)."""
    if not model.detector_names:
        return ()
    from .._bondgraph.arrs import derive_arrs

    return derive_arrs(model).names


def replay_record(play, rec, detector, sigma):
    """``(summary, trajectory)`` of the residual families over ``rec`` (each family's
    per-component maxima come from its trajectory: ``decision.peaks``)."""
    u = _sample_inputs(play, rec)
    if rec.sensed:
        from .._replay.sensed import replay_sensed

        summary, _, traj = replay_sensed(play, rec.readings, u, rec.dt, detector, sigma)
        return summary, traj
    from .._replay.loop import replay

    return replay(play, rec.states, rec.outputs, u, rec.dt, detector, sigma)


def measured_states(model, rec, traj) -> dict:
    """t and the measured states (a sensed model: those its readings rebuild) for the
    figure."""
    if not rec.sensed:
        return {"t": rec.t, **{s: rec.states[i] for i, s in enumerate(model.state_names)}}
    if "x_meas" not in traj or traj["x_meas"].shape[1] == 0:
        return {"t": rec.t}
    return {"t": rec.t, **{s: traj["x_meas"][:, i] for i, s in enumerate(model.state_names)}}


def initial_state(model, rec, sigma) -> np.ndarray:
    """The record's first state: the first sample when noise-free, else a local quadratic
    fit over the first 21 samples (what healthy calibration runs start from); a sensed
    model's, rebuilt from its readings."""
    if rec.sensed:
        from .._replay.sensed import rebuilt_initial_state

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

    from .._replay.padding import padded_length

    m, n = len(play.input_names), rec.n_samples
    if not m:
        return np.zeros((0, n))
    # On the padded grid: one program for every record length in a bucket.
    ts = jnp.arange(padded_length(n)) * rec.dt
    own = np.asarray(jax.vmap(play.inputs)(ts)).reshape(-1, m).T[:, :n]
    return np.stack([rec.inputs.get(s, own[k]) for k, s in enumerate(play.input_names)])


def residual_frame(model, rec, traj, running=None):
    """``residuals.parquet``'s frame: t, the state families' columns, the ARRs (and their
    sensitivities), and each study-rule family's running statistic."""
    import pandas as pd

    cols = {"t": rec.t}
    if "R_d" in traj:
        cols |= _state_columns(model, traj)
    from .._registry import FAMILIES, REGISTRY
    from .._simulate.single import family_columns

    # The families of per-component thresholds (the measured states' are above).
    cols |= family_columns(
        model, traj, [f for f in FAMILIES if REGISTRY[f].pattern == "components"]
    )
    for i, a in enumerate(model_arrs(model) if "sensitivity" in traj else ()):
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
