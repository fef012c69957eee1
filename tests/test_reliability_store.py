"""The results store under damage (issue 12): checksummed chunk files verified on resume and by
the report, chunks ordered by number, corrupted spec.json / resolved.json / scenarios.parquet,
a changed model file, temporary files of killed runs, file modes under the umask, and runs
that fail after DIR exists leaving nothing that blocks the corrected retry.

Each case checks the CLI's exit status and its one stderr line (``jfdi._cli.main`` in this
process: a traceback would fail the test) and what is on disk afterwards. One small study
(DC motor, 40 scenarios in chunks of 8) is run once and copied for each case.
"""

from __future__ import annotations

import fcntl
import importlib
import json
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi import _cli
from jfdi._io import atomic_file, atomic_write_bytes
from jfdi._study import run as study_run
from jfdi._study.store import (
    ChunkError,
    chunk_files,
    chunk_name,
    frame_parquet,
    verify_chunk,
)

cli_main = importlib.import_module("jfdi._cli.main")

STUDY = """\
name = "reliable"
model = "{model}"
t_end = 0.02
dt = 0.001
scenarios = 40
seed = 3
chunk = 8

[faults]
magnitude = [-0.3, 0.3]
onset = [0.005, 0.015]

[noise]
sigma = [0.0, 0.001]

[detector]
calibration = 8
window = 0.005
"""
N, CHUNK = 40, 8


def quiet(*args, **kw):
    pass


class Log(list):
    def __call__(self, *args, **kw):
        self.append(" ".join(map(str, args)))


def study_file(path: Path, model: str = "dc_motor", **changes) -> Path:
    text = STUDY.format(model=model)
    for k, v in changes.items():
        text = text.replace(f"\n{k} = ", f"\n{k} = {v}\n#", 1)
    path.write_text(text)
    return path


def cli(capsys, monkeypatch, *argv) -> tuple[int, str, list[str]]:
    """``jfdi ARGV`` in this process: exit status, stdout, stderr lines."""
    monkeypatch.setattr(cli_main, "_use_all_cores", lambda: None)  # JAX runs here already
    capsys.readouterr()
    rc = _cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err.strip().splitlines()


