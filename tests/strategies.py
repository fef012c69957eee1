"""Random sensed bond graphs as model files (hypothesis), the way a user writes them.

A tree or chain of 0-/1-junctions joined by bonds, TFs or GYs (sometimes modulated by a
state), each junction with 1-3 I/C/R elements, 1-2 sources of every signal type, and 1-3
detectors on random junctions (a De on a 0-junction, a Df on a 1-junction; sometimes the rate
of the reading, ``derivative = true``). Storages keep the default state name (their element's,
so a state and a parameter share a name) or get one, sometimes a junction's or another
element's name; they start at zero or away from it.

Choices lean towards graphs that keep integral causality (alternating junction types across a
bond or TF, equal types across a GY, the junction's natural storage first, a source of the
junction's kind) so that a good share compiles; the rest must be refused with one line.
"""

from __future__ import annotations

from hypothesis import strategies as st

POSITIVE = st.floats(0.2, 5.0, allow_nan=False, allow_infinity=False)
SIGNALS = ("constant", "step", "sine", "square")


def _storage(draw, name, kind, junctions, initial_zero):
    spec = {"type": kind, "value": draw(POSITIVE)}
    naming = draw(st.sampled_from(["default", "default", "own", "junction"]))
    if naming == "own":
        spec["state"] = f"x{name}"
    elif naming == "junction":
        spec["state"] = f"{draw(st.sampled_from(junctions))}"
    if not initial_zero and draw(st.booleans()):
        spec["initial"] = draw(st.sampled_from([-1.0, 1.0])) * draw(st.floats(0.05, 2.0))
    return spec


def _source(draw, kind):
    signal = draw(st.sampled_from(SIGNALS))
    spec = {"type": kind, "signal": signal, "value": draw(st.floats(-3.0, 3.0))}
    if signal == "step":
        spec |= {"before": draw(st.floats(-1.0, 1.0)), "at": draw(st.floats(0.1, 0.5))}
    elif signal in ("sine", "square"):
        spec |= {"amplitude": draw(st.floats(0.1, 2.0)), "frequency": draw(st.floats(0.5, 3.0))}
    return spec


def junction_tree(draw, max_junctions: int):
    """A tree or chain of 1 to ``max_junctions`` junctions: (count, parent of each, what joins
    it to its parent: bond, TF or GY, its type "0" or "1"), mostly the type that keeps
    integral causality across the join (alternating across a bond or TF, equal across a GY)."""
    n = draw(st.integers(1, max_junctions))
    chain = draw(st.booleans())
    parents = [None] + [i - 1 if chain else draw(st.integers(0, i - 1)) for i in range(1, n)]
    vias = [None] + [draw(st.sampled_from(["bond", "bond", "TF", "GY"])) for _ in range(1, n)]
    jtypes = [draw(st.sampled_from("01"))]
    for i in range(1, n):
        pt = jtypes[parents[i]]
        natural = pt if vias[i] == "GY" else ("1" if pt == "0" else "0")
        jtypes.append(draw(st.sampled_from([natural, natural, natural, "0", "1"])))
    return n, parents, vias, jtypes


@st.composite
def sensed_models(draw, max_junctions: int = 5, max_detectors: int = 3, initial_zero=False):
    """A model-file dict (``name``, ``bonds``, ``elements``) with detectors."""
    n, parents, vias, jtypes = junction_tree(draw, max_junctions)
    junctions = [f"j{i}" for i in range(n)]
    elements: dict[str, dict] = {j: {"type": t} for j, t in zip(junctions, jtypes, strict=True)}
    bonds: list[list[str]] = []
    states: list[str] = []
    taken = set(junctions)
    for i, j in enumerate(junctions):
        natural = "I" if jtypes[i] == "1" else "C"
        first = draw(st.sampled_from([natural] * 4 + ["I", "C", "R"]))
        kinds = [first, *draw(st.lists(st.sampled_from("RRRIC"), max_size=2))]
        if i == 0 and first == "R":
            kinds.append(natural)  # at least one storage
        for k, kind in enumerate(kinds):
            name = f"{kind}{i}{'abcd'[k]}"
            if kind == "R":
                elements[name] = {"type": "R", "value": draw(POSITIVE)}
            else:
                spec = _storage(
                    draw,
                    name,
                    kind,
                    [j for j in junctions if j not in taken] or junctions,
                    initial_zero,
                )
                state = spec.get("state", name)
                if state in taken and state not in junctions or state in states:
                    spec["state"] = f"x{name}"
                    state = spec["state"]
                taken.add(state)
                states.append(state)
                elements[name] = spec
            bonds.append([j, name])
    for i in range(1, n):
        a, b = junctions[parents[i]], junctions[i]
        if draw(st.booleans()):
            a, b = b, a
        if vias[i] == "bond":
            bonds.append([a, b])
            continue
        name = f"{vias[i]}{i}"
        spec = {"type": vias[i], "value": draw(POSITIVE) * draw(st.sampled_from([1.0, -1.0]))}
        if draw(st.booleans()):
            spec["modulated_by"] = draw(st.sampled_from(states))
        elements[name] = spec
        bonds += [[a, name], [name, b]]
    for s in range(draw(st.integers(1, 2))):
        at = draw(st.integers(0, n - 1))
        natural = "Se" if jtypes[at] == "1" else "Sf"
        kind = draw(st.sampled_from([natural] * 3 + ["Se", "Sf"]))
        elements[f"{kind}{s}"] = _source(draw, kind)
        bonds.append([f"{kind}{s}", junctions[at]])
    sites = draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=max_detectors))
    for d, at in enumerate(sites):
        kind = "Df" if jtypes[at] == "1" else "De"
        spec = {"type": kind}
        if draw(st.integers(0, 4)) == 0:
            spec["derivative"] = True
        elements[f"y{d}"] = spec
        bonds.append([junctions[at], f"y{d}"])
    return {"name": "random_sensed", "bonds": bonds, "elements": elements}
