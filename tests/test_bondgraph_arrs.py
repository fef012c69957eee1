"""ARRs from the structure: the MSO sets, the junction ARRs of the detectors, their
signatures and classes, and the autodiff cross-check."""

import itertools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jfdi
from jfdi._bondgraph.arrs import derive_arrs, energy_signature, numeric_arr_signatures
from jfdi._bondgraph.library import load_bond_graph
from jfdi._bondgraph.structure import mso_sets, overdetermined, redundancy

MODELS = Path(__file__).parent / "models"


def arrs(name):
    return derive_arrs(load_bond_graph(name))


def test_dc_motor_junction_arrs_and_classes():
    s = arrs("dc_motor_sensed")
    sig = s.signatures()
    # The three junction relations, named after their detectors.
    assert sig["ia"] == {"Ra", "La", "k", "Le"}
    assert sig["w"] == {"k", "Le", "b", "J"}
    assert sig["ie"] == {"Re", "Le"}
    by = {a.name: a for a in s.arrs}
    assert by["ia"].residual_equation == "1a" and by["w"].residual_equation == "1m"
    # Derivatives enter integrated (L·Δi, J·Δω): nothing smoothed, nothing integrated.
    for d in ("ia", "ie", "w"):
        assert by[d].smoothed == () and by[d].states == ()
    assert sorted(map(sorted, s.classes)) == [["J", "b"], ["La", "Ra"], ["Le"], ["Re"], ["k"]]
    assert s.unavailable == {}


def test_motor_without_field_current_takes_the_flux_from_the_field_circuit():
    s = derive_arrs(jfdi.BondGraph.from_file(MODELS / "dc_motor_no_ie.toml"))
    by = {a.name: a for a in s.arrs}
    # φ_e is integrated from the field circuit's own relation, so R_e enters the 1a ARR.
    assert by["ia"].parameters == {"Ra", "La", "k", "Le", "Re"}
    assert [str(v) for v, *_ in by["ia"].states] == ["x:phi_e"]  # kind-qualified (symbols.py)
    assert by["w"].parameters == {"k", "Le", "Re", "b", "J"}
    # Eliminating k·φ_e between 1a and 1m removes k exactly (the power balance).
    power = [a for a in s.arrs if a.name not in ("ia", "w")]
    assert [a.parameters for a in power] == [frozenset({"Ra", "La", "b", "J"})]
    assert "k" in power[0].structural  # the structure still lists it
    assert sorted(map(sorted, s.classes)) == [["J", "b"], ["La", "Ra"], ["Le", "Re", "k"]]


def test_three_tank_middle_level_eliminated():
    s = arrs("three_tank_sensed")
    by = {a.name: a for a in s.arrs}
    # Junction ARRs integrate the unmeasured middle tank...
    assert [str(v) for v, *_ in by["h1"].states] == ["x:V2"]
    assert by["h1"].parameters == {"C1", "R12", "C2", "R23"}
    # ...and one ARR eliminates its level altogether: no C2, nothing integrated.
    elim = [a for a in s.arrs if "C2" not in a.parameters]
    assert len(elim) == 1 and elim[0].states == () and elim[0].smoothed == ()
    assert elim[0].parameters == {"C1", "R12", "R23", "C3", "Rout"}
    assert sorted(map(sorted, s.classes)) == [["C1"], ["C2"], ["C3", "Rout"], ["R12"], ["R23"]]


@pytest.mark.parametrize(
    "path", ["dc_motor_sensed", "three_tank_sensed", *sorted(MODELS.glob("*.toml"))]
)
def test_autodiff_agrees_with_the_symbolic_signatures(path):
    bg = load_bond_graph(path) if isinstance(path, str) else jfdi.BondGraph.from_file(path)
    assert numeric_arr_signatures(bg) == derive_arrs(bg).signatures()


def test_energy_signature_leaves_out_power_conserving_moduli():
    bg = load_bond_graph("dc_motor_sensed")
    assert energy_signature(bg) == {"Ra", "La", "J", "b", "Re", "Le"}


def test_table_lists_arrs_and_keeps_the_plain_table():
    plain = jfdi.isolation_table(jfdi.load_model("dc_motor")).to_json()
    assert set(plain) == {"model", "states", "parameters", "signatures", "classes"}
    table = jfdi.isolation_table(jfdi.load_model("dc_motor_sensed"))
    d = table.to_json()
    assert d["sensors"] == ["ia", "ie", "w"]
    assert d["arrs"]["w"] == ["J", "Le", "b", "k"]
    assert d["arr_classes"] == [["J", "b"], ["La", "Ra"], ["Le"], ["Re"], ["k"]]
    text = table.format()
    assert "1m: -J·dw/dt + Le·ia·ie·k - b·w = 0" in text
    assert "R_d responds to: {J, La, Le, Ra, Re, b}" in text


def test_arr_set_isolates_what_every_mso_does():
    s = arrs("dc_motor_sensed")
    names = s.parameters
    full = set()
    for m in mso_sets(s.model):
        ps = frozenset().union(*(s.model.equations[i].params for i in m))
        full |= {(i, j) for i in ps for j in names if j not in ps}
    got = {(i, j) for a in s.arrs for i in a.parameters for j in names if j not in a.parameters}
    # Everything the MSOs isolate, the set does. It isolates more where k cancels
    # analytically from the power balance (the MSO of 1a and 1m), which the structure
    # cannot see: J, b, Ra and La from k.
    assert full <= got
    assert got - full == {(p, "k") for p in ("J", "b", "Ra", "La")}


