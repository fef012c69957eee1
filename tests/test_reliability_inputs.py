"""Issue 12, "Bad input that is accepted today", and the holes the fuzz test found: each case
through the command line, as a user meets it. Every one exits with status 2, prints one stderr
line naming the file, the section and the field, and leaves nothing on disk (no DIR, no CSV).
"""

from __future__ import annotations

import math

import pytest
import tomli_w

from jfdi._cli import main

BASE = {
    "name": "r",
    "model": "dc_motor",
    "t_end": 1.0,
    "dt": 0.01,
    "max_step": 0.01,
    "scenarios": 8,
}


def study(change: dict) -> dict:
    d = {k: dict(v) if isinstance(v, dict) else v for k, v in BASE.items()}
    for k, v in change.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k].update(v)
        else:
            d[k] = v
    return d


def refused(capsys, tmp_path, argv: list) -> str:
    """Run ``jfdi ARGV``; assert exit 2, one stderr line, nothing new on disk; the line."""
    before = sorted(p.name for p in tmp_path.iterdir())
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    lines = captured.err.strip().splitlines()
    assert code == 2, captured.err
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("jfdi: error: "), lines[0]
    assert captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    return lines[0]


def run_refused(capsys, tmp_path, change: dict, *flags) -> str:
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(study(change)), "utf-8")
    line = refused(capsys, tmp_path, ["run", path, "--out", tmp_path / "out", *flags])
    assert f"{path}: " in line, line
    return line


# (change, the section and field the line names, words the problem holds)
STUDY_CASES = {
    # Booleans as numbers or counts.
    "magnitude = [true]": ({"faults": {"magnitude": [True]}}, "[faults] magnitude:", []),
    "sigma = true": ({"noise": {"sigma": True}}, "[noise] sigma:", ["finite number"]),
    "drift_duration = [true, 2.0]": (
        {"faults": {"drift_duration": [True, 2.0]}},
        "[faults] drift_duration:",
        ["finite number"],
    ),
    "isolation_thresholds = [true, ...]": (
        {"detector": {"isolation_thresholds": [True, 1.0, 1.0]}},
        "[detector] isolation_thresholds:",
        [],
    ),
    "scenarios = true": ({"scenarios": True}, "scenarios:", ["integer"]),
    "calibration = true": ({"detector": {"calibration": True}}, "[detector] calibration:", []),
    "grid = true": ({"detector": {"grid": True}}, "[detector] grid:", ["integer"]),
    # Non-booleans as booleans.
    'symmetric = "false"': (
        {"faults": {"magnitude": {"low": 0.1, "high": 0.5, "symmetric": "false"}}},
        "[faults] magnitude:",
        ["symmetric", "true or false"],
    ),
    "symmetric = 0": (
        {"faults": {"magnitude": {"low": 0.1, "high": 0.5, "symmetric": 0}}},
        "[faults] magnitude:",
        ["true or false"],
    ),
    'bias_correction = "false"': (
        {"detector": {"bias_correction": "false"}},
        "[detector] bias_correction:",
        ["true or false"],
    ),
    # Non-finite and out-of-range values.
    "isolation_thresholds = [inf, ...]": (
        {"detector": {"isolation_thresholds": [math.inf, 1.0, 1.0]}},
        "[detector] isolation_thresholds:",
        ["finite"],
    ),
    "grid = 0": ({"detector": {"grid": 0}}, "[detector] grid:", ["positive"]),
    "grid = -3": ({"detector": {"grid": -3}}, "[detector] grid:", ["positive"]),
    "description = 5": ({"description": 5}, "description:", ["string"]),
    # Values that would hang: refused with the number.
    "max_step = 1e-12": ({"max_step": 1e-12}, "max_step:", ["1e+10 plant steps", "1e+08"]),
    "grid = 1000000": ({"detector": {"grid": 1_000_000}}, "[detector] grid:", ["at most 1 000"]),
    "window = 1e300": ({"detector": {"window": 1e300}}, "[detector] window:", ["1e+150"]),
    "calibration = 10**12": (
        {"detector": {"calibration": 10**12}},
        "[detector] calibration:",
        ["at most 1 000 000"],
    ),
    # window shorter than dt is not "never restart".
    "window < dt": ({"detector": {"window": 0.001}}, "[detector] window:", ["at least dt"]),
    # Duplicates would weight the draws.
    "parameters twice": (
        {"faults": {"parameters": ["b", "J", "b"]}},
        "[faults] parameters:",
        ["'b' twice"],
    ),
    "kinds twice": (
        {"faults": {"kinds": ["drift", "drift"]}},
        "[faults] kinds:",
        ["'drift' twice"],
    ),
    # A table without its high end (was a TypeError).
    "magnitude = {low = 0.1}": (
        {"faults": {"magnitude": {"low": 0.1}}},
        "[faults] magnitude:",
        ["needs 'high'"],
    ),
    # Found by the fuzz test.
    "chunk = 5 000 000": ({"chunk": 5_000_000}, "chunk:", ["at most 65 536"]),
    "t_end / dt overflows": ({"t_end": 1e150, "dt": 1e-300}, "dt:", ["steps per scenario"]),
    "examples: a modulus through zero": (
        {"examples": ["k=0@0.5"]},
        "examples:",
        ["sign", "not be zero"],
    ),
    "examples: a modulus changing sign": ({"examples": ["k=-0.1@0.5"]}, "examples:", ["sign"]),
    "examples: a tiny resistance": ({"examples": ["b=1e-300@0.5"]}, "examples:", ["1e-150"]),
    "examples: a bad name": ({"examples": ["R|a=1@0.5"]}, "examples:", ["[A-Za-z_]"]),
    "float32: a huge sigma": (
        {"dtype": "float32", "noise": {"sigma": 1e30}},
        "[noise] sigma:",
        ["float32", "1e+18"],
    ),
    "float32: a huge source": (
        {"dtype": "float32", "sources": {"Va": 1e40}},
        "[sources] Va:",
        ["float32"],
    ),
}


