"""The validation layer (``jfdi._validate``) and its consumers, by what is validated: single
values, study files and ``Study(...)``, model files and the builder, the CLI flags, and the
TOML round trip. Every refusal is one line naming the file, the section and the field."""

from __future__ import annotations

import math
import tomllib

import pytest
import tomli_w
from helpers import run_cli
from hypothesis import given, settings, strategies as st

import jfdi
from jfdi import _validate as V
from jfdi._io import to_toml

# -- single values ------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [True, False, "1", None, [1.0], float("nan"), float("inf")])
def test_number_refuses_non_numbers(bad):
    with pytest.raises(V.Invalid):
        V.number(bad)


@pytest.mark.parametrize("bad", [1.0, 1.5, True, "3", None, float("inf")])
def test_a_count_is_an_integer(bad):
    with pytest.raises(V.Invalid, match="integer"):
        V.integer(bad)


@pytest.mark.parametrize("bad", [0, 1, "false", "true", None, 0.0])
def test_boolean_is_true_or_false(bad):
    with pytest.raises(V.Invalid, match="true or false"):
        V.boolean(bad)


def test_numbers_are_bounded():
    assert V.number(1e150) == 1e150
    for bad in (1e151, -1e300, 1e300):
        with pytest.raises(V.Invalid, match="at most 1e\\+150"):
            V.number(bad)
    assert V.number(1e-300) == 1e-300  # tiny is fine unless it is a divisor
    with pytest.raises(V.Invalid, match="at least 1e-150"):
        V.number(1e-300, tiny=True)


def test_integers_keep_their_type():
    assert V.integer(3) == 3 and type(V.integer(3)) is int
    assert type(V.number(3)) is float


@pytest.mark.parametrize("good", ["R1", "_x", "a.b", "Ra", "x_2.y"])
def test_names_rule_accepts(good):
    assert V.name(good) == good


@pytest.mark.parametrize("bad", ["R 2", "Ω1", "", "R|a", "1a", "a-b", "a=b", 5, None])
def test_names_rule_refuses(bad):
    with pytest.raises(V.Invalid, match=r"\[A-Za-z_\]"):
        V.name(bad)


@pytest.mark.parametrize("bad", ["t", "R_d", "r_x", "x_H_p", "x_true_p", "u_V", "y_V"])
def test_reserved_state_names(bad):
    with pytest.raises(V.Invalid, match="reserved"):
        V.state_name(bad)
    assert V.state_name("x_H") == "x_H" and V.state_name("tt") == "tt"


def test_choice_names_the_allowed_values():
    with pytest.raises(V.Invalid) as info:
        V.choice("measurd", ("measured", "parallel"))
    assert str(info.value) == "must be one of measured, parallel (got 'measurd')"


def test_fault_spec():
    assert V.fault_spec("b=1.0@3.5") == ("b", 1.0, 3.5, None)
    assert V.fault_spec(" Ra = 1.5@0.5:1.5 ") == ("Ra", 1.5, 0.5, 1.5)
    for bad in ("R|a=1@0.5", "R 2=1@0.5", "Ω1=1@0.5", "=1@0.5", "b=x@1", "b=1@nan", "b=1e300@1"):
        with pytest.raises(V.Invalid):
            V.fault_spec(bad)


# -- study files and Study(...) -----------------------------------------------------------------

BASE = dict(
    name="v",
    model="dc_motor",
    t_end=1.0,
    dt=0.01,
    max_step=0.01,
    scenarios=16,
    chunk=16,
    detector={"calibration": 16},
)


