"""File problems at the command line (issue 12): a read-only DIR, ``--out`` inside a file, for
``run``, ``report`` and ``simulate``, are one-line errors (exit 2) that write nothing; a closed
stdout (``jfdi simulate … | head -1``) ends the command quietly, its files written.

Read-only folders are made with ``chmod`` (or, as root, whom permissions do not stop, with
``chattr +i``; skipped where neither works).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

import jfdi
from jfdi import _cli

cli_main = importlib.import_module("jfdi._cli.main")
ROOT = Path(__file__).resolve().parents[1]

STUDY = """\
name = "reliable_cli"
model = "dc_motor"
t_end = 0.02
dt = 0.001
scenarios = 16
seed = 3
chunk = 8

[faults]
magnitude = [-0.3, 0.3]
onset = [0.005, 0.015]

[detector]
calibration = 8
window = 0.005
"""
SIMULATE = ["simulate", "dc_motor", "--t-end", "0.02", "--dt", "0.001", "--fault", "b=0.6@0.01"]


def quiet(*args, **kw):
    pass


@contextlib.contextmanager
def read_only(path: Path):
    """``path`` (a folder) read-only for this process while inside."""
    if os.geteuid() != 0:
        mode = path.stat().st_mode
        path.chmod(0o555)
        try:
            yield
        finally:
            path.chmod(mode)
        return
    try:
        made = subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0
    except FileNotFoundError:
        made = False
    if not made:
        pytest.skip("running as root without chattr +i: no folder is read-only")
    try:
        yield
    finally:
        subprocess.run(["chattr", "-i", str(path)], check=True)


def snapshot(folder: Path) -> dict:
    return {
        p.relative_to(folder): (p.read_bytes() if p.is_file() else None) for p in folder.rglob("*")
    }


def cli(capsys, monkeypatch, *argv) -> tuple[int, list[str]]:
    monkeypatch.setattr(cli_main, "_use_all_cores", lambda: None)  # JAX runs here already
    capsys.readouterr()
    rc = _cli.main([str(a) for a in argv])
    return rc, capsys.readouterr().err.strip().splitlines()


def one_line_error(rc, err) -> str:
    assert rc == 2, (rc, err)
    assert len(err) == 1 and err[0].startswith("jfdi: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    (d / "study.toml").write_text(STUDY)
    out = d / "results"
    jfdi.run_study(d / "study.toml", out, log=quiet, progress=False)
    return d / "study.toml", out


def test_read_only_folders(results, tmp_path, capsys, monkeypatch):
    study, out = results
    empty = tmp_path / "empty"
    empty.mkdir()
    before = snapshot(out)
    with read_only(empty), read_only(out):
        cases = [
            (["run", study, "--out", empty], f"{empty}: {empty} is not writable"),
            (["run", study, "--out", empty / "sub"], f"{empty / 'sub'}: {empty} is not writable"),
            (["run", study, "--out", out], f"{out}: {out} is not writable"),
            (["report", out], f"{out}: {out} is not writable"),
            ([*SIMULATE, "--out", empty / "x.csv"], f"folder {empty}: {empty} is not writable"),
        ]
        for argv, want in cases:
            err = one_line_error(*cli(capsys, monkeypatch, *argv))
            assert want in err, (argv, err)
    assert list(empty.iterdir()) == []
    assert snapshot(out) == before


def test_out_inside_a_file(results, tmp_path, capsys, monkeypatch):
    study, _ = results
    f = tmp_path / "file"
    f.write_text("mine")
    cases = [
        (["run", study, "--out", f / "sub"], f"{f} is a file, not a folder"),
        (["run", study, "--out", f / "a" / "b"], f"{f} is a file, not a folder"),
        (["run", study, "--out", f], f"{f}: exists and is not a folder"),
        (["report", f / "sub"], f"{f / 'sub'}: no such results folder"),
        (["report", f], f"{f}: no such results folder"),
        ([*SIMULATE, "--out", f / "x.csv"], f"{f}: exists and is not a folder"),
        ([*SIMULATE, "--out", f / "a" / "x.csv"], f"{f} is a file, not a folder"),
    ]
    for argv, want in cases:
        err = one_line_error(*cli(capsys, monkeypatch, *argv))
        assert want in err, (argv, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
    assert f.read_text() == "mine"


def _closed_stdout(*argv, timeout=300):
    """``jfdi ARGV`` in a fresh interpreter whose stdout is a pipe nobody reads (what
    ``| head -1`` leaves once head has exited)."""
    r, w = os.pipe()
    os.close(r)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)}
    try:
        return subprocess.run(
            [sys.executable, "-m", "jfdi._cli", *map(str, argv)],
            stdout=w,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            timeout=timeout,
        )
    finally:
        os.close(w)


def test_closed_stdout_is_no_traceback(tmp_path):
    csv = tmp_path / "x.csv"
    p = _closed_stdout(*SIMULATE, "--out", csv)
    assert p.returncode == 141 and p.stderr == "", p.stderr
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("t,") and len(lines) == 22  # the header and 21 samples
    p = _closed_stdout("table", "dc_motor")
    assert p.returncode == 141 and p.stderr == "", p.stderr
