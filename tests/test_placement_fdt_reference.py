"""The sensor-placement reference (``fdt_sensor_placement`` in ``tests/fdt_reference.py``) for
``jfdi place``, checked two independent ways: brute force over every candidate subset with the
reference's isolability classes and detectable set, and faultdiagnosistoolbox's own algorithm
(``SensorPlacementIsolability`` / ``SensorPlacementDetectability``, Krysander & Frisk 2008).

The minimal sets recorded here are what ``jfdi place`` is to be compared with:

* three_tank (no detectors; candidates a De on each tank t1, t2, t3: h1, h2, h3, a Df on
  each pipe p12, p23: q12, q23): isolation {h1, h3}; detection any one of the five; max
  classes {C1}, {C2}, {C3, Rout}, {R12}, {R23} (three_tank_h1h3's).
* dc_motor (no detectors; candidates Df ia on 1a, w on 1m, ie on 1e): isolation
  {ia, ie, w}; detection {ia} or {w}; max classes {J, b}, {La, Ra}, {Le}, {Re}, {k}
  (dc_motor_sensed's, the issue's).

The toolbox as shipped finds {ie, w} for the DC motor and no sensor for a flow-sourced TF;
both flaws are fixed by switches of ``fdt_sensor_placement_toolbox`` (see the docstring of
``fdt_sensor_placement``). Fixed, it agrees with the brute force on every case here but
tf_chain, and on random models without a TF or GY; with two-ports it can read isolability
otherwise (one-way pairs, a split modulus fault left free): it equals the brute force in that
reading (``toolbox_reading=True``) everywhere.
"""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

pytest.importorskip("faultdiagnosistoolbox")

from fdt_reference import (  # noqa: E402
    candidate_variables,
    fdt_detectable,
    fdt_isolability,
    fdt_model,
    fdt_mso_classes,
    fdt_sensor_placement,
    fdt_sensor_placement_toolbox,
    junction_candidates,
    load,
    with_detectors,
    without_detectors,
)
from hypothesis import HealthCheck, assume, given, settings, strategies as st  # noqa: E402
from strategies import sensed_models  # noqa: E402

BUILTIN = Path(__file__).parents[1] / "jfdi" / "models"

THREE_TANK = {
    "h1": ("De", "t1"),
    "h2": ("De", "t2"),
    "h3": ("De", "t3"),
    "q12": ("Df", "p12"),
    "q23": ("Df", "p23"),
}
DC_MOTOR = {"ia": ("Df", "1a"), "w": ("Df", "1m"), "ie": ("Df", "1e")}

# A hand-made RLC ladder: Se → 1 (R1, L1) → 0 (C1) → 1 (R2, L2) → 0 (C2, R3).
LADDER = {
    "name": "rlc_ladder",
    "bonds": [
        b.split("-")
        for b in "V-s1 s1-R1 s1-L1 s1-n1 n1-C1 n1-s2 s2-R2 s2-L2 s2-n2 n2-C2 n2-R3".split()
    ],
    "elements": {
        "V": {"type": "Se", "value": 1.0},
        "s1": {"type": "1"},
        "R1": {"type": "R", "value": 1.0},
        "L1": {"type": "I", "value": 0.5},
        "n1": {"type": "0"},
        "C1": {"type": "C", "value": 0.2},
        "s2": {"type": "1"},
        "R2": {"type": "R", "value": 2.0},
        "L2": {"type": "I", "value": 0.3},
        "n2": {"type": "0"},
        "C2": {"type": "C", "value": 0.1},
        "R3": {"type": "R", "value": 4.0},
    },
}
LADDER_CANDIDATES = {"i1": ("Df", "s1"), "u1": ("De", "n1"), "i2": ("Df", "s2"), "u2": ("De", "n2")}

# A flow source on a transformer: Sf → TF g → 1 (R, L).
SF_TF = {
    "name": "sf_tf",
    "bonds": [["S", "g"], ["g", "j"], ["j", "R"], ["j", "L"]],
    "elements": {
        "S": {"type": "Sf", "value": 1.0},
        "g": {"type": "TF", "value": 2.0},
        "j": {"type": "1"},
        "R": {"type": "R", "value": 1.0},
        "L": {"type": "I", "value": 1.0},
    },
}

