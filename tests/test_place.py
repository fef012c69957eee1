"""Sensor placement (``jfdi place``, jfdi._place): candidates, the analytic search, the Monte
Carlo ranking, the CLI and its refusals.

References: faultdiagnosistoolbox's structural sensor placement (``fdt_reference``), which
knows nothing of jfdi; ``jfdi table`` (``isolation_table``) on each set's model; ``jfdi run``
on a model file whose sensors are written by hand into the TOML text.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from helpers import run_cli, run_cli_here
from hypothesis import HealthCheck, assume, example, given, settings, strategies as st
from strategies import sensed_models

import jfdi
from jfdi._bondgraph.library import load_bond_graph
from jfdi._errors import JfdiInputError
from jfdi._place.candidates import parse_candidates, with_sensors
from jfdi._registry import REGISTRY

MODELS = Path(jfdi.__file__).parent / "models"
DC = "ia=Df@1a,w=Df@1m,ie=Df@1e"
# Three tanks: a level sensor on each tank, a flow sensor on each pipe.
TANKS = "h1=De@t1,h2=De@t2,h3=De@t3,q12=Df@p12,q23=Df@p23"


@pytest.fixture(scope="module")
def tanks():
    return jfdi.place("three_tank", TANKS)


@pytest.fixture(scope="module")
def motor():
    return jfdi.place("dc_motor", DC)


def _classes(d) -> list:
    return sorted(sorted(c) for c in d)


def test_model_file_round_trip():
    """A graph written by ``to_dict`` reads back equal (what each ranked set's model file
    is), units included."""
    from jfdi._io import to_toml

    paths = [*MODELS.glob("*.toml"), *(Path(__file__).parent / "models").rglob("*.toml")]
    n = 0
    for p in paths:
        try:
            bg = load_bond_graph(p)
        except JfdiInputError:
            continue  # the bad-model fixtures
        back = jfdi.BondGraph.from_dict(tomllib.loads(to_toml(bg.to_dict())))
        assert back == bg, p
        assert {k: e.unit for k, e in back.elements.items()} == {
            k: e.unit for k, e in bg.elements.items()
        }
        n += 1
    assert n >= 20


def test_candidate_spec():
    a, b = parse_candidates("a=De@t1:cost=2.5:noise=0.5, b=Df@p12:derivative")
    assert (a.name, a.type, a.junction, a.cost, a.noise, a.derivative) == (
        "a",
        "De",
        "t1",
        2.5,
        0.5,
        False,
    )
    assert (b.type, b.junction, b.cost, b.derivative) == ("Df", "p12", 1.0, True)


def test_candidate_file_equals_spec(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(
        '[candidates.ia]\ntype = "Df"\njunction = "1a"\ncost = 2.0\n'
        '[candidates.w]\ntype = "Df"\njunction = "1m"\n'
    )
    a = jfdi.place("dc_motor", str(f))
    b = jfdi.place("dc_motor", "ia=Df@1a:cost=2,w=Df@1m")
    assert a.to_json() == b.to_json()


def test_default_candidates_are_every_junction():
    from jfdi._place.candidates import default_candidates

    got = {(c.type, c.junction) for c in default_candidates(load_bond_graph("three_tank"))}
    assert got == {("De", "t1"), ("De", "t2"), ("De", "t3"), ("Df", "p12"), ("Df", "p23")}
    # A junction an installed sensor reads is no default candidate.
    got = {c.junction for c in default_candidates(load_bond_graph("three_tank_sensed"))}
    assert got == {"t2", "p12", "p23"}


def test_installed_sensors_stay(tanks):
    """The sensed tanks keep their level sensors on tanks 1 and 3 (cost 0): they reach the
    best isolation of all five candidates already, so the empty set is the minimal set."""
    p = jfdi.place("three_tank_sensed", "h2=De@t2")
    d = p.to_json()
    assert d["installed"] == ["h1", "h3"]
    assert d["minimal_sets"][0]["sensors"] == [] and d["minimal_sets"][0]["cost"] == 0
    assert d["max_isolation"] == tanks.to_json()["max_isolation"]


@pytest.mark.parametrize("which", ["tanks", "motor"])
def test_classes_equal_jfdi_table(which, request):
    """Each minimal set's classes and detectable parameters are those ``jfdi table`` reports
    for the model with those sensors installed."""
    p = request.getfixturevalue(which)
    graph = load_bond_graph("three_tank" if which == "tanks" else "dc_motor")
    by_name = {c.name: c for c in p.candidates}
    d = p.to_json()
    for m in [*d["minimal_sets"], *d["minimal_detection_sets"]]:
        model = with_sensors(graph, [by_name[n] for n in m["sensors"]]).to_model()
        table = jfdi.isolation_table(model)
        assert _classes(table.arr_classes) == _classes(m["classes"]), m["sensors"]
        assert sorted(set().union(*table.arrs.values())) == m["detectable"]


def test_minimal_sets_are_minimal(tanks):
    """No minimal set holds another; dropping any one sensor of a set loses what it reaches."""
    from jfdi._place.search import _refines, evaluate

    graph = load_bond_graph("three_tank")
    by_name = {c.name: c for c in tanks.candidates}
    best = tanks.search.best
    sets = [set(m.sensors) for m in tanks.search.isolation]
    assert sets and all(not a < b for a in sets for b in sets)
    for m in tanks.search.isolation:
        for drop in m.sensors:
            less = evaluate(graph, [by_name[n] for n in m.sensors if n != drop])
            assert not (less.detectable >= best.detectable and _refines(less.classes, best.classes))


def test_refusals_are_one_line_exit_2(tmp_path):
    out = tmp_path / "out"
    study = tmp_path / "s.toml"
    study.write_text(
        'name = "s"\nmodel = "three_tank"\nt_end = 1.0\ndt = 0.01\n[detector]\ndetect = ["arr"]\n'
    )
    cases = [
        (["dc_motor", "--candidates", "ia=Df@nowhere"], "is no junction"),
        (["dc_motor", "--candidates", "ia=De@1a"], "a De reads the common effort"),
        (["dc_motor_sensed", "--candidates", "z=Df@1a"], "duplicates the installed sensor 'ia'"),
        (["dc_motor", "--candidates", DC, "--max-sensors", "0"], "--max-sensors"),
        (["dc_motor", "--candidates", DC, "--study", str(study)], "is not the model placed"),
        (["dc_motor", "--candidates", "ia=Df@1a,ia=Df@1m"], "given twice"),
        (["dc_motor", "--candidates", "ia=Df@1a:cost=true"], "must be a number"),
        (["dc_motor", "--candidates", "ia=Df"], "expected NAME=De@JUNCTION"),
    ]
    for i, (args, words) in enumerate(cases):
        # The first as a user's process sees it, the others in this process (same entry point).
        r = (run_cli if i == 0 else run_cli_here)("place", *args, "--out", str(out))
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], (args, r.stderr)
        assert "Traceback" not in r.stderr
        assert not out.exists(), args


def test_beyond_the_budget_a_descent(monkeypatch, tanks):
    """Over the budget, every size that fits is searched, then a descent finds a set from
    which no sensor can be dropped: here the exhaustive search's one minimal set."""
    import jfdi._place.search as S

    monkeypatch.setattr(S, "MAX_SETS", 18)  # 32 sets: sizes 0 and 1 fit, then the descents
    p = jfdi.place("three_tank", TANKS)
    d, full = p.to_json(), tanks.to_json()
    assert d["search"]["method"] == "descent" and d["search"]["complete_to"] == 1
    assert d["search"]["examined"] <= 18
    assert full["search"]["method"] == "exhaustive"
    assert d["minimal_sets"] == full["minimal_sets"]
    assert d["minimal_detection_sets"] == full["minimal_detection_sets"]  # size 1: complete
    monkeypatch.setattr(S, "MAX_SETS", 10)
    with pytest.raises(JfdiInputError, match="even a descent needs 11 derivations"):
        jfdi.place("three_tank", TANKS)


