"""Sensed bond graphs no one here designed (issue 21): default state names, states away from
zero, random junction structures with detectors on random junctions.

Oracles: scipy's DOP853 at tight tolerance for the plant (not the project's integrator); the
ARR expressions' own symbols (every one must be a parameter, a reading, a source, a first
derivative of one or an integrated variable); the classes as a partition of the parameters.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from helpers import run_cli, to_toml
from hypothesis import event, example, given, note, settings, strategies as st
from scipy.integrate import solve_ivp
from strategies import sensed_models

import jfdi
from jfdi._bondgraph import arrs as A, symbols as S
from jfdi._simulate.families import available_families

RANDOM = Path(__file__).parent / "models" / "random"
# HYPOTHESIS_PROFILE=thorough: 40 times the suite's example counts (the long harness run).
LONG = os.environ.get("HYPOTHESIS_PROFILE") == "thorough"


def _examples(n: int) -> int:
    return 40 * n if LONG else n


def _three_tank_default_names() -> dict:
    """The shipped three-tank model with level sensors on the first and last tank, every
    storage without ``state`` (the state is named like its parameter)."""
    j = ["t1", "p12", "t2", "p23", "t3"]
    elements = {n: {"type": "0" if n.startswith("t") else "1"} for n in j}
    elements |= {
        "Q": {"type": "Sf", "value": 1.0},
        "C1": {"type": "C", "value": 2.0, "initial": 0.5},
        "C2": {"type": "C", "value": 1.5},
        "C3": {"type": "C", "value": 1.0, "initial": 0.2},
        "R12": {"type": "R", "value": 1.0},
        "R23": {"type": "R", "value": 1.5},
        "Rout": {"type": "R", "value": 2.0},
        "h1": {"type": "De"},
        "h3": {"type": "De"},
    }
    bonds = [["Q", "t1"], ["t1", "C1"], ["t1", "p12"], ["p12", "R12"], ["p12", "t2"]]
    bonds += [["t2", "C2"], ["t2", "p23"], ["p23", "R23"], ["p23", "t3"], ["t3", "C3"]]
    bonds += [["t3", "Rout"], ["t1", "h1"], ["t3", "h3"]]
    return {"name": "three_tank_defaults", "bonds": bonds, "elements": elements}


def _gyrator_loops() -> dict:
    """Two electrical loops coupled by a gyrator, one current sensor, default state names."""
    elements = {
        "a": {"type": "1"},
        "b": {"type": "1"},
        "V": {"type": "Se", "signal": "sine", "value": 0.0, "amplitude": 1.0, "frequency": 1.0},
        "L1": {"type": "I", "value": 0.5},
        "R1": {"type": "R", "value": 1.0},
        "GY": {"type": "GY", "value": 0.8},
        "L2": {"type": "I", "value": 0.3, "initial": 0.1},
        "R2": {"type": "R", "value": 2.0},
        "i": {"type": "Df"},
    }
    bonds = [["V", "a"], ["a", "L1"], ["a", "R1"], ["a", "GY"], ["GY", "b"], ["b", "L2"]]
    bonds += [["b", "R2"], ["a", "i"]]
    return {"name": "gyrator_loops", "bonds": bonds, "elements": elements}


def _rlc_charged() -> dict:
    """A series RLC circuit with a current sensor and an initial capacitor charge."""
    elements = {
        "s": {"type": "1"},
        "V": {"type": "Se", "signal": "sine", "value": 0.0, "amplitude": 1.0, "frequency": 2.0},
        "R1": {"type": "R", "value": 2.0},
        "L1": {"type": "I", "value": 0.1},
        "C1": {"type": "C", "value": 0.01, "initial": 0.005},
        "i": {"type": "Df"},
    }
    bonds = [["V", "s"], ["s", "R1"], ["s", "L1"], ["s", "C1"], ["s", "i"]]
    return {"name": "rlc_charged", "bonds": bonds, "elements": elements}


def _check_arrs(model) -> jfdi.IsolationTable:
    """The table answers; every ARR reads only what a realised relation may read; the ARR
    classes partition the parameters."""
    table = jfdi.isolation_table(model)
    sm = A.derive_arrs(model.graph).model
    known = [*sm.readings.values(), *sm.inputs.values()]
    for a in A.derive_arrs(model.graph).arrs:
        allowed = set(sm.params.values()) | set(known) | {A.D(q) for q in known}
        allowed |= {A.smoothed(q) for q in sm.readings.values()} | {s for s, *_ in a.states}
        for expr in (a.integrand, a.potential, *(h for _, h, *_ in a.states)):
            assert expr.free_symbols <= allowed, (a.name, expr)
    flat = [p for c in table.arr_classes for p in c]
    assert sorted(flat) == sorted(model.parameter_names)
    return table


@pytest.mark.parametrize("data", [_three_tank_default_names(), _gyrator_loops()])
def test_default_state_names_give_a_table(data, tmp_path):
    model = jfdi.BondGraph.from_dict(data).to_model()
    table = _check_arrs(model)
    assert table.arrs
    path = tmp_path / "m.toml"
    path.write_text(to_toml(data))
    p = run_cli("table", path)
    assert p.returncode == 0, p.stderr
    if data["name"] == "three_tank_defaults":  # a state named like its parameter
        assert "state(C2)" in p.stdout


@pytest.mark.parametrize(
    "path",
    [*sorted(RANDOM.glob("keyerror_*.toml")), RANDOM / "derivative_denominator.toml"],
    ids=lambda p: p.stem,
)
def test_random_models_that_asked_for_unrealised_derivatives(path):
    # Each asked, before, for the derivative of a state its ARR never realised (KeyError);
    # derivative_denominator's realisation divided by a reading's derivative (a modulated
    # TF), which sympy's Poly refused with a traceback: that causality is not taken now.
    _check_arrs(jfdi.load_model(path))


def test_derivation_budget_is_a_one_line_error(monkeypatch):
    monkeypatch.setattr(A, "MAX_REALISATIONS", 3)
    A._derive.cache_clear()
    try:
        with pytest.raises(jfdi.ModelError, match="tried over 3 causalities") as e:
            jfdi.derive_arrs(jfdi.load_bond_graph("three_tank_sensed"))
        assert "\n" not in str(e.value)
    finally:
        A._derive.cache_clear()


def test_a_bilinear_block_is_not_handed_to_sympy():
    x, y, a = (S.symbol(S.STATE, n) for n in "xya")
    # x·y = a, x + y = 1: two solutions; a linear solve cannot, and nothing else is tried.
    assert A._solve_block([x * y - a, x + y - 1], [x, y], A._Work()) is None
    assert A._solve_block([x + y - a, x - y], [x, y], A._Work()) == {x: a / 2, y: a / 2}


def test_a_branch_choice_is_not_a_causal_solution():
    # x·(1 − c·e) = 0 is x = 0 or c·e = 1: healthy data may lie on either branch.
    x, e, c = S.symbol(S.STATE, "x"), S.symbol(S.READING, "e"), S.symbol(S.PARAMETER, "c")
    assert A._solve_one(x - c * e * x, x, A._Work()) is None
    assert A._solve_one(x - c * x, x, A._Work()) == 0  # a constant coefficient: x = 0 only
    assert A._solve_one(x - c * e * x - 1, x, A._Work()) == 1 / (1 - c * e)
    z = S.symbol(S.STATE, "z")
    assert A._solve_block([x - c * z, z - e * x], [x, z], A._Work()) is None
    assert A._solve_block([x - c * z, z - c * x + e], [x, z], A._Work()) is not None


class _NoReference(Exception):
    """scipy finds no solution of the plant (a singular point: a state-modulated TF or GY
    whose modulating state reaches 0 divides by it): the draw checks nothing."""


def _scipy_readings(model, params, t):
    """The readings of ``model`` with ``params`` at times ``t``: the plant by scipy DOP853
    (rtol 1e-11), the readings from the exact states."""
    # One compiled right-hand side (inputs inside): scipy calls it thousands of times.
    f = jax.jit(lambda tt, x: model.vector_field(x, model.inputs(tt), params))

    def rhs(tt, x):
        return np.asarray(f(tt, x))

    sol = solve_ivp(
        rhs, (t[0], t[-1]), np.asarray(model.x0), "DOP853", t_eval=t, rtol=1e-11, atol=1e-13
    )
    if not sol.success:
        raise _NoReference(sol.message)
    xs = [jnp.asarray(v) for v in sol.y]
    us = jax.vmap(model.inputs, out_axes=1)(jnp.asarray(t))  # (input, sample)
    us = [us[k] for k in range(model.n_inputs)]
    rates = model.input_rates(jnp.asarray(t))
    lanes = model.detector_lanes(xs, us, params, [jnp.asarray(r) for r in rates])
    return {n: np.asarray(v) for n, v in zip(model.detector_names, lanes, strict=True)}


def _arr_peaks(model, readings, t) -> dict:
    frame = pd.DataFrame({"t": t, **readings})
    det = jfdi.detect(model, frame, thresholds={"arr": 1e300}, identify=False)
    cols = [c for c in det.residuals.columns if c.startswith("arr_") and "max" not in c]
    return {c[4:]: float(np.max(np.abs(det.residuals[c]))) for c in cols}


def _state_family_peaks(model, readings, t) -> dict:
    """max|R_d| and max|r_i| of the replay where the readings determine every state
    (``{}`` where they do not)."""
    frame = pd.DataFrame({"t": t, **readings})
    det = jfdi.detect(model, frame, thresholds={"energy": 1e300, "arr": 1e300}, identify=False)
    cols = ["R_d", *(f"r_{s}" for s in model.state_names)]
    if "R_d" not in det.residuals:
        return {}
    return {c: float(np.max(np.abs(det.residuals[c]))) for c in cols}


def test_charged_rlc_arr_stays_at_its_floor():
    # A healthy run from a charged capacitor: the ARR integrates the charge from the
    # current, whose trapezoid error dt²/12·(i'(t) − i'(0)) was a lasting offset.
    model = jfdi.BondGraph.from_dict(_rlc_charged()).to_model()
    t = np.arange(0.0, 3.0 + 1e-9, 1e-3)
    healthy = _arr_peaks(model, _scipy_readings(model, model.params, t), t)["i"]
    faulty_params = dict(model.params) | {"C1": model.params["C1"] * 1.5}
    faulty = _arr_peaks(model, _scipy_readings(model, faulty_params, t), t)["i"]
    assert faulty > 1e-3
    # The floor is the plain trapezoid's O(dt²) at restart samples (≈2e-5 of the fault's
    # response); the charge's lasting offset made it ≈2.3e-4 before (and a drift unrestarted).
    assert healthy < 5e-5 * faulty, (healthy, faulty)


@settings(max_examples=_examples(6))
@given(data=sensed_models(max_junctions=3, max_detectors=2))
def test_random_sensed_models_answer_or_refuse(data):
    note(to_toml(data))
    try:
        model = jfdi.BondGraph.from_dict(data).to_model()
    except jfdi.JfdiInputError as e:
        assert "\n" not in str(e)
        return
    try:
        _check_arrs(model)
    except jfdi.JfdiInputError as e:
        assert "\n" not in str(e)


def test_arr_cancellation_names_the_parameter():
    # The sensed motor's ia+w relation eliminates k·φ_e between 1a and 1m: k is in its
    # equations, not in the relation.
    table = jfdi.isolation_table(jfdi.load_model("dc_motor_sensed"))
    assert set(table.arr_cancellations) == {"k"} and "ia+w" in table.arr_cancellations["k"]
    assert table.to_json()["arr_cancellations"] == table.arr_cancellations
    assert "cancellations" not in table.to_json()  # no state-table disagreement here


@st.composite
def _smooth_sensed_models(draw):
    """Random sensed models with smooth sources (constant, sine): a jump between samples
    leaves dt·Δu·(θ − ½) in a residual per edge (README), which is no floor."""
    data = draw(sensed_models(max_junctions=3, max_detectors=2))
    for e in data["elements"].values():
        if e["type"] in ("Se", "Sf") and e["signal"] in ("step", "square"):
            e["signal"] = "sine"
            e.setdefault("amplitude", 1.0)
            e.setdefault("frequency", 1.0)
            e.pop("before", None), e.pop("at", None)
    return data


@settings(max_examples=_examples(6))
@given(data=_smooth_sensed_models(), grow=st.sampled_from([1.3, 1.5, 0.6]))
@example(data=tomllib.loads((RANDOM / "floor_small_fault.toml").read_text()), grow=1.5)
@example(data=tomllib.loads((RANDOM / "derivative_denominator.toml").read_text()), grow=0.6)
@example(data=tomllib.loads((RANDOM / "unsound_modulated_tf.toml").read_text()), grow=1.3)
def test_random_arrs_are_sound_and_sensitive(data, grow):
    """On a noise-free healthy run from the model's (often nonzero) initial state, the plant
    by scipy, every ARR without a smoothed derivative stays at its floor (1e-4 of its
    response to a fault of one of its parameters, or a floor that falls as dt² when dt is
    halved), and so do R_d and the state residuals where the readings determine every
    state. The fault's largest response among the ARRs that contain the parameter is the
    scale (a draw where it vanishes along the trajectory checks nothing)."""
    note(to_toml(data))
    try:
        model = jfdi.BondGraph.from_dict(data).to_model()
        arrs = A.derive_arrs(model.graph)
    except jfdi.JfdiInputError:
        return
    exact = [a for a in arrs.arrs if not a.smoothed and a.parameters]
    if not exact:
        return
    t = np.arange(0.0, 2.0 + 1e-9, 1e-3)
    p = sorted(exact[0].parameters)[0]
    faulty_params = dict(model.params) | {p: model.params[p] * grow}
    try:
        healthy = _arr_peaks(model, _scipy_readings(model, model.params, t), t)
        faulty_readings = _scipy_readings(model, faulty_params, t)
        faulty = _arr_peaks(model, faulty_readings, t)
    except (jfdi.JfdiInputError, _NoReference) as e:  # e.g. a state leaving the finite range
        note(f"refused: {e}")
        event("no reference solution")
        return
    scale = max(faulty[a.name] for a in exact if p in a.parameters)
    note(f"fault {p}×{grow}: healthy {healthy}, faulty {faulty}")
    if scale < 1e-8:
        return  # the fault's effect vanishes along this trajectory (e.g. a state at rest)
    event("soundness checked")
    loose = [a.name for a in exact if healthy[a.name] > 1e-4 * scale + 1e-12]
    if loose:
        # A small fault's response can sit near the quadrature floor; the floor is the
        # discretisation's, so it must fall as dt² (a model error would not).
        t2 = np.arange(0.0, 2.0 + 1e-9, 5e-4)
        finer = _arr_peaks(model, _scipy_readings(model, model.params, t2), t2)
        event("floor checked by halving dt")
        for name in loose:
            assert finer[name] <= 0.3 * healthy[name], (name, healthy, finer, faulty)
    _check_isolated(model, arrs, p, t, faulty_readings, healthy, faulty, scale)
    _check_state_families(model, t, faulty_params)


def _check_isolated(model, arrs, p, t, readings, healthy, faulty, scale):
    """A detected fault is isolated into a class that contains it: with each ARR's threshold
    over its healthy floor (10×, and 1e-3 of the fault's response), the ARRs that fire
    under the fault are among those whose parameter set holds ``p`` (the others hold the
    faulty plant exactly), and where they are all of them (the signature of ``p`` seen
    whole), ``jfdi.detect``'s ARR isolation names a class that contains ``p``."""
    thr = {a.name: max(10 * healthy[a.name], 1e-3 * scale) for a in arrs.arrs}
    fired = {a.name for a in arrs.arrs if faulty[a.name] > thr[a.name]}
    holding = {a.name for a in arrs.arrs if p in a.parameters}
    assert fired <= holding, (p, fired, holding, healthy, faulty)
    if fired != holding:
        event("isolation: the signature seen in part")  # a weak sensitivity on this run
        return
    frame = pd.DataFrame({"t": t, **readings})
    given = {"energy": 1e300, "arr": [thr[a.name] for a in arrs.arrs]}  # R_d: no alarm
    det = jfdi.detect(model, frame, thresholds=given, identify=False)
    assert det.families["arr"]["threshold"] == thr  # the components in the ARRs' order
    assert det.detected and p in det.isolated.split("|"), (p, det.isolated, det.pattern)
    event("isolation checked")


def _check_state_families(model, t, faulty_params):
    """Where the readings determine every state: R_d and each state residual r_i at its
    floor on the healthy run (1e-4 of the fault's largest response among them, or a floor
    that falls as dt² when dt is halved)."""
    try:
        healthy = _state_family_peaks(model, _scipy_readings(model, model.params, t), t)
        if not healthy:
            return
        faulty = _state_family_peaks(model, _scipy_readings(model, faulty_params, t), t)
    except (jfdi.JfdiInputError, _NoReference) as e:
        note(f"refused: {e}")
        return
    scale = max(faulty.values())
    note(f"R_d and r_i: healthy {healthy}, faulty {faulty}")
    if scale < 1e-8:
        return
    event("R_d and state residuals checked")
    loose = [n for n, v in healthy.items() if v > 1e-4 * scale + 1e-12]
    if loose:
        t2 = np.arange(0.0, t[-1] + 1e-9, (t[1] - t[0]) / 2)
        finer = _state_family_peaks(model, _scipy_readings(model, model.params, t2), t2)
        for name in loose:
            assert finer[name] <= 0.3 * healthy[name], (name, healthy, finer, faulty)


@settings(max_examples=_examples(8))
@given(data=sensed_models(max_junctions=4, max_detectors=2))
@example(data=tomllib.loads((RANDOM / "derivative_jump.toml").read_text()))
def test_random_arr_isolability_never_beats_the_toolbox(data):
    """faultdiagnosistoolbox's structural analysis of the same equations (mixed causality) is
    the reference: every parameter pair the ARRs isolate (an ARR reads one and not the
    other), the toolbox isolates too, unless a cancellation the table names explains it; a
    parameter an ARR reads is structurally detectable."""
    from fdt_reference import fdt_detectable, fdt_reference

    note(to_toml(data))
    try:
        table = jfdi.isolation_table(jfdi.BondGraph.from_dict(data).to_model())
    except jfdi.JfdiInputError:
        return
    ref = fdt_reference(data)
    names = [ref.faults[fv] for fv in ref.model.f]
    not_isolable = np.asarray(ref.model.IsolabilityAnalysis(causality="mixed"), dtype=bool)
    index = {p: k for k, p in enumerate(names)}
    detectable = set(fdt_detectable(data))
    through = _through_values(data)
    for arr, params in table.arrs.items():
        assert set(params) <= detectable, (params, detectable)
        for i in params:
            for j in set(names) - set(params):
                if not_isolable[index[i], index[j]]:
                    if i in through[arr]:
                        # The toolbox integrates the variable from its rate exactly; the
                        # sampled rate reading misses the jump (see _through_values).
                        event("isolated through an integrated variable's value")
                        continue
                    named = set(table.arr_cancellations)
                    assert {i, j} & named, (i, j, table.arrs, table.arr_cancellations)


def _through_values(data) -> dict[str, set[str]]:
    """Per ARR, the parameters it reads only through the value of a variable it integrates
    from a rate reading (an effort e = q/C integrated from de/dt): an abrupt fault of C
    makes e jump while q is continuous, and no sample of the rate reading holds the jump,
    so the ARR responds although the structure leaves C out (faultdiagnosistoolbox's
    differential constraint integrates the jump exactly). test_derivative_reading_misses_
    the_jump checks the response by simulation."""
    arrs = A.derive_arrs(jfdi.BondGraph.from_dict(data))
    out = {}
    for a in arrs.arrs:
        syms = a.integrand.free_symbols | a.potential.free_symbols
        for _, rate, shift, _ in a.states:
            syms |= rate.free_symbols | shift.free_symbols
        read = {S.split(q)[1] for q in syms if S.split(q)[0] == S.PARAMETER}
        out[a.name] = set(a.parameters) - read
    return out


def test_detect_refuses_a_model_on_which_no_family_runs(tmp_path):
    """The thorough harness's round-trip counterexample: a flow-rate sensor on a capacitor's
    1-junction determines no state and realises no ARR, so nothing could detect a fault; jfdi
    detect said so with a KeyError traceback. Now one line, exit 2, nothing written."""
    path = RANDOM / "no_family.toml"
    csv = tmp_path / "run.csv"
    p = run_cli("simulate", path, "--t-end", "1", "--dt", "0.01", "--out", csv)
    assert p.returncode == 0, p.stderr
    p = run_cli("detect", path, csv, "--out", tmp_path / "det")
    assert p.returncode == 2 and "no residual family runs" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not (tmp_path / "det").exists()


def test_derivative_reading_misses_the_jump():
    """A model the thorough harness found (toolbox property): ARR y1 integrates the effort of
    0-junction j2 (capacitor C2a) from y0, a reading of its rate. A fault of C2a (abrupt:
    the effort jumps; drift: the rate reading is the rate along the dynamics) moves it
    although its relation does not read C2a; a fault of R2b does not. So C2a belongs to
    y1's parameters (through the effort's value), and C2a and R2b are isolated, which the
    toolbox's structural analysis does not see."""
    path = RANDOM / "derivative_jump.toml"
    model = jfdi.load_model(path)
    through = _through_values(tomllib.loads(path.read_text()))
    assert through["y1"] == {"C2a"}
    assert "C2a" in jfdi.derive_arrs(model).signatures()["y1"]
    y1 = jfdi.derive_arrs(model).names.index("y1")

    def peak(faults):
        run = jfdi.run_single(model, faults, t_end=2.0, dt=1e-3)
        return float(np.max(np.abs(np.asarray(run.trajectory["arr"])[:, y1])))

    healthy = peak([])
    c, r = (float(model.params[p]) for p in ("C2a", "R2b"))
    assert peak([jfdi.FaultSpec("C2a", 1.5 * c, 0.5)]) > 20 * healthy
    assert peak([jfdi.FaultSpec("C2a", 1.5 * c, 0.5, 1.5)]) > 10 * healthy
    assert peak([jfdi.FaultSpec("R2b", 1.5 * r, 0.5)]) < 2 * healthy


def _arr_trace_peaks(model, faults) -> np.ndarray:
    run = jfdi.run_single(model, faults, t_end=1.0, dt=2e-3)
    return np.max(np.abs(np.asarray(run.trajectory["arr"])), axis=0)


@settings(max_examples=_examples(3))
@given(data=_smooth_sensed_models(), bias=st.sampled_from([0.05, -0.2]))
def test_random_sensor_bias_lights_exactly_the_arrs_that_read_it(data, bias):
    note(to_toml(data))
    try:
        model = jfdi.BondGraph.from_dict(data).to_model()
        table = jfdi.isolation_table(model)
    except jfdi.JfdiInputError:
        return
    if not table.arrs:
        return
    names = list(table.arrs)
    sensor = model.detector_names[0]
    reads = set(table.sensor_faults[sensor]["arr"])
    try:
        healthy = _arr_trace_peaks(model, [])
        faulty = _arr_trace_peaks(model, [jfdi.FaultSpec(sensor, bias, 0.5, mode="bias")])
    except jfdi.JfdiInputError as e:
        note(f"refused: {e}")
        return
    note(f"{sensor} reads {reads}: healthy {healthy}, biased {faulty}")
    scale = max(1.0, float(np.max(faulty)))
    event("bias checked")
    for k, a in enumerate(names):
        change = abs(faulty[k] - healthy[k])
        if a in reads:
            assert change > 1e-6 * scale, (a, healthy[k], faulty[k])
        else:
            assert change <= 1e-9 * scale, (a, healthy[k], faulty[k])


@settings(max_examples=_examples(3))
@given(data=_smooth_sensed_models(), grow=st.sampled_from([1.4, 0.6]))
@example(data=tomllib.loads((RANDOM / "roundtrip_noise_estimate.toml").read_text()), grow=1.4)
def test_random_simulate_then_detect_round_trip(data, grow, tmp_path_factory):
    """jfdi simulate's CSV of a random sensed model, replayed by jfdi detect with its own
    calibration: the residuals the simulation wrote, and its alarm (where its sensors
    determine every state)."""
    note(to_toml(data))
    try:
        model = jfdi.BondGraph.from_dict(data).to_model()
        jfdi.isolation_table(model)
    except jfdi.JfdiInputError:
        return
    p = sorted(model.parameter_names)[0]
    fault = jfdi.FaultSpec(p, float(model.params[p]) * grow, 0.5)
    try:
        run = jfdi.run_single(model, [fault], t_end=1.0, dt=2e-3)
    except jfdi.JfdiInputError as e:
        note(f"refused: {e}")
        return
    path = tmp_path_factory.mktemp("rt") / "run.csv"
    run.to_csv(path)
    if not available_families(model):  # nothing to replay: a one-line refusal
        with pytest.raises(jfdi.JfdiInputError, match="no residual family runs") as e:
            jfdi.detect(model, path, identify=False)
        assert "\n" not in str(e.value)
        event("refused: no family runs")
        return
    # detect's own calibration: the record is noise-free, so its noise estimate is 0 and
    # its one healthy run, from the record's first sample, is simulate's (a curvature read
    # as noise made detect alarm at the second sample: roundtrip_noise_estimate.toml).
    det = jfdi.detect(model, path, identify=False)
    data_ = pd.read_csv(path)
    for c in [c for c in data_.columns if c.startswith(("arr_", "r_")) or c == "R_d"]:
        scale = max(1.0, float(np.max(np.abs(data_[c]))))
        got = det.residuals[c].to_numpy()
        assert np.max(np.abs(got - data_[c].to_numpy())) < 1e-10 * scale, c
    event("round trip checked")
    if "energy" in det.families:  # the same alarm, or none on both sides
        got, want = det.families["energy"]["alarm"], run.alarm if run.detected else None
        assert (got is None) == (want is None), (got, want)
        assert want is None or got == pytest.approx(want, abs=1e-9)
    if run.detected and "state" in det.families:
        # The same state-residual pattern over simulate's isolation thresholds, so the same
        # class by the paper's rule (detect's own default isolates a sensed model by its
        # ARRs: a different rule, issue 22's "one rule").
        score = det.families["state"]["score"]
        thr = dict(zip(model.state_names, run.iso_thresholds, strict=True))
        assert {s for s, v in score.items() if v > thr[s]} == set(run.pattern)
        event("state pattern checked")