# Two transformers in a chain, a pressure sensor h0 at the source end:
# Sf → 0 t0 (C0, De h0) → TF m1 → 1 s1 (I1) → TF m2 → 0 t2 (C2).
TF_CHAIN = {
    "name": "tf_chain",
    "bonds": [b.split("-") for b in "Q-t0 t0-C0 t0-m1 m1-s1 s1-I1 s1-m2 m2-t2 t2-C2 t0-h0".split()],
    "elements": {
        "Q": {"type": "Sf", "value": 1.0},
        "t0": {"type": "0"},
        "C0": {"type": "C", "value": 1.0},
        "m1": {"type": "TF", "value": 2.0},
        "s1": {"type": "1"},
        "I1": {"type": "I", "value": 1.0},
        "m2": {"type": "TF", "value": 3.0},
        "t2": {"type": "0"},
        "C2": {"type": "C", "value": 1.0},
        "h0": {"type": "De"},
    },
}

# name: (model dict, candidates, the reference's answer). Where the toolbox (fixed) answers
# otherwise, TOOLBOX_DIFFERS below says how.
CASES = {
    "three_tank": (
        load(BUILTIN / "three_tank.toml"),
        THREE_TANK,
        {
            # The levels at both ends; the middle tank and the flows follow.
            "isolation": [["h1", "h3"]],
            # Any one sensor makes every fault detectable.
            "detection": [["h1"], ["h2"], ["h3"], ["q12"], ["q23"]],
            "max_classes": [["C1"], ["C2"], ["C3", "Rout"], ["R12"], ["R23"]],
        },
    ),
    "dc_motor": (
        load(BUILTIN / "dc_motor.toml"),
        DC_MOTOR,
        {
            # All three: without ia, {J, La, Ra, b, k} stay one class; without w, the same;
            # without ie, {Le, Re} (and k joins them analytically).
            "isolation": [["ia", "ie", "w"]],
            # ie alone sees the field circuit only.
            "detection": [["ia"], ["w"]],
            "max_classes": [["J", "b"], ["La", "Ra"], ["Le"], ["Re"], ["k"]],
        },
    ),
    # Every junction of the sensed motor has a detector: the one candidate left is a second
    # current sensor on 1a (its own variable), which adds nothing.
    "dc_motor_sensed": (
        load(BUILTIN / "dc_motor_sensed.toml"),
        {"ia2": ("Df", "1a")},
        {
            "isolation": [[]],
            "detection": [[]],
            "max_classes": [["J", "b"], ["La", "Ra"], ["Le"], ["Re"], ["k"]],
        },
    ),
    # h1 and h3 installed already reach what the remaining junctions could add.
    "three_tank_sensed": (
        load(BUILTIN / "three_tank_sensed.toml"),
        {"h2": ("De", "t2"), "q12": ("Df", "p12"), "q23": ("Df", "p23")},
        {
            "isolation": [[]],
            "detection": [[]],
            "max_classes": [["C1"], ["C2"], ["C3", "Rout"], ["R12"], ["R23"]],
        },
    ),
    # One class with or without the current sensor: isolation needs it all the same
    # (isolation includes detection).
    "rlc": (
        load(BUILTIN / "rlc.toml"),
        {"i": ("Df", "s")},
        {"isolation": [["i"]], "detection": [["i"]], "max_classes": [["C1", "L1", "R1"]]},
    ),
    "rlc_ladder": (
        LADDER,
        LADDER_CANDIDATES,
        {
            "isolation": [["i1", "u2"]],
            "detection": [["i1"], ["i2"], ["u1"], ["u2"]],
            "max_classes": [["C1"], ["C2", "R3"], ["L1", "R1"], ["L2", "R2"]],
        },
    ),
    "sf_tf": (
        SF_TF,
        {"y": ("Df", "j")},
        # Only the TF's flow relation is redundant: g detected, R and L never.
        {"isolation": [["y"]], "detection": [["y"]], "max_classes": [["L", "R"], ["g"]]},
    ),
    "tf_chain": (
        TF_CHAIN,
        {"q1": ("Df", "s1"), "h2": ("De", "t2")},
        {
            "isolation": [["h2", "q1"]],
            "detection": [[]],
            "max_classes": [["C0"], ["C2"], ["I1"], ["m1"], ["m2"]],
        },
    ),
}