def _hand_written(tmp_path, sensors: list[str]) -> Path:
    """dc_motor.toml with Df sensors appended to its TOML text by hand."""
    text = (MODELS / "dc_motor.toml").read_text()
    site = {"ia": "1a", "w": "1m", "ie": "1e"}
    extra = "".join(f'\n[elements.{s}]\ntype = "Df"\n' for s in sensors)
    bonds = ", ".join(f'["{site[s]}", "{s}"]' for s in sensors)
    text = text.replace("bonds = [", f"bonds = [{bonds}, ", 1) + extra
    path = tmp_path / f"dc_motor_{'_'.join(sensors)}.toml"
    path.write_text(text)
    return path


TINY = """name = "tiny_place"
model = "{model}"
t_end = 3.0
dt = 0.004
scenarios = 40
seed = 11
[faults]
parameters = "all"
kinds = ["abrupt"]
magnitude = [-0.2, 0.2]
onset = [1.0, 2.0]
[noise]
sigma = [0.003]
[detector]
detect = ["arr"]
target_false_alarm = 0.05
calibration = 60
[detector.arr]
statistic = "mean"
window = 0.05
"""


def test_ranking_equals_jfdi_run(tmp_path):
    """The ranking runs end to end; a ranked set's rates and delay are those of ``jfdi run``
    on the study with those sensors written into the model file. A set whose sensors do not
    determine every state (``ia`` alone) runs the ARR family only."""
    study = tmp_path / "study.toml"
    study.write_text(TINY.format(model="dc_motor"))
    out = tmp_path / "place"
    p = jfdi.place("dc_motor", DC, study=str(study), top=1, out=out, log=lambda *a: None)
    d = json.loads((out / "placement.json").read_text())
    assert d == json.loads(json.dumps(p.to_json()))
    assert [e["sensors"] for e in sorted(d["ranking"], key=lambda e: e["set"])] == [
        ["ia"],
        ["ia", "w", "ie"],
    ]
    assert sorted(e["rank"] for e in d["ranking"]) == [1, 2]
    # The pinned keys (issue 24), as the contract check holds them.
    assert {"candidates", "max_isolation", "minimal_sets", "ranking"} <= set(d)
    for m in d["minimal_sets"]:
        assert {"sensors", "cost", "classes", "detectable", "cancellations"} <= set(m)
    pinned = {"sensors", "cost", "detection_rate", "false_alarm_rate", "delay"}
    pinned |= {"isolation_accuracy", "exact_class_rate", "by_fault"}
    for e in d["ranking"]:
        assert pinned <= set(e) and {"median", "p90"} <= set(e["delay"])
    assert (out / "figures" / "placement.png").stat().st_size > 10_000
    for e in d["ranking"]:
        # An ordinary study folder: jfdi report works on it.
        assert (out / e["study"] / "summary.json").exists()
    one = next(e for e in d["ranking"] if e["sensors"] == ["ia"])
    assert one["families"] == ["arr"] and one["families_dropped"] == {}
    unavailable = json.loads((out / one["study"] / "summary.json").read_text())
    # Every family that needs the measured states (one current does not determine them).
    states = {f for f, d in REGISTRY.items() if d.needs == "states"}
    assert set(unavailable["families_unavailable"]) == states >= {"energy", "state"}
    model = _hand_written(tmp_path, ["ia"])
    alone = tmp_path / "alone.toml"
    alone.write_text(TINY.format(model=model))
    s = jfdi.run_study(str(alone), tmp_path / "run", log=lambda *a: None)
    for key in ("detection_rate", "false_alarm_rate", "isolation_accuracy", "exact_class_rate"):
        assert one[key] == s[key], key
    assert one["delay"]["median"] == s["delay"]["median"]
    assert one["delay"]["p90"] == s["delay"]["p90"]
    resolved = json.loads((tmp_path / "run" / "resolved.json").read_text())
    assert resolved["threshold"] is None and resolved["isolation_thresholds"] is None
    # Resumed, not rerun: the same placement again reads every set's finished study.
    again = jfdi.place("dc_motor", DC, study=str(study), top=1, out=out, log=lambda *a: None)
    assert again.to_json() == p.to_json()


