"""The faultdiagnosistoolbox reference (``tests/fdt_reference.py``) checked on its own, before
it judges jfdi's ARRs: the model it builds has the bond graph's steady state (signs of the
junction sums, storages and the modulated gyrator), and its isolability on the DC motor with
detectors on 1a, 1m and 1e is the issue's ({Ra, La}, {J, b}, {k}, {Le}, {Re}).

References: the steady states worked out by hand (in the comments of the built-in model files
and below); the issue's junction ARRs and classes; the MSO fault sets of each model file in
``tests/models`` as the toolbox lists them (recorded here, so a change of the toolbox or of
the reference shows).
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("faultdiagnosistoolbox")

import sympy as sym  # noqa: E402
from fdt_reference import (  # noqa: E402
    PARAMETRIC,
    fdt_detectable,
    fdt_isolability,
    fdt_mso_classes,
    fdt_mso_fault_sets,
    fdt_msos,
    fdt_reference,
    load,
)

MODELS = Path(__file__).parent / "models"

# Per model file: the toolbox's classes (IsolabilityAnalysis, mixed causality) and the distinct
# fault sets of its MSO sets.
EXPECTED = {
    "dc_motor_sensed": (
        [["J", "b"], ["La", "Ra"], ["Le"], ["Re"], ["k"]],
        [
            ["Le", "Re"],
            ["J", "Le", "b", "k"],  # the issue's 1m ARR
            ["J", "Re", "b", "k"],
            ["La", "Le", "Ra", "k"],  # the issue's 1a ARR
            ["La", "Ra", "Re", "k"],
            ["J", "La", "Ra", "b", "k"],
            ["J", "Le", "Re", "b", "k"],
            ["La", "Le", "Ra", "Re", "k"],
            ["J", "La", "Le", "Ra", "b", "k"],
            ["J", "La", "Ra", "Re", "b", "k"],
            ["J", "La", "Le", "Ra", "Re", "b", "k"],
        ],
    ),
    "dc_motor_no_ie": (
        [["J", "b"], ["La", "Ra"], ["Le", "Re"], ["k"]],
        [
            ["J", "La", "Ra", "b", "k"],
            ["J", "Le", "Re", "b", "k"],
            ["La", "Le", "Ra", "Re", "k"],
            ["J", "La", "Le", "Ra", "Re", "b", "k"],
        ],
    ),
    "dc_motor_ie_only": ([["J", "La", "Ra", "b", "k"], ["Le", "Re"]], [["Le", "Re"]]),
    "three_tank_h1h3": (
        [["C1"], ["C2"], ["C3", "Rout"], ["R12"], ["R23"]],
        [
            ["C1", "C2", "R12", "R23"],
            ["C1", "C2", "C3", "R12", "Rout"],
            ["C1", "C2", "C3", "R23", "Rout"],
            ["C1", "C3", "R12", "R23", "Rout"],
            ["C2", "C3", "R12", "R23", "Rout"],
            ["C1", "C2", "C3", "R12", "R23", "Rout"],
        ],
    ),
    "three_tank_h2": (
        [["C1", "C2", "C3", "R12", "R23", "Rout"]],
        [["C1", "C2", "C3", "R12", "R23", "Rout"]],
    ),
    "rlc_sensed": ([["C1", "L1", "R1"]], [["C1", "L1", "R1"]]),
    "two_mass_sensed": (
        [["d1", "d2", "k12", "k2", "m1", "m2"]],
        [["d1", "d2", "k12", "k2", "m1", "m2"]],
    ),
}


def test_every_model_file_is_covered():
    assert sorted(p.stem for p in MODELS.glob("*.toml")) == sorted(EXPECTED)


def test_dc_motor_sensed_gives_the_issues_classes():
    data = load(MODELS / "dc_motor_sensed.toml")
    names, im, classes = fdt_isolability(data)
    assert classes == [["J", "b"], ["La", "Ra"], ["Le"], ["Re"], ["k"]]
    # The issue's three junction ARRs are MSO sets.
    sets = fdt_mso_fault_sets(data)
    for arr in (["La", "Le", "Ra", "k"], ["J", "Le", "b", "k"], ["Le", "Re"]):
        assert arr in sets
    # IM[i, j]: i isolable from j. Le is isolable from k (the 1e ARR), and k from Le too: the
    # toolbox (mixed causality) also uses MSOs without the Le relation, e.g. φ_e from the 1e
    # junction (dφ_e/dt = Ve − Re·ie) in the 1a relation, fault set {Ra, La, k, Re}.
    i = {n: k for k, n in enumerate(names)}
    assert im[i["Le"], i["k"]] and im[i["k"], i["Le"]]
    assert not im[i["Ra"], i["La"]] and not im[i["La"], i["Ra"]]
    assert not im.diagonal().any()


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_toolbox_classes_and_mso_fault_sets(name):
    data = load(MODELS / f"{name}.toml")
    classes, fault_sets = EXPECTED[name]
    assert fdt_isolability(data)[2] == classes
    assert fdt_mso_fault_sets(data) == fault_sets
    # The isolability analysis (mixed causality) and the MSO fault signatures agree.
    assert fdt_mso_classes(data) == classes


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_undetectable_parameters_form_one_class(name):
    data = load(MODELS / f"{name}.toml")
    params = {p for p, s in data["elements"].items() if s["type"] in PARAMETRIC}
    undetectable = sorted(params - set(fdt_detectable(data)))
    classes = fdt_isolability(data)[2]
    if undetectable:
        assert undetectable in classes
    in_msos = {p for s in fdt_mso_fault_sets(data) for p in s}
    assert sorted(params - in_msos) == undetectable


def test_dc_motor_ie_only_leaves_the_armature_undetectable():
    data = load(MODELS / "dc_motor_ie_only.toml")
    assert fdt_detectable(data) == ["Le", "Re"]
    names, im, _ = fdt_isolability(data)
    i = {n: k for k, n in enumerate(names)}
    for p in ("Ra", "La", "k", "J", "b"):
        assert not im[i[p]].any()  # isolable from nothing
        assert im[i["Re"], i[p]]  # Re is isolable from it


def test_cancellation_only_where_the_modulus_multiplies_an_unmeasured_state():
    """Only the MSO that eliminates k·φ_e between the 1a and 1m relations (φ_e in no other
    equation of it) lists k where it cancels; with ie measured that leaves the classes as
    they are, without ie it merges k into {Le, Re}."""
    for name in EXPECTED:
        data = load(MODELS / f"{name}.toml")
        cancelled = [m for m in fdt_msos(data) if m.cancelled]
        if name in ("dc_motor_sensed", "dc_motor_no_ie"):
            (m,) = cancelled
            assert m.faults == ("J", "La", "Ra", "b", "k") and m.cancelled == ("k",)
            assert not any(e.startswith("I:Le") for e in m.equations)
        else:
            assert not cancelled
    sensed = load(MODELS / "dc_motor_sensed.toml")
    assert fdt_mso_classes(sensed, analytic=True) == fdt_mso_classes(sensed)
    no_ie = load(MODELS / "dc_motor_no_ie.toml")
    assert fdt_mso_classes(no_ie, analytic=True) == [["J", "b"], ["La", "Ra"], ["Le", "Re", "k"]]


# -- the model the reference builds ---------------------------------------------------------------


def _steady_state(data: dict) -> dict[str, float]:
    """Detector readings at the steady state of the reference's equations (derivatives 0,
    no fault, the file's parameter and constant source values)."""
    ref = fdt_reference(data)
    sub = {sym.Symbol(fv): 0 for fv in ref.model.f}
    for name, spec in data["elements"].items():
        if spec["type"] in PARAMETRIC:
            sub[sym.Symbol(f"P_{name}", positive=True)] = spec["value"]
        elif spec["type"] in ("Se", "Sf"):
            sub[sym.Symbol(f"u_{name}")] = spec["value"]
    sub.update({sym.Symbol(x): 0 for x in ref.model.x if x.startswith("d")})
    eqs = [e.subs(sub) for e in ref.model.syme if not isinstance(e, list)]
    unknowns = [sym.Symbol(x) for x in ref.model.x if not x.startswith("d")]
    unknowns += [sym.Symbol(z) for z in ref.model.z if z.startswith("y_")]
    (sol,) = sym.solve(eqs, unknowns, dict=True)
    return {str(k): float(v) for k, v in sol.items() if str(k).startswith(("y_", "x_"))}