# The toolbox's (fixed) isolation sets where they differ from the reference's. tf_chain: with
# h0 and h2 it isolates m1 from m2 through m2's power balance e1·f1 = e2·f2 (its split fault
# left free, not its relations removed); in the reference every MSO with m1 has m2 until q1
# is installed too.
TOOLBOX_DIFFERS = {"tf_chain": [["h2"]]}

# The toolbox as shipped (0.12.5, both switches off), where it differs from the fixed one.
SHIPPED_DIFFERS = {
    # The maximal-fault-block reduction before the restriction to the candidates: decoupling
    # Ra with w installed, J's set (which holds ia) was dropped.
    "dc_motor": {"isolation": [["ie", "w"]], "detection": [["ia"], ["w"]]},
    # The modulus read from the TF's effort relation, always just-determined.
    "sf_tf": {"isolation": [[]], "detection": [[]]},
}


@functools.cache
def brute(name: str, toolbox_reading: bool = False) -> dict:
    data, candidates, _ = CASES[name]
    return fdt_sensor_placement(data, candidates, toolbox_reading=toolbox_reading)


@functools.cache
def toolbox(name: str, every_fault_block=True, split_faults=True, bond=0) -> dict:
    data, candidates, _ = CASES[name]
    return fdt_sensor_placement_toolbox(
        data, candidates, every_fault_block=every_fault_block, split_faults=split_faults, bond=bond
    )


@pytest.mark.parametrize("name", sorted(CASES))
def test_brute_force_gives_the_recorded_sets(name):
    assert brute(name) == CASES[name][2]


@pytest.mark.parametrize("name", sorted(CASES))
def test_toolbox_algorithm_agrees(name):
    expected = CASES[name][2]
    got = toolbox(name)
    assert got["detection"] == expected["detection"]
    assert got["max_classes"] == expected["max_classes"]
    assert got["isolation"] == TOOLBOX_DIFFERS.get(name, expected["isolation"])
    # The difference is the toolbox's reading of isolability, nothing else.
    assert brute(name, toolbox_reading=True) == got
    # Which of a junction's bonds carries the sensor does not matter.
    assert toolbox(name, bond=-1) == got


@pytest.mark.parametrize("name", sorted(CASES))
def test_toolbox_as_shipped(name):
    fixed, shipped = toolbox(name), toolbox(name, every_fault_block=False, split_faults=False)
    want = SHIPPED_DIFFERS.get(name, {})
    for key in ("isolation", "detection"):
        assert shipped[key] == want.get(key, fixed[key])


def test_each_switch_alone():
    """dc_motor: either switch alone gives {ia, ie, w}: with k's fault split (d_k in both
    port relations), the subproblems decoupling k, J and b (w installed) ask for ia, though
    the one decoupling Ra still loses it. sf_tf: both are needed: split alone, g's new
    equation lies below the maximal blocks of R and L, whose sets miss y's flow, and g's own
    set, which has it, is dropped; the other switch alone still reads g from the effort
    relation."""
    for every, split in ((True, False), (False, True)):
        assert toolbox("dc_motor", every, split)["isolation"] == [["ia", "ie", "w"]]
        got = toolbox("sf_tf", every, split)
        assert got["detection"] == [[]] and got["isolation"] == [[]]


def test_dc_motor_without_ia_or_w_is_one_class_and_analytic_classes_agree():
    """Why all three: the classes {w, ie} and {ia, ie} reach (one residual for the armature
    and the shaft), and the minimal sets in the analytic reading (MSO classes less the
    parameters that cancel, jfdi's ARR view) are the same: without ie, k joins {Le, Re}
    analytically, which is no nearer the max."""
    data = load(BUILTIN / "dc_motor.toml")
    for pair in (("w", "ie"), ("ia", "ie")):
        chosen = with_detectors(data, {n: DC_MOTOR[n] for n in pair})
        assert fdt_isolability(chosen)[2] == [["J", "La", "Ra", "b", "k"], ["Le"], ["Re"]]
    no_ie = with_detectors(data, {n: DC_MOTOR[n] for n in ("ia", "w")})
    assert fdt_isolability(no_ie)[2] == [["J", "b"], ["La", "Ra"], ["Le", "Re"], ["k"]]
    assert fdt_mso_classes(no_ie, analytic=True) == [["J", "b"], ["La", "Ra"], ["Le", "Re", "k"]]
    full = fdt_mso_classes(with_detectors(data, DC_MOTOR), analytic=True)
    assert full == CASES["dc_motor"][2]["max_classes"]
    for drop in DC_MOTOR:
        rest = {n: c for n, c in DC_MOTOR.items() if n != drop}
        assert fdt_mso_classes(with_detectors(data, rest), analytic=True) != full


