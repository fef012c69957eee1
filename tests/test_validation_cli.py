"""Validation at the command line (jfdi._cli on jfdi._validate): bad study files through
``jfdi run``, bad flags of ``jfdi run`` and ``jfdi simulate``; exit 2, one line naming the
file, section and field, nothing written (in process, and once as a real process).

Reference: the expected error words per case, and the output folder left empty.
"""

from __future__ import annotations

import math

import pytest
import tomli_w
from helpers import SMALL_STUDY, run_cli


def one_line(code: int, err: str) -> str:
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("jfdi: error: ")
    return lines[0]


def write_study(tmp_path, change: dict):
    d = {**SMALL_STUDY, **change}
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