def one_line_error(rc, err) -> str:
    assert rc == 2, (rc, err)
    assert len(err) == 1 and err[0].startswith("jfdi: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    d = tmp_path_factory.mktemp("store")
    study = study_file(d / "study.toml")
    out = d / "base"
    summary = jfdi.run_study(study, out, log=quiet, progress=False)
    return study, out, summary


def copy_run(base, tmp_path) -> Path:
    out = tmp_path / "copy"
    shutil.copytree(base[1], out)
    return out


def frame(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "scenarios.parquet")


def same_results(out: Path, base) -> None:
    pd.testing.assert_frame_equal(frame(out), frame(base[1]), check_exact=True)
    assert json.loads((out / "summary.json").read_text()) == base[2]


# -- chunk files ---------------------------------------------------------------------------------


def test_chunk_checksum_finds_truncation_and_changed_bytes(base):
    path = base[1] / "chunks" / chunk_name(1)
    data = path.read_bytes()
    assert verify_chunk(path, CHUNK, 2 * CHUNK) == (CHUNK, CHUNK)
    bad = path.with_name("bad.parquet")
    for n in (0, 3, 11, len(data) // 2, len(data) - 9, len(data) - 1):
        bad.write_bytes(data[:n])
        with pytest.raises(ChunkError):
            verify_chunk(bad)
    from jfdi._study.store import _footer_start

    pages = _footer_start(data)  # what the checksum covers: every byte before the footer
    for i in (4, pages // 3, pages // 2, pages - 1):  # inside the data pages
        b = bytearray(data)
        b[i] ^= 0xFF
        bad.write_bytes(bytes(b))
        with pytest.raises(ChunkError):
            verify_chunk(bad)
    with pytest.raises(ChunkError, match="expected 0..7"):
        verify_chunk(path, 0, CHUNK)
    df = pd.DataFrame({"scenario": np.arange(5, 9), "x": np.ones(4)})
    p = base[1] / "frame.parquet"
    try:
        p.write_bytes(frame_parquet(df, 5))
        assert verify_chunk(p, 5, 9) == (5, 4)
        pd.testing.assert_frame_equal(pd.read_parquet(p), df)
    finally:
        p.unlink()


def test_chunks_are_ordered_by_number(tmp_path):
    for c in (100000, 2, 99999, 1234567, 10):
        (tmp_path / chunk_name(c)).touch()
    (tmp_path / "chunk-x.parquet").touch()
    (tmp_path / "chunk-00003.parquet.tmp").touch()
    names = [p.name for p in chunk_files(tmp_path)]
    assert names == [
        "chunk-00002.parquet",
        "chunk-00010.parquet",
        "chunk-99999.parquet",
        "chunk-100000.parquet",
        "chunk-1234567.parquet",
    ]
    assert chunk_name(123456) == "chunk-123456.parquet"


def test_report_orders_chunks_across_the_five_digit_boundary(base, tmp_path, capsys, monkeypatch):
    out = copy_run(base, tmp_path)
    chunks = out / "chunks"
    for c in range(N // CHUNK):  # chunk-99998 … chunk-100002: as text, 100000 sorts first
        (chunks / chunk_name(c)).rename(chunks / chunk_name(99998 + c))
    (out / "scenarios.parquet").unlink()
    rc, _, err = cli(capsys, monkeypatch, "report", out)
    assert rc == 0, err
    same_results(out, base)


def test_bad_chunks_are_named_by_report_and_recomputed_on_resume(
    base, tmp_path, capsys, monkeypatch
):
    out = copy_run(base, tmp_path)
    chunks = out / "chunks"
    good = (chunks / chunk_name(1)).read_bytes()
    (chunks / chunk_name(1)).write_bytes(good[: len(good) // 2])  # truncated
    (chunks / chunk_name(2)).write_bytes(b"")  # empty
    b = bytearray((chunks / chunk_name(3)).read_bytes())
    b[200] ^= 0x01
    (chunks / chunk_name(3)).write_bytes(bytes(b))  # one bit changed
    shutil.copy(chunks / chunk_name(0), chunks / chunk_name(4))  # the wrong scenarios
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}

    err = one_line_error(*cli(capsys, monkeypatch, "report", out)[::2])
    assert str(chunks / chunk_name(1)) in err and "truncated" in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    for f in ("spec.json", "summary.json"):  # load_results names it too
        assert (out / f).exists()
    with pytest.raises(jfdi.JfdiInputError, match="chunk-00001"):
        jfdi.load_results(out)

    log = Log()
    assert jfdi.run_study(base[0], out, log=log, progress=False) == base[2]
    for c, why in ((1, "truncated"), (2, "empty"), (3, "checksum"), (4, "expected 32..39")):
        (line,) = [x for x in log if chunk_name(c) in x]
        assert why in line and line.endswith("recomputing it"), line
    assert "resuming: 1 of 5 chunks already done" in log
    for c in range(5):
        verify_chunk(chunks / chunk_name(c), c * CHUNK, min((c + 1) * CHUNK, N))
    same_results(out, base)


def test_report_refuses_overlapping_chunks(base, tmp_path, capsys, monkeypatch):
    out = copy_run(base, tmp_path)
    shutil.copy(out / "chunks" / chunk_name(0), out / "chunks" / chunk_name(7))
    err = one_line_error(*cli(capsys, monkeypatch, "report", out)[::2])
    assert chunk_name(7) in err and "overlap" in err


# -- the model and the folder's JSON and parquet files -------------------------------------------


def test_report_after_the_model_file_changed(tmp_path, capsys, monkeypatch):
    model = tmp_path / "motor.toml"
    shutil.copy(Path(jfdi.__file__).parent / "models" / "dc_motor.toml", model)
    study = study_file(tmp_path / "study.toml", model=str(model), scenarios=8)
    out = tmp_path / "out"
    jfdi.run_study(study, out, log=quiet, progress=False)
    rc, _, err = cli(capsys, monkeypatch, "report", out)
    assert rc == 0, err
    summary = (out / "summary.json").read_bytes()
    text = model.read_text()
    # The damper renamed: its old name is gone from the model (today's KeyError).
    model.write_text(text.replace('"b"', '"bb"').replace("elements.b]", "elements.bb]"))
    err = one_line_error(*cli(capsys, monkeypatch, "report", out)[::2])
    assert str(out) in err and "changed" in err and "model_sha256" in err
    assert (out / "summary.json").read_bytes() == summary
    model.write_text(text.replace("value = 0.5", "value = 0.55", 1))  # same names, new values
    assert "changed" in one_line_error(*cli(capsys, monkeypatch, "report", out)[::2])
    model.write_text(text)
    assert cli(capsys, monkeypatch, "report", out)[0] == 0


@pytest.mark.parametrize(
    "name,content,command",
    [
        ("spec.json", "{not json", "report"),
        ("spec.json", "{not json", "run"),
        ("spec.json", "[1, 2]", "report"),
        ("spec.json", '{"scenarios": "40"}', "report"),
        ("resolved.json", "", "run"),
        ("resolved.json", '{"threshold": "x", "isolation_thresholds": [1], "chunk": 8}', "run"),
        ("resolved.json", '{"threshold": 1.0, "isolation_thresholds": [1, 1, 1]}', "run"),
    ],
)
def test_corrupted_json_is_a_one_line_error(
    name, content, command, base, tmp_path, capsys, monkeypatch
):
    out = copy_run(base, tmp_path)
    (out / name).write_text(content)
    chunks = {p.name: p.read_bytes() for p in (out / "chunks").iterdir()}
    argv = ["report", out] if command == "report" else ["run", base[0], "--out", out]
    err = one_line_error(*cli(capsys, monkeypatch, *argv)[::2])
    assert str(out / name) in err and "corrupted" in err
    assert (out / name).read_text() == content
    assert {p.name: p.read_bytes() for p in (out / "chunks").iterdir()} == chunks
    assert not (out / ".lock").exists()


@pytest.mark.parametrize("damage", ["truncated", "empty", "not parquet", "wrong types"])
def test_corrupted_scenarios_parquet_is_a_one_line_error(
    damage, base, tmp_path, capsys, monkeypatch
):
    out = copy_run(base, tmp_path)
    shutil.rmtree(out / "chunks")  # the report then reads scenarios.parquet
    path = out / "scenarios.parquet"
    data = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "not parquet":
        path.write_text("scenario,fault\n0,none\n")
    else:
        df = pd.read_parquet(path)
        df["score"] = df["score"].astype(str)
        df.to_parquet(path)
    damaged = path.read_bytes()
    err = one_line_error(*cli(capsys, monkeypatch, "report", out)[::2])
    assert str(path) in err and "corrupted" in err
    assert path.read_bytes() == damaged
    with pytest.raises(jfdi.JfdiInputError, match="scenarios.parquet"):
        jfdi.load_results(out)


# -- failures after DIR exists; killed runs ------------------------------------------------------


@pytest.mark.parametrize("dir_existed", [False, True])
def test_failed_calibration_leaves_nothing_that_blocks_the_retry(
    dir_existed, base, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    if dir_existed:
        out.mkdir()
    # The study calibration's rule (jfdi._study.calibrate reads it from this module).
    rules = importlib.import_module("jfdi._detect.calibration")
    real = rules.calibrate_thresholds

    def non_finite(*args, **kw):
        return SimpleNamespace(detection=float("nan"), isolation=real(*args, **kw).isolation)

    monkeypatch.setattr(rules, "calibrate_thresholds", non_finite)
    with pytest.raises(jfdi.JfdiInputError, match="not positive finite numbers"):
        jfdi.run_study(base[0], out, log=quiet, progress=False)
    assert out.exists() == dir_existed
    if dir_existed:
        assert list(out.iterdir()) == []
    monkeypatch.setattr(rules, "calibrate_thresholds", real)
    assert jfdi.run_study(base[0], out, log=quiet, progress=False) == base[2]
    same_results(out, base)


def test_a_study_error_after_calibration_leaves_nothing_that_blocks_the_corrected_study(
    base, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    wrong = study_file(tmp_path / "wrong.toml", seed=4)

    def broken(*args, **kw):
        assert (out / "spec.json").exists()  # written once calibration succeeded
        raise jfdi.JfdiInputError("wrong.toml: a study error found late")

    monkeypatch.setattr(study_run, "make_executor", broken)
    with pytest.raises(jfdi.JfdiInputError, match="found late"):
        jfdi.run_study(wrong, out, log=quiet, progress=False)
    assert not out.exists()
    out.mkdir()
    with pytest.raises(jfdi.JfdiInputError, match="found late"):
        jfdi.run_study(wrong, out, log=quiet, progress=False)
    assert list(out.iterdir()) == []
    monkeypatch.undo()
    assert jfdi.run_study(base[0], out, log=quiet, progress=False) == base[2]


def test_setup_of_a_killed_run_without_results_is_replaced(base, tmp_path):
    """kill -9 after calibration and before the first chunk: spec.json and resolved.json of
    another study, no results. Nothing is lost by replacing them; results are never."""
    out = copy_run(base, tmp_path)
    shutil.rmtree(out / "chunks")
    (out / "scenarios.parquet").unlink()
    spec = json.loads((out / "spec.json").read_text())
    (out / "spec.json").write_text(json.dumps({**spec, "seed": 99}))
    log = Log()
    assert jfdi.run_study(base[0], out, log=log, progress=False) == base[2]
    assert any("replacing the setup of a different study" in x for x in log)
    assert json.loads((out / "spec.json").read_text()) == spec
    other = study_file(tmp_path / "other.toml", seed=4)
    with pytest.raises(jfdi.JfdiInputError, match="holds results of a different study"):
        jfdi.run_study(other, out, log=quiet, progress=False)


def test_stale_temporary_files_are_removed_under_the_lock(base, tmp_path, capsys, monkeypatch):
    out = copy_run(base, tmp_path)
    stale = [
        out / "chunks" / ".chunk-00002.parquet.k1ll3d.tmp",
        out / ".scenarios.parquet.abc123.tmp",
        out / "figures" / ".roc.png.xyz.tmp",
    ]
    for p in stale:
        p.write_bytes(b"half")
    # A live run holds the lock (this process stands in for it): nothing is touched.
    fd = os.open(out / ".lock", os.O_CREAT | os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        for argv in (["run", base[0], "--out", out], ["report", out]):
            assert "another jfdi run" in one_line_error(*cli(capsys, monkeypatch, *argv)[::2])
        assert all(p.exists() for p in stale)
    finally:
        os.close(fd)
    (out / ".lock").unlink()
    log = Log()
    assert jfdi.run_study(base[0], out, log=log, progress=False) == base[2]
    assert "removed 3 temporary file(s) left by a killed run" in log
    assert not any(p.exists() for p in stale)
    stale[1].write_bytes(b"half")  # a killed `jfdi report`
    assert cli(capsys, monkeypatch, "report", out)[0] == 0
    assert not stale[1].exists()
    assert not list(out.rglob("*.tmp"))


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_written_files_follow_the_umask(mask, base, tmp_path):
    old = os.umask(mask)
    try:
        out = tmp_path / "out"
        jfdi.run_study(base[0], out, log=quiet, progress=False)
        csv = tmp_path / "one.csv"
        jfdi.run_single(jfdi.load_model("dc_motor"), t_end=0.02, dt=0.001).to_csv(csv)
    finally:
        os.umask(old)
    files = [p for p in out.rglob("*") if p.is_file()] + [csv]
    assert len(files) > 10
    for p in files:
        assert p.stat().st_mode & 0o777 == 0o666 & ~mask, p
    for p in [out, *(p for p in out.rglob("*") if p.is_dir())]:
        assert p.stat().st_mode & 0o777 == 0o777 & ~mask, p


# -- the Python API and the atomic writers -------------------------------------------------------


@pytest.mark.parametrize("scenarios", [1.5, True, 0, -3, "8"])
def test_run_study_refuses_a_bad_scenario_count(scenarios, base, tmp_path):
    with pytest.raises(jfdi.JfdiInputError, match="scenarios"):
        jfdi.run_study(base[0], tmp_path / "out", scenarios=scenarios, log=quiet)
    assert not (tmp_path / "out").exists()


def test_atomic_writers_are_one(tmp_path, monkeypatch):
    """``atomic_write_bytes`` is ``atomic_file``: a failure leaves neither the file nor a
    temporary one; a write error is a one-line error naming the file."""
    path = tmp_path / "f.bin"
    atomic_write_bytes(path, b"abc")
    assert path.read_bytes() == b"abc"
    entered = []
    real = atomic_file.__enter__
    monkeypatch.setattr(atomic_file, "__enter__", lambda self: entered.append(1) or real(self))
    atomic_write_bytes(path, b"xyz")
    assert entered and path.read_bytes() == b"xyz"
    with pytest.raises(RuntimeError), atomic_file(tmp_path / "g.bin") as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bin"]
    with pytest.raises(jfdi.JfdiInputError, match=r"no-dir.*cannot write"):
        atomic_write_bytes(path / "no-dir" / "x", b"")