# -- the MSO algorithm against brute force -----------------------------------------------


def _brute_msos(inc):
    eqs = list(inc)
    out = set()
    for n in range(1, len(eqs) + 1):
        for sub in itertools.combinations(eqs, n):
            s = frozenset(sub)
            if redundancy(s, inc) != 1 or overdetermined(s, inc) != s:
                continue
            if any(m < s for m in out):
                continue
            out.add(s)
    return out


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_mso_sets_equal_brute_force(data):
    n_eq = data.draw(st.integers(2, 7))
    n_var = data.draw(st.integers(1, n_eq - 1))
    inc = {
        i: frozenset(
            data.draw(st.sets(st.integers(0, n_var - 1), min_size=1, max_size=min(3, n_var)))
        )
        for i in range(n_eq)
    }

    class SM:  # the structural model's interface mso_sets reads
        equations = [type("E", (), {"unknowns": v})() for v in inc.values()]

    got = set(mso_sets(SM))
    assert got == _brute_msos(inc)
    assert all(redundancy(m, inc) == 1 for m in got)
    assert np.all([overdetermined(m, inc) == m for m in got])


def test_accelerometer_reading_is_used_directly():
    s = arrs("friction_rig")
    by = {a.name: a for a in s.arrs}
    a = by["a"]  # the derivative detector's junction ARR: τ − J·a − b·w, nothing integrated
    assert a.parameters == {"J", "friction"} and a.states == () and a.smoothed == ()
    assert str(a.potential) == "0" and "y:a" in {str(x) for x in a.integrand.free_symbols}
    assert by["w"].parameters == {"J", "friction"}
    # Both see both parameters: one class (the sensor-consistency relation a − dw/dt = 0
    # reads no parameter and adds nothing to isolation).
    assert sorted(map(sorted, s.classes)) == [["J", "friction"]]


def test_a_detector_without_a_junction_arr_names_what_is_missing():
    # A current source fixes the loop's flow: the detector reads a known signal (one
    # parameter-free relation, i = I0), and the junction's effort sum needs the source's
    # effort, which nothing determines.
    bg = jfdi.BondGraph("loop")
    bg.add("I0", "Sf", 1.0).add("s", "1").add("R1", "R", 2.0).add("C1", "C", 0.5, state="q")
    bg.add("i", "Df").bond("I0", "s").bond("s", "R1").bond("s", "C1").bond("s", "i")
    s = derive_arrs(bg)
    assert set(s.unavailable) == {"i"}
    assert "the effort on bond ['I0', 's']" in s.unavailable["i"]
    assert [a.parameters for a in s.arrs] == [] or all(not a.parameters for a in s.arrs)


def test_a_redundant_relation_that_cannot_be_realised_says_so(monkeypatch):
    import jfdi._bondgraph.arrs as A

    graph = jfdi.BondGraph.from_file(MODELS / "dc_motor_no_ie.toml")
    monkeypatch.setattr(A, "realize", lambda *a, **k: None)
    A._derive.cache_clear()
    try:
        s = A.derive_arrs(graph)
    finally:
        A._derive.cache_clear()
    assert s.arrs == () and set(s.unavailable) == {"ia", "w"}
    assert "derivative that cannot be formed" in s.unavailable["ia"]


def test_compiled_arr_code_depends_on_the_expression_alone():
    """The generated code of an ARR expression is the same whatever the process did before
    (sympy's Dummy symbols sort by a process-wide counter: with them, the code's term order,
    and so the residuals' last bits, depended on which models were derived first)."""
    import inspect

    import sympy as sp

    from jfdi._bondgraph import arrs as A

    a, b, c = (sp.Symbol(n) for n in ("reading:w", "param:J", "state:p"))
    expr = a * b - c / b + sp.sin(a) * c

    def code():
        call = A._fn(expr)
        return inspect.getsource(call.__defaults__[0])

    first = code()
    derive_arrs(load_bond_graph("dc_motor_sensed"))  # other derivations, other Dummies
    sp.Dummy("x") + sp.Dummy("y")
    assert code() == first
    env = {"reading:w": 0.3, "param:J": 2.0, "state:p": -1.5}
    assert A._fn(expr)(env) == pytest.approx(0.3 * 2.0 + 1.5 / 2.0 + np.sin(0.3) * -1.5)


def test_shared_searches_give_a_fresh_derivation_and_spend_its_budget(monkeypatch):
    """A derivation after others (its causality searches found in the process's memo) is
    the fresh derivation: the same relations, and the same causalities charged to its
    budget, so it fails past the budget exactly as a fresh one does."""
    import jfdi._bondgraph.arrs as A
    from jfdi._place.candidates import parse_candidates, with_sensors

    graph = load_bond_graph("dc_motor")
    cands = parse_candidates("ia=Df@1a,w=Df@1m,ie=Df@1e")
    full = with_sensors(graph, cands)

    def fresh():
        A._SEARCHES.clear()
        work = A._Work()
        return A._derive_set(full, work), work.tried

    want, tried = fresh()
    A._SEARCHES.clear()
    for pair in itertools.combinations(cands, 2):
        A._derive_set(with_sensors(graph, list(pair)), A._Work())
    assert len(A._SEARCHES)
    work = A._Work()
    got = A._derive_set(full, work)
    assert got == want and work.tried == tried
    monkeypatch.setattr(A, "MAX_REALISATIONS", tried - 1)
    with pytest.raises(A.BudgetExceeded):
        A._derive_set(full, A._Work())  # every search found in the memo
    with pytest.raises(A.BudgetExceeded):
        fresh()
