"""Random bond graphs (hypothesis) through the whole compiler (jfdi._bondgraph): every graph
either compiles to a valid port-Hamiltonian model or is refused with a causality error naming
an element.

References: the PH identities and power balance (``helpers.check_*``), the numeric (autodiff)
signatures against the structural ones, and the model re-read from its own file format.
"""

from __future__ import annotations

import tomllib

from helpers import (
    bond_graph_data,
    check_power_balance,
    check_structure,
    check_vector_field,
    random_points,
    to_toml,
    tree_allclose,
)
from hypothesis import Phase, given, note, settings, strategies as st
from strategies import POSITIVE, junction_tree

import jfdi


@st.composite
def bond_graphs(draw):
    """Random bond graphs: a tree or chain of 0-/1-junctions joined by bonds, TFs or GYs
    (sometimes modulated by a state), each junction with 1-3 I/C/R elements, 1-2 sources.

    Choices lean towards graphs that keep integral causality (alternating junction types across
    a bond or TF, equal types across a GY, the junction's natural storage first, a source of
    the junction's kind) so that a good share compiles; the rest must give a CausalityError.
    """
    n, parents, vias, jtypes = junction_tree(draw, 5)
    junctions = [f"j{i}" for i in range(n)]
    elements: list[tuple[str, str, float | None, dict]] = [
        (j, t, None, {}) for j, t in zip(junctions, jtypes, strict=True)
    ]
    bonds: list[tuple[str, str]] = []
    storages: list[str] = []
    for i, j in enumerate(junctions):
        natural = "I" if jtypes[i] == "1" else "C"
        first = draw(st.sampled_from([natural] * 4 + ["I", "C", "R"]))
        kinds = [first, *draw(st.lists(st.sampled_from("RRRIC"), max_size=2))]
        for k, kind in enumerate(kinds):
            name = f"{kind}{i}_{k}"
            # Storages start at 0 or 1: a modulus that divides, modulated by a state starting
            # at 0, is refused at build time; one starting at 1 compiles and is checked.
            keys = {"initial": draw(st.sampled_from([0.0, 1.0]))} if kind in "IC" else {}
            elements.append((name, kind, draw(POSITIVE), keys))
            bonds.append((j, name))
            if kind in "IC":
                storages.append(name)
    if not storages:
        kind = "I" if jtypes[0] == "1" else "C"
        elements.append((f"{kind}0_s", kind, draw(POSITIVE), {}))
        bonds.append((junctions[0], f"{kind}0_s"))
        storages.append(f"{kind}0_s")
    for i in range(1, n):
        a, b = junctions[parents[i]], junctions[i]
        if draw(st.booleans()):
            a, b = b, a
        if vias[i] == "bond":
            bonds.append((a, b))
        else:
            name = f"{vias[i]}{i}"
            extra = {}
            if draw(st.booleans()):
                extra["modulated_by"] = draw(st.sampled_from(storages))
            value = draw(POSITIVE) * draw(st.sampled_from([1.0, -1.0]))
            elements.append((name, vias[i], value, extra))
            bonds += [(a, name), (name, b)]
    for s in range(draw(st.integers(1, 2))):
        at = draw(st.integers(0, n - 1))
        natural = "Se" if jtypes[at] == "1" else "Sf"
        kind = draw(st.sampled_from([natural] * 3 + ["Se", "Sf"]))
        elements.append((f"{kind}{s}", kind, draw(st.floats(-3.0, 3.0)), {}))
        bonds.append((f"{kind}{s}", junctions[at]))
    bg = jfdi.BondGraph("random")
    for name, kind, value, extra in elements:
        bg.add(name, kind, value, **extra)
    for a, b in bonds:
        bg.bond(a, b)
    return bg


CAUSALITY_PROBLEMS = ("derivative causality", "algebraic loop", "feedthrough", "causality conflict")


def compile_or_reject(bg):
    """``bg.to_model()``, or None when it raises a causality error or refuses a dividing modulus
    whose state starts at 0 (any other error fails)."""
    try:
        return bg.to_model()
    except jfdi.CausalityError as e:
        note(f"rejected: {e}")
        assert any(p in str(e) for p in CAUSALITY_PROBLEMS), str(e)
        # The message names an element of the graph.
        assert any(repr(n) in str(e) for n in bg.elements), str(e)
        return None
    except jfdi.ModelError as e:
        # A TF/GY modulus that divides, modulated by a state starting at 0 (storages start
        # at 0 here): refused at build time, naming the element and the state.
        note(f"rejected: {e}")
        assert "starts at 0" in str(e), str(e)
        assert any(repr(n) in str(e) for n in bg.elements), str(e)
        return None


@given(bg=bond_graphs(), seed=st.integers(0, 2**32 - 1))
def test_random_bond_graphs(bg, seed):
    note(to_toml(bond_graph_data(bg)))
    model = compile_or_reject(bg)
    if model is None:
        return
    x, u = random_points(model, seed)
    check_vector_field(model, x, u, check_structure(model, x))
    check_power_balance(model, x, u)
    structural = model.structural_signatures()
    assert structural == jfdi.numeric_signatures(model, n_samples=2, seed=seed % 1000)
    # The model file written from the graph means the same model.
    again = jfdi.BondGraph.from_dict(tomllib.loads(to_toml(bond_graph_data(bg)))).to_model()
    assert tree_allclose(again.vector_field(x, u), model.vector_field(x, u))
    assert set(jfdi.literal_signatures(bg)) == set(model.params)


def test_random_bond_graphs_mostly_compile():
    """The generator is useful: a good share of its graphs compile (and the rest give a
    CausalityError or the zero-modulus refusal, never another error)."""
    outcomes = []

    @settings(max_examples=150, database=None, phases=[Phase.generate], derandomize=True)
    @given(bg=bond_graphs())
    def sample(bg):
        outcomes.append(compile_or_reject(bg) is not None)

    sample()
    assert len(outcomes) >= 100
    assert sum(outcomes) >= 0.25 * len(outcomes), sum(outcomes)
    assert not all(outcomes)  # and rejections do occur