def test_empty_toolbox_answers():
    """The toolbox answers [] where every fault is detected already and [[]] (one empty
    hitting set) where nothing is needed or nothing helps; both come back as [[]]."""

    def raw(data, candidates):
        model = fdt_model(data)
        model.PossibleSensorLocations(list(candidate_variables(data, candidates).values()))
        model.SensorLocationsWithFaults()
        return model.SensorPlacementDetectability()[1], model.SensorPlacementIsolability()[1]

    tank, cands, _ = CASES["three_tank_sensed"]
    det, iso = raw(tank, cands)
    assert det == [] and [list(s) for s in iso] == [[]]
    # sf_tf with y installed: g is detected; a second sensor on j cannot reach R or L.
    sensed = with_detectors(SF_TF, {"y": ("Df", "j")})
    det, iso = raw(sensed, {"y2": ("Df", "j")})
    assert [list(s) for s in det] == [[]] and [list(s) for s in iso] == [[]]
    for how in (fdt_sensor_placement, fdt_sensor_placement_toolbox):
        got = how(sensed, {"y2": ("Df", "j")})
        assert got["isolation"] == got["detection"] == [[]]


def test_no_candidates():
    data, _, _ = CASES["dc_motor_sensed"]
    for how in (fdt_sensor_placement, fdt_sensor_placement_toolbox):
        assert how(data, {}) == {
            "isolation": [[]],
            "detection": [[]],
            "max_classes": fdt_isolability(data)[2],
        }


def test_refusals():
    data = load(BUILTIN / "dc_motor.toml")
    for how in (fdt_sensor_placement, fdt_sensor_placement_toolbox):
        with pytest.raises(ValueError, match="both measure f0"):
            how(data, {"ia": ("Df", "1a"), "ia2": ("Df", "1a")})
        with pytest.raises(ValueError, match="needs a 0-junction"):
            how(data, {"u": ("De", "1a")})
        with pytest.raises(ValueError, match="already has an element"):
            how(data, {"Ra": ("Df", "1a")})
        with pytest.raises(ValueError, match="not De or Df"):
            how(data, {"x": ("Sf", "1a")})


def test_underdetermined_model_is_refused_by_the_toolbox_way():
    """Two effort sources on one 0-junction leave the split of the flow between them
    undetermined; the toolbox prints and returns None there, the reference raises."""
    data = {
        "name": "two_se",
        "bonds": [["Se0", "t"], ["Se1", "t"], ["t", "C"]],
        "elements": {
            "Se0": {"type": "Se", "value": 1.0},
            "Se1": {"type": "Se", "value": 1.0},
            "t": {"type": "0"},
            "C": {"type": "C", "value": 1.0},
        },
    }
    assert fdt_model(data).IsUnderdetermined()
    with pytest.raises(ValueError, match="underdetermined"):
        fdt_sensor_placement_toolbox(data, {"h": ("De", "t")})
    # The brute force answers: the efforts are overdetermined already (two sources), h adds
    # nothing there, and C stays undetected whatever is installed.
    got = fdt_sensor_placement(data, {"h": ("De", "t")})
    assert got == {"isolation": [[]], "detection": [[]], "max_classes": [["C"]]}
    assert fdt_detectable(with_detectors(data, {"h": ("De", "t")})) == []


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=sensed_models(max_junctions=3, max_detectors=1), strip=st.booleans())
def test_random_models(data, strip):
    """On random sensed bond graphs (their detectors sometimes removed; a candidate on every
    other junction): the fixed toolbox is the brute force in its reading, detection always
    agrees, and isolation too without a TF or GY."""
    if strip:
        data = without_detectors(data)
    assume(not fdt_model(data).IsUnderdetermined())
    candidates = junction_candidates(data)
    toolbox = fdt_sensor_placement_toolbox(data, candidates)
    assert fdt_sensor_placement(data, candidates, toolbox_reading=True) == toolbox
    ours = fdt_sensor_placement(data, candidates)
    assert ours["detection"] == toolbox["detection"]
    if not any(s["type"] in ("TF", "GY") for s in data["elements"].values()):
        assert ours == toolbox