def study_error(change: dict) -> str:
    d = {**BASE}
    for k, v in change.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    with pytest.raises(jfdi.JfdiInputError) as info:
        jfdi.Study.from_dict(d, source="s.toml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("s.toml: "), msg
    return msg


# (change, section and field named in the error)
ISSUE_11 = [
    ({"faults": {"magnitude": [True]}}, "[faults] magnitude:"),
    ({"noise": {"sigma": [True]}}, "[noise] sigma:"),
    ({"detector": {"isolation_thresholds": [math.inf] * 3}}, "[detector] isolation_thresholds:"),
    ({"detector": {"form": "measurd"}}, "[detector] form:"),
]


@pytest.mark.parametrize("change, where", ISSUE_11)
def test_issue_11_bad_values(change, where):
    assert where in study_error(change)


def test_form_error_is_exact():
    msg = study_error({"detector": {"form": "measurd"}})
    assert msg == "s.toml: [detector] form: must be one of measured, parallel (got 'measurd')"


BOOLEANS_FOR_NUMBERS = [
    ({"t_end": True}, "t_end:"),
    ({"dt": True}, "dt:"),
    ({"scenarios": True}, "scenarios:"),
    ({"seed": False}, "seed:"),
    ({"healthy_fraction": True}, "healthy_fraction:"),
    ({"chunk": True}, "chunk:"),
    ({"faults": {"magnitude": {"low": True, "high": 0.5}}}, "[faults] magnitude:"),
    ({"faults": {"onset": [True, 0.5]}}, "[faults] onset:"),
    ({"faults": {"drift_duration": [True, 2.0]}}, "[faults] drift_duration:"),
    ({"noise": {"sigma": True}}, "[noise] sigma:"),
    ({"uncertainty": {"relative": True}}, "[uncertainty] relative:"),
    ({"detector": {"threshold": True}}, "[detector] threshold:"),
    ({"detector": {"target_false_alarm": True}}, "[detector] target_false_alarm:"),
    ({"detector": {"window": True}}, "[detector] window:"),
    ({"detector": {"isolation_thresholds": [True, 1.0, 1.0]}}, "isolation_thresholds:"),
    ({"detector": {"isolation_quantile": True}}, "[detector] isolation_quantile:"),
    ({"detector": {"isolation_margin": True}}, "[detector] isolation_margin:"),
    ({"detector": {"calibration": True}}, "[detector] calibration:"),
    ({"detector": {"grid": True}}, "[detector] grid:"),
    ({"sources": {"Va": True}}, "[sources]"),
]


@pytest.mark.parametrize("change, where", BOOLEANS_FOR_NUMBERS)
def test_a_boolean_is_not_a_number(change, where):
    assert where in study_error(change)


FLOATS_FOR_COUNTS = [
    ({"scenarios": 1.0}, "scenarios:"),
    ({"scenarios": 1.5}, "scenarios:"),
    ({"seed": 2.0}, "seed:"),
    ({"chunk": 16.0}, "chunk:"),
    ({"detector": {"calibration": 16.0}}, "[detector] calibration:"),
    ({"detector": {"grid": 25.0}}, "[detector] grid:"),
]


@pytest.mark.parametrize("change, where", FLOATS_FOR_COUNTS)
def test_a_float_is_not_a_count(change, where):
    msg = study_error(change)
    assert where in msg and "integer" in msg


NOT_BOOLEANS = [
    {"detector": {"bias_correction": "false"}},
    {"detector": {"bias_correction": 0}},
    {"faults": {"magnitude": {"low": 0.1, "high": 0.5, "symmetric": "false"}}},
    {"faults": {"magnitude": {"low": 0.1, "high": 0.5, "symmetric": 0}}},
]


@pytest.mark.parametrize("change", NOT_BOOLEANS)
def test_a_boolean_is_true_or_false(change):
    assert "true or false" in study_error(change)


@pytest.mark.parametrize(
    "change, where",
    [
        ({"nme": "x"}, "unknown key 'nme'"),
        ({"faults": {"count": 2}}, "unknown key 'count' in [faults]"),
        ({"noise": {"sigmas": [0.1]}}, "unknown key 'sigmas' in [noise]"),
        ({"uncertainty": {"rel": 0.1}}, "unknown key 'rel' in [uncertainty]"),
        ({"detector": {"thresold": 1.0}}, "unknown key 'thresold' in [detector]"),
        ({"faults": {"magnitude": {"low": 0.1, "high": 0.5, "sym": True}}}, "unknown key 'sym'"),
    ],
)
def test_unknown_keys(change, where):
    msg = study_error(change)
    assert where in msg and "allowed" in msg


@pytest.mark.parametrize(
    "change, where",
    [
        ({"noise": {"sigma": 1e300}}, "[noise] sigma:"),
        ({"noise": {"sigma": [0.0, 1e300]}}, "[noise] sigma:"),
        ({"faults": {"magnitude": [1e300]}}, "[faults] magnitude:"),
        ({"faults": {"magnitude": {"low": 0.1, "high": 1e300}}}, "[faults] magnitude:"),
        ({"sources": {"Va": 1e300}}, "[sources] Va:"),
        ({"detector": {"window": 1e300}}, "[detector] window:"),
        ({"detector": {"threshold": 1e300}}, "[detector] threshold:"),
        ({"t_end": 1e300}, "t_end:"),
        ({"scenarios": 10**12}, "scenarios:"),
        ({"detector": {"calibration": 10**12}}, "[detector] calibration:"),
        ({"detector": {"grid": 1_000_000}}, "[detector] grid:"),
        ({"max_step": 1e-12}, "max_step:"),
        ({"t_end": 1e7, "dt": 0.001, "max_step": None}, "steps per scenario"),
    ],
)
def test_absurd_sizes_are_refused_up_front(change, where):
    assert where in study_error(change)


@pytest.mark.parametrize(
    "change, where",
    [
        ({"faults": {"magnitude": {"low": 0.1}}}, "needs 'high'"),
        ({"faults": {"magnitude": 0.5}}, "[faults] magnitude:"),
        ({"faults": {"magnitude": []}}, "[faults] magnitude:"),
        ({"faults": {"magnitude": [0.0, 0.2]}}, "healthy"),
        ({"faults": {"parameters": ["b", "b"]}}, "twice"),
        ({"faults": {"parameters": "none"}}, "'all'"),
        ({"faults": {"parameters": ["R|a"]}}, "[faults] parameters:"),
        ({"faults": {"kinds": ["abrupt", "abrupt"]}}, "twice"),
        ({"faults": {"kinds": ["jump"]}}, "one of abrupt, drift"),
        ({"faults": {"onset": [0.2, 5.0]}}, "[faults] onset:"),
        ({"detector": {"grid": 0}}, "[detector] grid:"),
        ({"detector": {"grid": -3}}, "[detector] grid:"),
        ({"detector": {"window": 0.001}}, "at least dt"),
        ({"detector": {"window": 5.0}}, "at most t_end"),
        ({"detector": {"threshold": "high"}}, "'auto'"),
        ({"detector": {"isolation_thresholds": [1.0, -1.0, 1.0]}}, "positive"),
        ({"detector": {"isolation_thresholds": [1.0, math.nan, 1.0]}}, "finite"),
        ({"description": 5}, "description:"),
        ({"name": ""}, "name:"),
        ({"dtype": "float16"}, "one of float64, float32"),
        ({"uncertainty": {"distribution": "cauchy"}}, "one of uniform, normal"),
        ({"examples": ["R|a=1@0.5"]}, "examples:"),
        ({"examples": "b=1@0.5"}, "examples:"),
        ({"dt": 2.0}, "must not exceed"),
        ({"faults": 5}, "[faults] must be a table"),
    ],
)
def test_other_bad_values(change, where):
    assert where in study_error(change)


def test_missing_required_key():
    d = dict(BASE)
    del d["dt"]
    with pytest.raises(jfdi.JfdiInputError, match="missing 'dt'"):
        jfdi.Study.from_dict(d, source="s.toml")


def test_python_constructor_validates():
    ok = jfdi.Study(name="x", model="dc_motor", t_end=1, dt=0.01)
    assert ok.t_end == 1.0 and type(ok.t_end) is float
    with pytest.raises(jfdi.JfdiInputError) as info:
        jfdi.Study(name="x", model="dc_motor", t_end=1.0, dt=0.01, form="measurd")
    assert str(info.value) == (
        "<study>: [detector] form: must be one of measured, parallel (got 'measurd')"
    )
    for bad in (
        {"scenarios": 1.5},
        {"magnitude": (True,)},
        {"noise": (True,)},
        {"isolation_thresholds": (math.inf,) * 3},
        {"bias_correction": 1},
    ):
        with pytest.raises(jfdi.JfdiInputError):
            jfdi.Study(name="x", model="dc_motor", t_end=1.0, dt=0.01, **bad)
    with pytest.raises(jfdi.JfdiInputError, match="scenarios"):
        ok.replace(scenarios=0)


def test_python_constructor_normalises():
    s = jfdi.Study(
        name="x",
        model="dc_motor",
        t_end=1.0,
        dt=0.01,
        magnitude=[0.1, 0.2],
        noise=0.001,
        sources={"Va": 6},
        parameters=["b"],
    )
    assert s.magnitude == (0.1, 0.2) and s.noise == (0.001,)
    assert s.sources == (("Va", 6.0),) and s.parameters == ("b",)


# -- model files and the builder ----------------------------------------------------------------


def motor(**elements):
    data = {
        "name": "m",
        "bonds": [["V", "s"], ["s", "R1"], ["s", "L1"]],
        "elements": {
            "V": {"type": "Se", "value": 1.0},
            "s": {"type": "1"},
            "R1": {"type": "R", "value": 2.0},
            "L1": {"type": "I", "value": 0.5, "state": "p"},
        },
    }
    data["elements"].update(elements)
    return data


def renamed(old: str, new: str) -> dict:
    data = motor()
    data["elements"] = {(new if k == old else k): v for k, v in data["elements"].items()}
    data["bonds"] = [[new if e == old else e for e in b] for b in data["bonds"]]
    return data


def model_error(data) -> str:
    text = tomli_w.dumps(data)
    with pytest.raises(jfdi.ModelError) as info:
        jfdi.BondGraph.from_dict(tomllib.loads(text), source="m.toml").to_model()
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("m.toml: "), msg
    return msg


@pytest.mark.parametrize("bad", ["R 2", "Ω1", "", "R|a", "2R"])
def test_element_names_rule(bad):
    msg = model_error(renamed("R1", bad))
    assert f"element {bad!r}" in msg


def test_element_names_rule_in_the_builder():
    with pytest.raises(jfdi.ModelError, match="element 'R 2'"):
        jfdi.BondGraph("b").add("R 2", "R", 1.0)


def test_junction_names_are_free():
    model = jfdi.BondGraph.from_dict(renamed("s", "1a")).to_model()
    assert model.parameter_names  # compiles


@pytest.mark.parametrize("state", ["t", "R_d", "r_x", "x_H_p", "x_true_p", "u_V", "y_V"])
def test_reserved_state_names_in_models(state):
    msg = model_error(motor(L1={"type": "I", "value": 0.5, "state": state}))
    assert "element 'L1'" in msg and "reserved" in msg


def test_element_name_that_is_a_reserved_state():
    data = renamed("L1", "t")
    del data["elements"]["t"]["state"]
    msg = model_error(data)
    assert "element 't'" in msg and "give 'state'" in msg


@pytest.mark.parametrize(
    "element, spec, words",
    [
        ("R1", {"type": "R", "value": True}, ["value", "finite number"]),
        ("R1", {"type": "R", "value": 1e300}, ["value", "1e+150"]),
        ("R1", {"type": "R", "value": 1e-300}, ["value", "1e-150"]),
        ("L1", {"type": "I", "value": 0.5, "state": "p", "initial": 1e300}, ["initial"]),
        ("L1", {"type": "I", "value": 0.5, "state": "p", "initial": True}, ["initial"]),
        ("V", {"type": "Se", "value": 1e300}, ["value"]),
        ("V", {"type": "Se", "value": True}, ["value"]),
        ("V", {"type": "Se", "value": 1.0, "signal": "square"}, ["one of constant"]),
        ("V", {"type": "Se", "value": 1.0, "signal": "sine", "amplitude": 1.0}, ["frequency"]),
        ("V", {"type": "Se", "value": 1.0, "signal": "step", "at": -1.0}, ["at"]),
        ("R1", {"type": "R", "value": 1.0, "colour": "red"}, ["unknown key 'colour'"]),
        ("L1", {"type": "I", "value": 0.5, "state": 5}, ["state"]),
    ],
)
def test_bad_element_values(element, spec, words):
    msg = model_error(motor(**{element: spec}))
    assert f"element {element!r}" in msg
    for w in words:
        assert w in msg, msg


def test_bad_top_level():
    assert "unknown key 'nmae'" in model_error({**motor(), "nmae": "x"})
    assert "name:" in model_error({**motor(), "name": 5})
    assert "description:" in model_error({**motor(), "description": 5})


# -- the CLI ------------------------------------------------------------------------------------


def one_line(code: int, err: str) -> str:
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("jfdi: error: ")
    return lines[0]


def write_study(tmp_path, change: dict):
    d = {**BASE, **change}
    path = tmp_path / "x.toml"
    path.write_text(tomli_w.dumps(d), "utf-8")
    return path


@pytest.mark.parametrize(
    "change, where",
    [
        ({"detector": {"form": "measurd"}}, "[detector] form: must be one of measured, parallel"),
        ({"faults": {"magnitude": [True]}}, "[faults] magnitude:"),
        ({"noise": {"sigma": [True]}}, "[noise] sigma:"),
        ({"noise": {"sigma": 1e300}}, "[noise] sigma:"),
        ({"detector": {"isolation_thresholds": [math.inf] * 3}}, "isolation_thresholds:"),
        ({"scenarios": 1.0}, "scenarios:"),
    ],
)
def test_cli_run_bad_study(tmp_path, capsys, change, where):
    from jfdi._cli import main

    path = write_study(tmp_path, change)
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out)])
    captured = capsys.readouterr()
    line = one_line(code, captured.err)
    assert f"{path}: " in line and where in line
    assert captured.out == ""
    assert not out.exists()


