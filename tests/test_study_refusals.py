"""Refusals of a study run (jfdi._study.run, jfdi._study.spec through ``jfdi run``): another
study or a live lock on DIR, a folder that is no results folder, bad study files and bad
values refused before DIR is created, an existing file as DIR, bad source overrides.

References: the expected one-line error (exit 2, the file and the words named) and DIR
untouched (modification times compared, or not created at all).
"""

from __future__ import annotations

import os
import shutil

import pytest
from helpers import BASE_STUDY, SMALL_STUDY, jfdi_cli, one_line_error

import jfdi
from jfdi import _cli


def test_refuses_a_different_study_and_a_locked_dir(studies, base_run, env, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(base_run[0], out)
    before = {f: f.stat().st_mtime_ns for f in out.rglob("*")}
    other = tmp_path / "other.toml"
    other.write_text(BASE_STUDY.replace("seed = 11", "seed = 12"))
    err = one_line_error(jfdi_cli("run", other, "--out", out, env=env))
    assert "different study" in err and str(out) in err

    def refused(*argv) -> str:
        assert _cli.main([str(a) for a in argv]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        return line

    # The same study with another scenario count is another study too.
    base = studies / "base.toml"
    assert "different study" in refused("run", base, "--out", out, "--scenarios", 32)
    # A live run holds the lock (this test process stands in for it: an flock on DIR/.lock).
    import fcntl

    fd = os.open(out / ".lock", os.O_CREAT | os.O_RDWR)
    os.write(fd, str(os.getpid()).encode())
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        err = one_line_error(jfdi_cli("run", base, "--out", out, env=env))
        assert "another jfdi run" in err and str(os.getpid()) in err
        assert (out / ".lock").read_text() == str(os.getpid())
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
    (out / ".lock").unlink()
    assert {f: f.stat().st_mtime_ns for f in out.rglob("*")} == before
    # A folder that is not a results folder.
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    assert "not a jfdi results folder" in refused("run", base, "--out", junk)
    assert [f.name for f in junk.iterdir()] == ["notes.txt"]


# -- bad study files ---------------------------------------------------------------------------

BAD = {
    "unknown top-level key": (BASE_STUDY + 'colour = "red"\n', "unknown key 'colour'"),
    "unknown key in faults": (
        BASE_STUDY.replace("[faults]", "[faults]\nmagnitudes = [0.1]"),
        "unknown key 'magnitudes' in [faults]",
    ),
    "unknown key in detector": (
        BASE_STUDY.replace("[detector]", "[detector]\nthreshhold = 1.0"),
        "unknown key 'threshhold' in [detector]",
    ),
    "unknown parameter": (
        BASE_STUDY.replace("[faults]", '[faults]\nparameters = ["Ra", "Rx"]'),
        "unknown parameter 'Rx'",
    ),
    "non-positive parameter": (
        BASE_STUDY.replace("magnitude = [-0.3, -0.05, 0.05, 0.3]", "magnitude = [-1.2]"),
        "non-positive",
    ),
    "non-positive parameter (range)": (
        BASE_STUDY.replace(
            "magnitude = [-0.3, -0.05, 0.05, 0.3]",
            "magnitude = { low = 0.5, high = 1.0, symmetric = true }",
        ),
        "non-positive",
    ),
    "zero scenarios": (BASE_STUDY.replace("scenarios = 160", "scenarios = 0"), "scenarios"),
    "negative noise": (
        BASE_STUDY.replace("sigma = [0.0, 0.001]", "sigma = [0.0, -0.001]"),
        "[noise] sigma",
    ),
    "malformed TOML": (
        BASE_STUDY.replace('name = "test_base"', 'name = "test_base'),
        "malformed TOML",
    ),
    "missing file": (None, "no such study file"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_study_file(case, tmp_path, capsys):
    text, words = BAD[case]
    path = tmp_path / "study.toml"
    if text is not None:
        path.write_text(text)
    out = tmp_path / "out"
    assert _cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert line.startswith("jfdi: error: ") and str(path) in line and words in line, line
    assert not out.exists()


@pytest.mark.parametrize("case", ["unknown key in faults", "malformed TOML"])
def test_bad_study_file_subprocess(case, tmp_path, env):
    path = tmp_path / "study.toml"
    path.write_text(BAD[case][0])
    err = one_line_error(jfdi_cli("run", path, "--out", tmp_path / "out", env=env))
    assert str(path) in err and BAD[case][1] in err
    assert not (tmp_path / "out").exists()


# -- refused before DIR is created -------------------------------------------------------------


@pytest.mark.parametrize(
    "change",
    [
        {"seed": -1},
        {"chunk": -16},
        {"dt": 0.003},  # 1.0 is no whole number of 0.003
        {"faults": {"drift_duration": [0.0, 0.0]}},
        {"faults": {"count": 0}},  # count is a key now (simultaneous faults): 0 is refused
        {"detector": {"isolation_quantile": 1.5}},
        {"detector": {"bias_correction": "false"}},
        {"examples": ["zz=1@0.5"]},
        {"examples": ["b=1@5"]},
        {"uncertainty": {"relative": 0.3, "distribution": "normal"}},
        {"faults": {"magnitude": [-1.0]}},
    ],
)
def test_bad_study_is_refused_before_dir(tmp_path, change):
    with pytest.raises(jfdi.JfdiInputError):
        study = jfdi.Study.from_dict(dict(SMALL_STUDY, **change), source="s.toml")
        jfdi.run_study(study, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_out_is_an_existing_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(jfdi.JfdiInputError, match="not a folder"):
        jfdi.run_study(jfdi.Study.from_dict(SMALL_STUDY), f, progress=False)


@pytest.mark.parametrize("bad", [{"Vx": 1.0}, {"Va": "high"}, {"Va": float("inf")}])
def test_bad_source_override(tmp_path, bad):
    with pytest.raises(jfdi.JfdiInputError):
        study = jfdi.Study.from_dict(dict(SMALL_STUDY, sources=bad), source="s.toml")
        jfdi.run_study(study, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