# -- against faultdiagnosistoolbox's structural placement (tests/fdt_reference.py) ----------


def _ours(data: dict, candidates: dict) -> dict:
    """jfdi's answer in the reference's shape (sets as sorted name lists)."""
    graph = jfdi.BondGraph.from_dict(data)
    chosen = [jfdi.Candidate(n, t, j) for n, (t, j) in candidates.items()]
    d = jfdi.place(graph, chosen).to_json()
    sets = lambda key: sorted(sorted(m["sensors"]) for m in d[key])  # noqa: E731
    out = {
        "isolation": sets("minimal_sets"),
        "detection": sets("minimal_detection_sets"),
        "max_classes": _classes(d["max_isolation"]),
    }
    return out | {"cancellations": d["max_cancellations"]}


def _agrees(ours: dict, ref: dict, products: bool = False) -> None:
    """Equal where no product cancels. Where one does (``cancellations``, or ``products``: a
    modulated TF/GY, θ·x, whose relations may cancel or need a nonlinear solve), jfdi claims
    no more than the structure: its best classes are unions of the structural ones, and each
    set it says detects every fault holds a set the structure says does."""
    cancelled = ours.pop("cancellations")
    sort = lambda d: {k: sorted(v, key=lambda s: (len(s), s)) for k, v in d.items()}  # noqa: E731
    if not cancelled and not products:
        assert sort(ours) == sort(ref)
        return
    from jfdi._place.search import _refines

    coarse = [frozenset(c) for c in ours["max_classes"]]
    assert _refines([frozenset(c) for c in ref["max_classes"]], coarse)
    for d in ours["detection"]:
        assert any(set(r) <= set(d) for r in ref["detection"]), d


