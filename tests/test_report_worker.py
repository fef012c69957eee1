"""The figure helper (jfdi/_report/worker.py): the figures a summary alone draws, drawn in a
second process, are the bytes this process draws; whatever the helper does not write (it is
gone, it errs) is drawn here, with this process's own error; when a helper is used."""

from __future__ import annotations

import shutil
import sys

import numpy as np
import pytest
from helpers import quiet
from test_report_families import MODEL, TABLE, family_frame, family_study
from test_report_style import target_summary

import jfdi
from jfdi._report import figures, worker as worker_mod
from jfdi._report.figures import SUMMARY_FIGURES, study_figures, summary_figures
from jfdi._report.summary import summarize
from jfdi._report.worker import ENV, FigureWorker


@pytest.fixture
def helper(monkeypatch):
    monkeypatch.setenv(ENV, "on")
    started = []

    def start():
        w = FigureWorker.start()
        assert w is not None
        started.append(w)
        return w

    yield start
    for w in started:
        w.close()


def frame_and_summary():
    df = family_frame(("energy", "state"), ("energy", "state"), n=300, params=("Ra", "b", "k"))
    study = family_study(("energy", "state"))
    return df, summarize(df, study, MODEL, TABLE), study


def test_helper_draws_the_same_bytes(tmp_path, helper):
    df, s, study = frame_and_summary()
    here = study_figures(tmp_path / "here", df, s, study, MODEL)
    w = helper()
    local = study_figures(tmp_path / "there", df, s, study, MODEL, w)
    remote = w.finish()
    names = summary_figures(s, study)
    assert names == ["confusion", "families", "sensitivity"]
    assert sorted(p.name for p in remote) == sorted(f"{n}.png" for n in names)
    assert sorted(p.name for p in here) == sorted(p.name for p in local + remote)
    for p in here:
        assert (tmp_path / "there" / p.name).read_bytes() == p.read_bytes(), p.name


def test_targets_figure_by_the_helper(tmp_path, helper):
    s = target_summary()
    SUMMARY_FIGURES["targets"](figures._plt(), tmp_path / "here.png", s)
    w = helper()
    w.submit(s, {"targets": tmp_path / "there.png"})
    assert w.finish() == [tmp_path / "there.png"]
    assert (tmp_path / "there.png").read_bytes() == (tmp_path / "here.png").read_bytes()


def test_a_grid_with_nothing_to_draw_is_no_file(tmp_path, helper):
    df, s, study = frame_and_summary()
    s["sensitivity"]["noise"] = s["sensitivity"]["noise"][:1]
    s["sensitivity"]["magnitude_bins"] = s["sensitivity"]["magnitude_bins"][:1]
    w = helper()
    w.submit(s, {"sensitivity": tmp_path / "sensitivity.png"})
    assert w.finish() == [] and not (tmp_path / "sensitivity.png").exists()


def test_a_helper_that_is_gone_is_redrawn_here(tmp_path, helper):
    df, s, study = frame_and_summary()
    SUMMARY_FIGURES["families"](figures._plt(), tmp_path / "want.png", s)
    w = helper()
    w._proc.kill()
    w._proc.wait()
    w.submit(s, {"families": tmp_path / "families.png"})  # a broken pipe: no error here
    assert w.finish() == [tmp_path / "families.png"]
    assert (tmp_path / "families.png").read_bytes() == (tmp_path / "want.png").read_bytes()


def test_an_error_there_is_raised_here(tmp_path, helper):
    df, s, study = frame_and_summary()
    del s["confusion"]
    w = helper()
    w.submit(s, {"confusion": tmp_path / "confusion.png"})
    with pytest.raises(KeyError, match="confusion"):
        w.finish()
    assert w._proc.poll() is not None  # ended


def test_close_ends_a_helper_that_got_no_job(helper):
    w = helper()
    assert w.finish() == [] and w._proc.poll() is not None


@pytest.mark.parametrize(
    "value, imported, want",
    [("off", False, False), ("on", True, True), ("", True, False), ("", False, None)],
)
def test_when_a_helper_is_used(monkeypatch, value, imported, want):
    monkeypatch.setenv(ENV, value)
    for name in ("matplotlib", "ipykernel"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    if imported:
        monkeypatch.setitem(sys.modules, "matplotlib", np)  # any module object
    if want is None:  # by default: where there is a spare core
        want = len(worker_mod.os.sched_getaffinity(0)) > 1
    assert worker_mod._wanted() is want


def test_a_run_with_a_helper_writes_the_same_figures(base_run, studies, tmp_path, monkeypatch):
    out, _ = base_run
    again = tmp_path / "again"
    shutil.copytree(out, again)
    for p in (again / "figures").iterdir():
        p.unlink()
    monkeypatch.setenv(ENV, "on")
    jfdi.run_study(studies / "base.toml", again, log=quiet)  # finished: the report again
    want = sorted(p.name for p in (out / "figures").iterdir())
    assert sorted(p.name for p in (again / "figures").iterdir()) == want
    for name in want:
        assert (again / "figures" / name).read_bytes() == (out / "figures" / name).read_bytes()


def test_a_helper_that_never_reads_is_ended_and_its_figures_drawn_here(
    tmp_path, helper, monkeypatch
):
    import signal
    import threading

    df, s, study = frame_and_summary()
    SUMMARY_FIGURES["confusion"](figures._plt(), tmp_path / "want.png", s)
    big = s | {"padding": "x" * (1 << 20)}  # far beyond a pipe's buffer
    w = helper()
    w._proc.send_signal(signal.SIGSTOP)  # alive, reading nothing
    submitted = threading.Thread(
        target=w.submit, args=(big, {"confusion": tmp_path / "confusion.png"})
    )
    submitted.start()
    submitted.join(60)
    assert not submitted.is_alive()  # submit does not wait for the helper to read
    monkeypatch.setattr(worker_mod, "TIMEOUT_S", 0.5)
    assert w.finish() == [tmp_path / "confusion.png"]
    assert (tmp_path / "confusion.png").read_bytes() == (tmp_path / "want.png").read_bytes()
    assert w._proc.poll() is not None