@pytest.mark.parametrize("case", list(STUDY_CASES))
def test_bad_study_value(case, capsys, tmp_path):
    change, where, words = STUDY_CASES[case]
    line = run_refused(capsys, tmp_path, change)
    assert where in line, line
    for w in words:
        assert w in line, line


def test_scenarios_flag_of_10_to_the_12(capsys, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(study({})), "utf-8")
    argv = ["run", path, "--out", tmp_path / "out", "--scenarios", 10**12]
    line = refused(capsys, tmp_path, argv)
    assert "--scenarios" in line and "at most 10 000 000" in line


def test_float32_model_out_of_range(capsys, tmp_path):
    """A float32 study of a model whose parameter float32 cannot hold."""
    model = {
        "name": "m",
        "bonds": [["V", "s"], ["s", "R1"], ["s", "L1"]],
        "elements": {
            "V": {"type": "Se", "value": 1.0},
            "s": {"type": "1"},
            "R1": {"type": "R", "value": 1e-30},
            "L1": {"type": "I", "value": 0.5, "state": "p"},
        },
    }
    (tmp_path / "m.toml").write_text(tomli_w.dumps(model), "utf-8")
    line = run_refused(capsys, tmp_path, {"model": "m.toml", "dtype": "float32"})
    assert "float32" in line and "'R1'" in line


SIMULATE = ["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01"]


@pytest.mark.parametrize(
    "fault, words",
    [
        ("k=0@0.5", ["k", "sign", "not be zero"]),  # the GY modulus through zero
        ("k=-0.1@0.5", ["k", "sign"]),  # a sign change
        ("b=-1@0.5", ["b"]),  # a resistance below zero
        ("b=1e300@0.5", ["--fault", "1e+150"]),
        ("R|a=1@0.5", ["--fault", "[A-Za-z_]"]),
        ("b=1@0.5:0.2", ["after"]),
    ],
)
def test_simulate_bad_fault(fault, words, capsys, tmp_path):
    line = refused(capsys, tmp_path, [*SIMULATE, "--fault", fault, "--out", tmp_path / "x.csv"])
    for w in words:
        assert w in line, line


def test_float32_calibrated_threshold_above_the_signal_bound(tmp_path, capsys):
    """Found by the fuzz test: σ = 10¹² in a float32 study calibrates a threshold of ~10²⁴ J
    (an energy, a square of the signals): the resolved study keeps it (the run finishes)."""
    import json

    path = tmp_path / "s.toml"
    change = {"t_end": 0.05, "dt": 0.005, "max_step": 0.005, "dtype": "float32"}
    change |= {"noise": {"sigma": [1e12]}, "detector": {"calibration": 2}}
    path.write_text(tomli_w.dumps(study(change)), "utf-8")
    code = main(["run", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 0, err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert 1e18 < summary["threshold"] < 3.4e38
