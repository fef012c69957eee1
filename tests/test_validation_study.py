"""Validation of study files and ``Study(...)`` (jfdi._study.spec on jfdi._validate): every bad
value the redesign issue found, booleans for numbers, floats for counts, unknown keys, absurd
sizes, missing keys; the Python constructor validating and normalising like the file; and
the TOML round trip of valid studies.

References: the expected one-line error (``s.toml: [section] field: ...``) per case; for
valid studies, the study re-read from its own TOML (every built-in study, and hypothesis
over random valid study dicts, one numeric field then mutated to a bad value).
"""

from __future__ import annotations

import math
import tomllib

import pytest
from helpers import SMALL_STUDY
from hypothesis import given, settings, strategies as st

import jfdi


def study_error(change: dict) -> str:
    d = {**SMALL_STUDY}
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
        ({"faults": {"counts": 2}}, "unknown key 'counts' in [faults]"),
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
        ({"detector": {"threshold": float("inf")}}, "[detector] threshold:"),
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


def test_thresholds_are_energies_without_the_signal_bound():
    """A threshold is an energy (a square of the signals) that is only compared: a
    calibrated one may exceed the 1e150 bound of the signals, and a given one too."""
    import jfdi

    s = jfdi.load_study("paper_dc_motor")
    assert s.replace(threshold=1e300).threshold == 1e300
    assert s.replace(isolation_thresholds=(1e300, 1.0, 2.0)).isolation_thresholds[0] == 1e300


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
    d = dict(SMALL_STUDY)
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


# -- the round trip ----------------------------------------------------------------------------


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
    if kind == "huge":  # a threshold is an energy, without the signals' bound (see below)
        numeric = [sk for sk in numeric if sk != ("detector", "threshold")]
    section, key = data.draw(st.sampled_from(sorted(numeric)))
    bad = {"nan": math.nan, "inf": math.inf, "bool": True, "str": "1", "huge": 1e300}[kind]
    table = d[section] if section else d
    table[key] = bad
    with pytest.raises(jfdi.JfdiInputError) as info:
        jfdi.Study.from_dict(d, source="s.toml")
    msg = str(info.value)
    assert "\n" not in msg
    assert f"{key}" in msg and (not section or f"[{section}]" in msg), msg