@pytest.mark.parametrize(
    "flags, words",
    [
        (["run", "--scenarios", "1.5"], ["--scenarios", "integer"]),
        (["run", "--scenarios", "0"], ["--scenarios", "positive"]),
        (["run", "--scenarios", "1e12"], ["--scenarios"]),
        (["run", "--scenarios", str(10**12)], ["--scenarios", "at most"]),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--noise", "1e300"], ["--noise"]),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--seed", "1.5"], ["--seed"]),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--seed", "-1"], ["--seed"]),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--fault", "R|a=1@0.5"], []),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--threshold", "0"], []),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--window", "-1"], []),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--window", "0.001"], ["dt"]),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--fault", "k=0@0.5"], ["sign"]),
        (["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01", "--fault", "k=-1@0.5"], ["sign"]),
        (["simulate", "dc_motor", "--t-end", "inf", "--dt", "0.01"], ["--t-end", "finite"]),
    ],
)
def test_cli_bad_flags(tmp_path, capsys, flags, words):
    from jfdi._cli import main

    out = tmp_path / ("x.csv" if flags[0] == "simulate" else "dir")
    code = main([*flags, "--out", str(out)])
    captured = capsys.readouterr()
    line = one_line(code, captured.err)
    for w in words:
        assert w in line, line
    assert captured.out == ""
    assert list(tmp_path.iterdir()) == []