def test_reference_equations_have_the_dc_motor_steady_state():
    """i_a = ω = 8, i_e = Ve/Re = 1 (dc_motor.toml's comment); φ_e = Le·i_e = 5, p = J·ω = 4,
    φ_a = La·i_a = 4: signs of the 1-junction sums and the GY modulus k·φ_e."""
    ss = _steady_state(load(MODELS / "dc_motor_sensed.toml"))
    assert ss == pytest.approx(
        {"y_ia": 8.0, "y_w": 8.0, "y_ie": 1.0, "x_phi_e": 5.0, "x_p": 4.0, "x_phi_a": 4.0}
    )


def test_reference_equations_have_the_three_tank_steady_state():
    """Q = 1 through every pipe: p3 = Rout·Q = 2, p2 = p3 + R23·Q = 3.5, p1 = p2 + R12·Q = 4.5
    (0-junction flow sums, C: e = V/C)."""
    ss = _steady_state(load(MODELS / "three_tank_h1h3.toml"))
    assert ss == pytest.approx({"y_h1": 4.5, "y_h3": 2.0, "x_V1": 9.0, "x_V2": 5.25, "x_V3": 2.0})
    assert _steady_state(load(MODELS / "three_tank_h2.toml"))["y_h2"] == pytest.approx(3.5)


def test_rate_detector_adds_a_differential_constraint():
    data = load(MODELS / "rlc_sensed.toml")
    data["elements"]["i"]["derivative"] = True
    ref = fdt_reference(data)
    assert "Df:i d/dt" in ref.names
    assert fdt_isolability(data)[2] == [["C1", "L1", "R1"]]


def test_detector_on_the_wrong_junction_is_refused():
    data = load(MODELS / "rlc_sensed.toml")
    data["elements"]["i"]["type"] = "De"  # an effort detector on a 1-junction
    with pytest.raises(ValueError, match="1-junction"):
        fdt_reference(data)