@pytest.mark.parametrize(
    "name",
    ["three_tank", "dc_motor", "three_tank_sensed", "rlc", "rlc_ladder", "sf_tf", "tf_chain"],
)
def test_minimal_sets_equal_the_structural_reference(name):
    """The issue's two cases (three tanks: a level sensor on each tank and a flow sensor on
    each pipe; the DC motor: its current and speed sensors) and the reference's other cases:
    jfdi's minimal sets and classes are faultdiagnosistoolbox's structural answer."""
    pytest.importorskip("faultdiagnosistoolbox")
    from test_placement_fdt_reference import CASES

    data, candidates, expected = CASES[name]
    _agrees(_ours(data, candidates), expected)


def test_a_duplicate_of_an_installed_sensor_is_refused():
    """The reference's dc_motor_sensed case (a second current sensor on 1a) is bad input."""
    with pytest.raises(JfdiInputError, match="duplicates the installed sensor 'ia'"):
        jfdi.place("dc_motor_sensed", "ia2=Df@1a")


# Found by this property: a modulated TF (jfdi needs a second sensor to detect what the
# structure says the installed one does) and a modulated GY read by an accelerometer.
MODULATED_TF = {
    "name": "random_sensed",
    "bonds": [
        ["j0", "I0a"],
        ["j0", "I0b"],
        ["j1", "R1a"],
        ["j1", "TF1"],
        ["TF1", "j0"],
        ["Sf0", "j1"],
        ["j1", "y0"],
    ],
    "elements": {
        "j0": {"type": "1"},
        "j1": {"type": "0"},
        "I0a": {"type": "I", "value": 1.199956017566893},
        "I0b": {"type": "I", "value": 2.9332098378073193, "initial": -1.2720193206825314},
        "R1a": {"type": "R", "value": 1.7396739102795868},
        "TF1": {"type": "TF", "value": -4.489443537111833, "modulated_by": "I0b"},
        "Sf0": {
            "type": "Sf",
            "signal": "square",
            "value": 0.56,
            "amplitude": 1.556,
            "frequency": 1.556,
        },
        "y0": {"type": "De"},
    },
}
MODULATED_GY = {
    "name": "random_sensed",
    "bonds": [
        ["j0", "I0a"],
        ["j0", "I0b"],
        ["j1", "R1a"],
        ["j1", "GY1"],
        ["GY1", "j0"],
        ["Se0", "j0"],
        ["j0", "y0"],
    ],
    "elements": {
        "j0": {"type": "1"},
        "j1": {"type": "1"},
        "I0a": {"type": "I", "value": 1.199956017566893},
        "I0b": {"type": "I", "value": 2.9332098378073193, "initial": -1.2720193206825314},
        "R1a": {"type": "R", "value": 1.7396739102795868},
        "GY1": {"type": "GY", "value": 4.489443537111833, "modulated_by": "I0a"},
        "Se0": {"type": "Se", "value": 1.0},
        "y0": {"type": "Df", "derivative": True},
    },
}


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# Up to 2 junctions: with 3, a draw can put 3 sensors on 4 storages, whose ARR derivation
# spends its causality budget (a minute) before it refuses.
@given(data=sensed_models(max_junctions=2, max_detectors=1), strip=st.booleans())
@example(data=MODULATED_TF, strip=False)
@example(data=MODULATED_GY, strip=True)
def test_random_models_equal_the_structural_reference(data, strip):
    """On random sensed bond graphs (their detectors sometimes removed), a candidate on every
    other junction: jfdi's minimal sets are the structural reference's where nothing
    cancels."""
    pytest.importorskip("faultdiagnosistoolbox")
    from fdt_reference import (
        fdt_model,
        fdt_sensor_placement,
        junction_candidates,
        without_detectors,
    )

    if strip:
        data = without_detectors(data)
    assume(not fdt_model(data).IsUnderdetermined())
    candidates = junction_candidates(data)
    assume(candidates)
    products = any("modulated_by" in e for e in data["elements"].values())
    _agrees(_ours(data, candidates), fdt_sensor_placement(data, candidates), products)