def test_cli_subprocess_one_line(tmp_path):
    """The real process: ``--scenarios 1.5`` and a bad study file, exit 2, one line, no DIR."""
    r = run_cli("run", "--scenarios", "1.5", "--out", tmp_path / "a")
    assert "--scenarios" in one_line(r.returncode, r.stderr)
    path = write_study(tmp_path, {"detector": {"form": "measurd"}})
    r = run_cli("run", path, "--out", tmp_path / "b")
    assert "[detector] form" in one_line(r.returncode, r.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.toml"]


# -- TOML writing and the round trip ------------------------------------------------------------


def test_to_toml_refuses_non_finite():
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="non-finite"):
            to_toml({"detector": {"threshold": bad}})
        with pytest.raises(ValueError, match="non-finite"):
            to_toml({"sigma": [0.0, bad]})


@pytest.mark.parametrize("name", jfdi.builtin_studies())
def test_builtin_studies_round_trip(tmp_path, name):
    study = jfdi.load_study(name)
    path = tmp_path / "s.toml"
    path.write_text(study.to_toml(), "utf-8")
    again = jfdi.Study.from_file(path)
    assert again.replace(source=study.source) == study


finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def study_dicts(draw):
    t_end = draw(st.sampled_from([1.0, 2.0, 10.0]))
    d = {
        "name": draw(st.text("abc_", min_size=1, max_size=5)),
        "description": draw(st.text(max_size=10)),
        "model": "dc_motor",
        "t_end": t_end,
        "dt": draw(st.sampled_from([0.001, 0.01, 0.1])),
        "scenarios": draw(st.integers(1, 10**6)),
        "seed": draw(st.integers(0, 2**62)),
        "healthy_fraction": draw(st.floats(0, 1)),
        "dtype": draw(st.sampled_from(["float64", "float32"])),
        "chunk": draw(st.integers(0, 4096)),
    }
    mags = st.lists(finite.filter(lambda m: m != 0), min_size=1, max_size=4)
    lo = draw(finite)
    table = {"low": lo, "high": lo + draw(positive), "symmetric": draw(st.booleans())}
    d["faults"] = {
        "parameters": draw(
            st.one_of(
                st.just("all"), st.lists(st.sampled_from(["b", "J", "Ra"]), min_size=1, unique=True)
            )
        ),
        "kinds": draw(st.lists(st.sampled_from(["abrupt", "drift"]), min_size=1, unique=True)),
        "magnitude": draw(st.one_of(mags, st.just(table))),
    }
    d["noise"] = {"sigma": draw(st.lists(st.floats(0, 1), min_size=1, max_size=3))}
    d["uncertainty"] = {
        "relative": draw(st.floats(0, 0.9)),
        "distribution": draw(st.sampled_from(["uniform", "normal"])),
    }
    d["detector"] = {
        "threshold": draw(st.one_of(st.just("auto"), positive)),
        "form": draw(st.sampled_from(["measured", "parallel"])),
        "bias_correction": draw(st.booleans()),
        "isolation_thresholds": draw(
            st.one_of(st.just("auto"), st.lists(positive, min_size=1, max_size=4))
        ),
        "calibration": draw(st.integers(1, 1000)),
        "grid": draw(st.integers(1, 100)),
        "window": draw(st.sampled_from([0.0, t_end / 10, t_end])),
    }
    if draw(st.booleans()):
        d["sources"] = {"Va": draw(finite)}
    return d


