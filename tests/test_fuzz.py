"""Fuzz the command line with generated study and model files (issue 12's "Done when").

Each example writes a study file (and, for the model tests, a model file) to a fresh folder:
a valid one, or a valid one with ONE field mutated (a wrong type, booleans for numbers and
numbers for booleans included; a non-finite or extreme value; a duplicate in a list; a missing
key; an unknown key; a bad name). It then runs ``jfdi run STUDY --out DIR`` (or ``jfdi table
MODEL``) in this process and asserts one of two outcomes:

- exit 0 with finite results: ``summary.json`` is strict JSON (no NaN, no Infinity) with a
  finite threshold; ``study.toml`` holds finite thresholds and reads back; every scenario's
  status is ``ok`` (with a finite score) or one of the documented failure statuses; ``jfdi
  report DIR`` rebuilds the report from the folder;
- exit 2 with exactly one stderr line (``jfdi: error: ...``) and no DIR.

Anything else fails: a traceback (an exception out of ``main``), another exit status, a
second stderr line, a DIR left behind by a refused input. Every generated size is bounded
(t_end ≤ 0.05, dt ≥ 0.005, ≤ 8 scenarios, ≤ 4 calibration runs; the extreme values are far
beyond the validation layer's bounds, so they are refused before any work), so no example
can hang: each valid run is a second or two after its compile.

Example counts scale with the Hypothesis profile (``HYPOTHESIS_PROFILE=thorough`` runs 25 times
as many).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import tempfile
import time
import tomllib
from pathlib import Path

import tomli_w
from hypothesis import HealthCheck, given, note, settings, strategies as st

from jfdi._cli import main
from jfdi._resources import read_builtin
from jfdi._simulate.status import STATUS

# The default profile (40 examples) gives the counts below; others scale them.
_SCALE = settings.default.max_examples / 40


def _examples(n: int) -> settings:
    return settings(
        max_examples=max(1, round(n * _SCALE)),
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# Each example's wall time is bounded (a hang would show here, not as a stuck suite).
MAX_SECONDS_PER_EXAMPLE = 120

# -- generated inputs ---------------------------------------------------------------------------

BUILTIN_MODELS = ("dc_motor", "rlc", "two_mass", "three_tank")
STUDY_MODELS = ("dc_motor", "rlc")  # the study fuzz's; the model-file run covers the others


def _model_data(name: str) -> dict:
    return tomllib.loads(read_builtin("jfdi.models", name))


def parameters_of(model: dict) -> list[str]:
    """The faultable parameters of a model-file dict: elements other than sources, junctions."""
    return [n for n, e in model["elements"].items() if e["type"] in ("I", "C", "R", "TF", "GY")]


def sources_of(model: dict) -> list[str]:
    return [n for n, e in model["elements"].items() if e["type"] in ("Se", "Sf")]


def states_of(model: dict) -> list[str]:
    return [e.get("state", n) for n, e in model["elements"].items() if e["type"] in ("I", "C")]


names = st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,5}", fullmatch=True).filter(
    lambda s: not s.startswith(("r_", "u_", "y_", "x_H_", "x_true_")) and s not in ("t", "R_d")
)


@st.composite
def model_dicts(draw, vary: bool = True) -> dict:
    """A built-in model; with ``vary``, its values scaled (×0.5…2, signs kept) and perhaps a
    resistor and a state renamed (bonds and ``modulated_by`` follow). (A model's values and
    names are compiled in: a varied model costs a compile when it runs.)"""
    m = _model_data(draw(st.sampled_from(BUILTIN_MODELS)))
    if not vary:
        return m
    for e in m["elements"].values():
        if "value" in e and e["value"] != 0:
            e["value"] = e["value"] * draw(st.floats(0.5, 2.0))
    taken = set(m["elements"]) | set(states_of(m))
    resistors = [n for n, e in m["elements"].items() if e["type"] == "R"]
    if resistors and draw(st.booleans()):
        old = draw(st.sampled_from(resistors))
        new = draw(names.filter(lambda s: s not in taken))
        m["elements"] = {(new if k == old else k): v for k, v in m["elements"].items()}
        m["bonds"] = [[new if x == old else x for x in b] for b in m["bonds"]]
        taken.add(new)
    stores = [n for n, e in m["elements"].items() if e["type"] in ("I", "C") and "state" in e]
    if stores and draw(st.booleans()):
        e = m["elements"][draw(st.sampled_from(stores))]
        old, new = e["state"], draw(names.filter(lambda s: s not in taken))
        e["state"] = new
        for other in m["elements"].values():
            if other.get("modulated_by") == old:
                other["modulated_by"] = new
    return m


@st.composite
def study_dicts(draw, model: dict, model_ref: str) -> dict:
    """A valid study of ``model`` (referred to as ``model_ref``) with tiny sizes."""
    # Few distinct compiled loops (each costs seconds): one horizon, one dt, one grid.
    t_end, dt = 0.05, 0.005
    params = parameters_of(model)
    d: dict = {
        "name": draw(st.text(min_size=1, max_size=8)),
        "model": model_ref,
        "t_end": t_end,
        "dt": dt,
        # The lane count is compiled in: mostly one count.
        "scenarios": draw(st.sampled_from([8, 8, 8, 1, 3])),
    }
    opt = {
        "description": st.text(max_size=12),
        "max_step": st.just(dt),
        "seed": st.integers(0, 2**40),
        "healthy_fraction": st.floats(0, 1),
        "dtype": st.sampled_from(["float64", "float64", "float64", "float32"]),
        "chunk": st.sampled_from([0, 8]),
    }
    for k, s in opt.items():
        if draw(st.booleans()):
            d[k] = draw(s)
    faults: dict = {}
    if draw(st.booleans()):
        faults["parameters"] = draw(
            st.one_of(
                st.just("all"),
                st.lists(st.sampled_from(params), min_size=1, max_size=3, unique=True),
            )
        )
    if draw(st.booleans()):
        faults["kinds"] = draw(
            st.lists(st.sampled_from(["abrupt", "drift"]), min_size=1, unique=True)
        )
    if draw(st.booleans()):
        rel = st.floats(-0.9, 2.0).filter(lambda m: abs(m) > 1e-3)
        lo = draw(st.floats(0.01, 0.5))
        faults["magnitude"] = draw(
            st.one_of(
                st.lists(rel, min_size=1, max_size=4, unique=True),
                st.just({"low": lo, "high": lo + draw(st.floats(0.01, 0.4))}),
                st.just({"low": lo, "high": lo + draw(st.floats(0.01, 0.4)), "symmetric": True}),
            )
        )
    if draw(st.booleans()):
        a = draw(st.floats(0, t_end))
        faults["onset"] = [a, draw(st.floats(a, t_end))]
    if draw(st.booleans()):
        a = draw(st.floats(1e-3, t_end))
        faults["drift_duration"] = [a, a + draw(st.floats(0, t_end))]
    if faults:
        d["faults"] = faults
    if draw(st.booleans()):
        d["noise"] = {
            "sigma": draw(st.lists(st.floats(0, 0.01), min_size=1, max_size=3, unique=True))
        }
    if draw(st.booleans()):
        d["uncertainty"] = {
            "relative": draw(st.floats(0, 0.2)),
            "distribution": draw(st.sampled_from(["uniform", "normal"])),
        }
    det: dict = {"calibration": draw(st.integers(1, 4))}
    n_states = len(states_of(model))
    det_opt = {
        "threshold": st.one_of(st.just("auto"), st.floats(1e-6, 10.0)),
        "target_false_alarm": st.floats(0.001, 0.5),
        "window": st.sampled_from([0.0, t_end / 2, t_end]),
        "form": st.sampled_from(["measured", "parallel"]),
        "bias_correction": st.booleans(),
        "isolation_thresholds": st.one_of(
            st.just("auto"), st.lists(st.floats(1e-6, 1.0), min_size=n_states, max_size=n_states)
        ),
        "isolation_quantile": st.floats(0.5, 1.0),
        "isolation_margin": st.floats(1.0, 3.0),
    }
    for k, s in det_opt.items():
        if draw(st.booleans()):
            det[k] = draw(s)
    d["detector"] = det
    srcs = sources_of(model)
    if srcs and draw(st.booleans()):
        d["sources"] = {draw(st.sampled_from(srcs)): draw(st.floats(-10, 10))}
    if draw(st.integers(0, 3)) == 0:
        p = draw(st.sampled_from(params))
        value = model["elements"][p]["value"] * draw(st.floats(0.2, 3.0))
        t0 = draw(st.floats(0, t_end))
        d["examples"] = [f"{p}={value!r}@{t0!r}"]
    return d


# -- one mutated field --------------------------------------------------------------------------

WRONG_TYPES = ["x", True, False, 1, 2.5, [1.0], {"a": 1}, "", []]
NON_FINITE = [math.nan, math.inf, -math.inf]
# Far outside every bound (|v| ≤ 1e150, counts ≤ 10⁷) and the bounds themselves.
EXTREME = [1e300, -1e300, 1e-300, -1e-300, 1e12, -1e12, 10**12, -(10**12), 1e150, 2**62, 0, -1]
BAD_NAMES = ["R|a", "R 2", "Ω1", "", "1a", "a=b", "t", "R_d", "x_H_p", "u_V"]
UNKNOWN = "zzz_unknown"


def _paths(x, prefix=()):
    """Every (path, value) in a nested dict/list, containers included (the root excluded)."""
    out = []
    items = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, list) else ()
    for k, v in items:
        out.append((prefix + (k,), v))
        out.extend(_paths(v, prefix + (k,)))
    return out


def _parent(root, path):
    for k in path[:-1]:
        root = root[k]
    return root


def _rename_key(d: dict, old, new) -> dict:
    return {(new if k == old else k): v for k, v in d.items()}


@st.composite
def mutated(draw, d: dict) -> tuple[dict, str]:
    """``d`` with one field changed; returns the new dict and a description (for ``note``)."""
    d = copy.deepcopy(d)
    paths = _paths(d)
    kinds = ["type", "nonfinite", "extreme", "dup", "missing", "unknown", "name"]
    kind = draw(st.sampled_from(kinds))
    if kind == "dup":
        lists = [(p, v) for p, v in paths if isinstance(v, list) and v]
        if lists:
            p, v = draw(st.sampled_from(lists))
            v.append(copy.deepcopy(v[draw(st.integers(0, len(v) - 1))]))
            return d, f"duplicate in {p}"
        kind = "missing"
    if kind == "missing":
        keys = [(p, v) for p, v in paths if isinstance(p[-1], str)]
        p, _ = draw(st.sampled_from(keys))
        del _parent(d, p)[p[-1]]
        return d, f"missing {p}"
    if kind == "unknown":
        tables = [((), d)] + [(p, v) for p, v in paths if isinstance(v, dict)]
        p, t = draw(st.sampled_from(tables))
        t[UNKNOWN] = draw(st.sampled_from([1, "x", True]))
        return d, f"unknown key in {p}"
    if kind == "name":
        # A name where one is expected: a string value, or a table key (elements, sources).
        strs = [(p, v) for p, v in paths if isinstance(v, str)]
        keyed = [(p, v) for p, v in paths if isinstance(p[-1], str) and len(p) > 1]
        bad = draw(st.sampled_from(BAD_NAMES))
        if keyed and draw(st.booleans()):
            p, _ = draw(st.sampled_from(keyed))
            parent = _parent(d, p)
            if bad not in parent:
                new = _rename_key(parent, p[-1], bad)
                parent.clear()
                parent.update(new)
                return d, f"key {p} renamed {bad!r}"
        if strs:
            p, v = draw(st.sampled_from(strs))
            _parent(d, p)[p[-1]] = bad + v[v.find("=") :] if "=" in v else bad
            return d, f"{p} = bad name {bad!r}"
        kind = "type"
    leaves = [(p, v) for p, v in paths if not isinstance(v, dict | list)] or paths
    p, v = draw(st.sampled_from(leaves))
    if kind == "type":
        new = draw(st.sampled_from([w for w in WRONG_TYPES if type(w) is not type(v)]))
    elif kind == "nonfinite":
        new = draw(st.sampled_from(NON_FINITE))
    else:
        new = draw(st.sampled_from(EXTREME))
    _parent(d, p)[p[-1]] = new
    return d, f"{p} = {new!r} (was {v!r})"


# -- running the CLI and checking its outcome ---------------------------------------------------


def _strict_json(text: str):
    def refuse(c):
        raise ValueError(f"non-finite {c} in JSON")

    return json.loads(text, parse_constant=refuse)


def cli(*argv) -> tuple[int, str, str]:
    """``jfdi ARGV`` in this process: (exit status, stdout, stderr). An exception out of
    ``main`` (a traceback for a user) propagates and fails the test."""
    out, err = io.StringIO(), io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    elapsed = time.perf_counter() - t
    assert elapsed < MAX_SECONDS_PER_EXAMPLE, f"jfdi {argv} took {elapsed:.0f} s"
    return code, out.getvalue(), err.getvalue()


def assert_refused(code: int, err: str, out_dir: Path | None = None) -> str:
    lines = err.strip().splitlines()
    assert code == 2, f"exit {code}\n{err}"
    assert len(lines) == 1, f"not one stderr line:\n{err}"
    assert lines[0].startswith("jfdi: error: "), lines[0]
    if out_dir is not None:
        assert not out_dir.exists(), f"refused ({lines[0]}) but left {sorted(os.listdir(out_dir))}"
    return lines[0]


def _finite_positive(v, what: str) -> None:
    assert isinstance(v, float | int) and not isinstance(v, bool), f"{what} = {v!r}"
    assert math.isfinite(v) and v > 0, f"{what} = {v!r}"


def assert_finite_results(out_dir: Path) -> None:
    import pyarrow.parquet as pq

    summary = _strict_json((out_dir / "summary.json").read_text())
    _finite_positive(summary["threshold"], "summary threshold")
    resolved = tomllib.loads((out_dir / "study.toml").read_text())
    det = resolved["detector"]
    _finite_positive(det["threshold"], "study.toml threshold")
    for v in det["isolation_thresholds"]:
        _finite_positive(v, "study.toml isolation threshold")
    table = pq.read_table(out_dir / "scenarios.parquet").to_pydict()
    assert len(table["status"]) == summary["scenarios"]
    for status, score in zip(table["status"], table["score"], strict=True):
        assert status in STATUS, f"undocumented status {status!r}"
        if status == "ok":
            assert math.isfinite(score), f"status ok with score {score}"
    code, _, err = cli("report", out_dir)
    assert code == 0, f"jfdi report refuses its own DIR: {err}"


def check_run(study_path: Path, out_dir: Path) -> str:
    code, _, err = cli("run", study_path, "--out", out_dir)
    if code == 0:
        assert_finite_results(out_dir)
        return "ok"
    return assert_refused(code, err, out_dir)


def _write(path: Path, data: dict) -> Path:
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


# -- the fuzz tests -----------------------------------------------------------------------------


@st.composite
def study_cases(draw):
    name = draw(st.sampled_from(STUDY_MODELS))
    d = draw(study_dicts(_model_data(name), name))
    if draw(st.integers(0, 5)) == 0:
        return d, "valid"
    return draw(mutated(d))


@_examples(10)
@given(study_cases())
def test_fuzz_study_files(case):
    """Generated study files of the built-in models, valid or with one field mutated."""
    d, what = case
    note(f"mutation: {what}")
    note(tomli_w.dumps(d))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        note(check_run(_write(tmp / "s.toml", d), tmp / "out"))


@st.composite
def model_cases(draw):
    m = draw(model_dicts())
    if draw(st.integers(0, 3)) == 0:
        return m, "valid"
    return draw(mutated(m))


@_examples(30)
@given(model_cases())
def test_fuzz_model_files_table(case):
    """Generated model files through ``jfdi table``: a table, or one line and exit 2."""
    m, what = case
    note(f"mutation: {what}")
    note(tomli_w.dumps(m))
    with tempfile.TemporaryDirectory() as tmp:
        path = _write(Path(tmp) / "m.toml", m)
        code, out, err = cli("table", path)
        if code == 0:
            assert out.strip() and err == "", err
        else:
            assert_refused(code, err)


@st.composite
def model_study_cases(draw):
    """A study of a built-in model's file; the model or the study perhaps mutated."""
    m = draw(model_dicts(vary=False))
    d = draw(study_dicts(m, "m.toml"))
    which = draw(st.sampled_from(["valid", "model", "study"]))
    if which == "model":
        m, what = draw(mutated(m))
        return m, d, f"model: {what}"
    if which == "study":
        d, what = draw(mutated(d))
        return m, d, f"study: {what}"
    return m, d, "valid"


@_examples(4)
@given(model_study_cases())
def test_fuzz_model_files_run(case):
    """``jfdi run`` on a study of a generated (perhaps mutated) model file."""
    m, d, what = case
    note(f"mutation: {what}")
    note(tomli_w.dumps(m))
    note(tomli_w.dumps(d))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _write(tmp / "m.toml", m)
        check_run(_write(tmp / "s.toml", d), tmp / "out")
