"""The golden cases: small float64 runs of the paper study, the three-tank study and
``jfdi simulate`` on the DC motor, whose outputs are pinned in ``tests/golden/``."""

from __future__ import annotations

from pathlib import Path

from helpers import run_cli

import jfdi

# name -> (built-in study, overrides): small sizes, every code path of the study kernel.
STUDIES = {
    "paper_dc_motor": ("paper_dc_motor", dict(scenarios=48, calibration=32, examples=())),
    "three_tank": ("three_tank", dict(scenarios=40, calibration=24)),
    "paper_bias_parallel": (
        "paper_dc_motor",
        dict(
            scenarios=24,
            calibration=16,
            examples=(),
            t_end=4.0,
            onset=(1.0, 3.0),
            bias_correction=True,
            form="parallel",
        ),
    ),
}

# name -> jfdi simulate arguments
SIMULATE = {
    "simulate_dc_motor_noisy": "dc_motor --t-end 2 --dt 0.01 --fault b=1.0@1.0 --noise 0.001 "
    "--seed 7".split(),
    "simulate_dc_motor_drift_parallel": "dc_motor --t-end 2 --dt 0.005 --fault Ra=1.5@0.5:1.5 "
    "--parallel".split(),
}


def run_study_case(name: str, out: Path) -> Path:
    study, overrides = STUDIES[name]
    s = jfdi.load_study(study).replace(**overrides)
    jfdi.run_study(s, out, progress=False, log=lambda *a: None)
    return out


def run_simulate_case(name: str, out: Path) -> Path:
    p = run_cli("simulate", *SIMULATE[name], "--out", str(out))
    assert p.returncode == 0, p.stderr
    return out


# name -> (model, fault (param, factor of nominal, onset), noise, detector overrides): the
# replay of recorded samples (``jfdi detect``'s residuals) over data the loop simulated once
# and stored beside the outputs, so the pinned outputs depend on the replay alone.
REPLAY = {
    "replay_dc_motor_noisy": ("dc_motor", ("b", 1.5, 1.0), 1e-3, {}),
    "replay_dc_motor_parallel": ("dc_motor", ("Ra", 1.3, 0.6), 0.0, {"form": "parallel"}),
    "replay_dc_motor_sensed": ("dc_motor_sensed", ("J", 1.4, 0.8), 1e-3, {}),
    "replay_three_tank_sensed": ("three_tank_sensed", ("R12", 1.5, 1.0), 1e-4, {}),
    "replay_friction_rig_directed": (
        "friction_rig",
        ("friction", 3.0, 1.0),
        1e-3,
        {"directed": "friction"},
    ),
}


def _replay_detector(model, dt: float, overrides: dict):
    from jfdi._detect.families import FamilySettings, family_detector

    over = dict(overrides)
    directed = over.pop("directed", None)
    families = ()
    if directed is not None:
        from jfdi._bondgraph.arrs import derive_arrs

        n = len(derive_arrs(model).names)
        s = FamilySettings(statistic="directed", parameter=directed, magnitude=0.5)
        families = (family_detector("arr", s, float("inf"), (1.0,) * n, dt, nominal=model.params),)
    import jax.numpy as jnp

    grid = jnp.asarray([0.01, 0.03, 0.1])
    return jfdi.Detector(jnp.asarray(0.05), grid, window=40, families=families, **over)


def replay_inputs(name: str) -> dict:
    """The recorded samples of replay case ``name`` (numpy arrays), simulated once."""
    import numpy as np

    from jfdi._scenario.scenario import make_scenario

    model_name, (param, factor, onset), noise, _ = REPLAY[name]
    model = jfdi.load_model(model_name)
    fault = jfdi.FaultSpec(param, factor * float(model.params[param]), onset)
    scenario = make_scenario(model, [fault], noise=noise, seed=3)
    config = jfdi.SimConfig.make(2.0, 0.01, noise=noise > 0)
    sensed = bool(model.detector_names)
    names = ("readings", "u") if sensed else ("x_meas", "y_meas", "u")
    detector = _replay_detector(model, 0.01, {})
    _, traj = jfdi.simulate(model, scenario, config, detector, record=names)
    return {k: np.asarray(traj[k]).T for k in names}


def run_replay_case(name: str, data: dict) -> dict:
    """The replay's outputs on ``data`` (from :func:`replay_inputs`), flat numpy arrays."""
    import numpy as np

    from jfdi._replay.loop import replay
    from jfdi._replay.sensed import replay_sensed

    model_name, _, noise, overrides = REPLAY[name]
    model = jfdi.load_model(model_name)
    det = _replay_detector(model, 0.01, overrides)
    if model.detector_names:
        sigma = np.full(len(model.detector_names), noise)
        summary, arr_max, traj = replay_sensed(model, data["readings"], data["u"], 0.01, det, sigma)
        out = {"arr_max": arr_max}
    else:
        sigma = np.full(model.n_states + model.n_inputs, noise)
        summary, traj = replay(model, data["x_meas"], data["y_meas"], data["u"], 0.01, det, sigma)
        out = {}
    for f in ("alarm", "score", "r_max", "energy_in", "rd_final"):
        out[f"summary_{f}"] = np.asarray(getattr(summary, f))
    return out | {f"traj_{k}": np.asarray(v) for k, v in traj.items()}