@settings(max_examples=60, deadline=None)
@given(study_dicts())
def test_valid_study_dicts_round_trip(d):
    study = jfdi.Study.from_dict(d, source="s.toml")
    text = study.to_toml()
    again = jfdi.Study.from_dict(tomllib.loads(text), source="s.toml")
    assert again == study
    assert again.to_toml() == text


@settings(max_examples=60, deadline=None)
@given(study_dicts(), st.sampled_from(["nan", "inf", "bool", "str", "huge"]), st.data())
def test_one_bad_field_is_one_line_error(d, kind, data):
    """A valid study with one numeric field mutated: refused with one line naming it."""
    numeric = [
        (s, k)
        for s, t in d.items()
        if isinstance(t, dict)
        for k, v in t.items()
        if isinstance(v, int | float) and not isinstance(v, bool)
    ]
    numeric += [
        ("", k) for k, v in d.items() if isinstance(v, int | float) and not isinstance(v, bool)
    ]
    section, key = data.draw(st.sampled_from(sorted(numeric)))
    bad = {"nan": math.nan, "inf": math.inf, "bool": True, "str": "1", "huge": 1e300}[kind]
    table = d[section] if section else d
    table[key] = bad
    with pytest.raises(jfdi.JfdiInputError) as info:
        jfdi.Study.from_dict(d, source="s.toml")
    msg = str(info.value)
    assert "\n" not in msg
    assert f"{key}" in msg and (not section or f"[{section}]" in msg), msg
