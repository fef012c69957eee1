"""Resuming a study (jfdi._study.run, jfdi._study.store): a ``jfdi run`` killed between chunks
or during calibration resumes to the uninterrupted results, and a finished folder simulates
nothing.

Reference: the uninterrupted in-process run of the same study (the session's ``base_run``),
compared exactly.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pandas as pd
import pytest
from helpers import CHUNK, JFDI, N_BASE, jfdi_cli

import jfdi
from jfdi._study import kernel


def test_resume_after_kill_gives_uninterrupted_results(studies, env, base_run, tmp_path):
    out = tmp_path / "crashed"
    n_chunks = N_BASE // CHUNK
    proc = subprocess.Popen(
        [*JFDI, "run", str(studies / "base.toml"), "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 240
        while len(list((out / "chunks").glob("chunk-*.parquet"))) < 2:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "no chunks after 240 s"
            time.sleep(0.003)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    done = sorted((out / "chunks").glob("chunk-*.parquet"))
    assert 2 <= len(done) < n_chunks, "killed too late: make the study's chunks slower"
    # Whatever finished is complete; anything half-written is a dot-file, never a chunk name.
    for f in done:
        assert len(pd.read_parquet(f)) == CHUNK
    for f in (out / "chunks").iterdir():
        assert f in done or f.name.startswith("."), f
    assert (out / ".lock").read_text().strip() == str(proc.pid)  # stale: its process is dead

    p = jfdi_cli("run", studies / "base.toml", "--out", out, env=env)
    assert p.returncode == 0, p.stderr
    assert f"resuming: {len(done)} of {n_chunks} chunks already done" in p.stdout
    assert len(list((out / "chunks").glob("chunk-*.parquet"))) == n_chunks
    ref_dir, ref_summary = base_run
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"),
        pd.read_parquet(ref_dir / "scenarios.parquet"),
        check_exact=True,
    )
    assert json.loads((out / "summary.json").read_text()) == ref_summary
    assert not (out / ".lock").exists()


def test_rerun_of_finished_dir_simulates_nothing(studies, base_run, monkeypatch):
    out, summary = base_run
    before = pd.read_parquet(out / "scenarios.parquet")

    def no_kernel(*a, **kw):
        raise AssertionError("a finished study was simulated again")

    monkeypatch.setattr(kernel, "_kernel", no_kernel)
    lines = []
    assert (
        jfdi.run_study(
            studies / "base.toml", out, log=lambda *a: lines.append(" ".join(map(str, a)))
        )
        == summary
    )
    assert f"resuming: {N_BASE // CHUNK} of {N_BASE // CHUNK} chunks already done" in lines
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"), before, check_exact=True
    )


def test_resume_after_kill_during_calibration(studies, env, tmp_path):
    out = tmp_path / "early"
    proc = subprocess.Popen(
        [*JFDI, "run", str(studies / "base.toml"), "--out", str(out), "--scenarios", "32"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / ".lock").exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        time.sleep(0.2)
    finally:
        proc.kill()
        proc.wait()
    if (out / "spec.json").exists():
        pytest.skip("killed after calibration; this test needs a kill during calibration")
    p = jfdi_cli("run", studies / "base.toml", "--out", out, "--scenarios", 32, env=env)
    assert p.returncode == 0, p.stderr
