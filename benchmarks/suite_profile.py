"""Where the test suite's time goes: each test's wall time beside the JAX work it caused
(tracing, lowering, XLA compile, and which programs), in the test process and in every
process it starts (CLI runs, notebook kernels), from JAX's own monitoring events.

    python benchmarks/suite_profile.py [PYTEST ARGS...] [--out benchmarks/suite_profile.json]

Runs ``python -m pytest -q PYTEST ARGS`` (default: the whole suite) with a ``sitecustomize``
on ``PYTHONPATH`` that records, in every Python process that imports JAX (from then on:
the others stay without JAX, as tests check), each compile request (program name,
seconds, persistent-cache hit or miss, the line asking) and each trace/lowering duration,
tagged with the test running (``PYTEST_CURRENT_TEST``, which child processes inherit).
Prints the files by wall time with their JAX share, the programs by compile time and the
small programs by the line asking for them, and a census of the programs ``jfdi._exported``
was asked for (how many are distinct, and how many a time grid given as data or lanes of
any count would leave: what those structural changes could merge); writes the JSON. A trace
inside another jitted function's trace counts in both (JAX's events nest).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SMALL = 0.5  # s: a compile below it counts as a small program

HOOK = r"""
import importlib.abc, importlib.util, os, sys, time
_LOG = os.environ["JFDI_SUITE_PROFILE_LOG"]


def _test():
    return os.environ.get("PYTEST_CURRENT_TEST", "-").split(" ")[0]


def _write(*fields):
    with open(_LOG, "a") as f:  # one short line per write: appends do not interleave
        f.write("\t".join(map(str, fields)) + "\n")


def _install():
    try:
        import jax.monitoring as _m
        from jax._src import compiler as _c

        _hits = [0]

        def _event(event, **kw):
            if event.endswith("cache_hits"):
                _hits[0] += 1

        def _duration(event, secs, **kw):
            if event.endswith(("jaxpr_trace_duration", "jaxpr_to_mlir_module_duration")):
                _write("phase", _test(), event.rsplit("/", 1)[-1], f"{secs:.4f}")

        _lib = tuple({sys.prefix, sys.base_prefix, os.path.dirname(os.__file__)})

        def _caller():
            # The innermost line outside Python and its packages that asked for the program
            # (a jfdi line, a test's or a notebook cell's): an eager op's too.
            f = sys._getframe(2)
            while f is not None and (
                f.f_code.co_filename.startswith(_lib) or "site-packages" in f.f_code.co_filename
            ):
                f = f.f_back
            if f is None:
                return "-"
            path = f.f_code.co_filename
            for root in ("jfdi", "tests", "benchmarks"):
                if f"{os.sep}{root}{os.sep}" in path:
                    path = path[path.rindex(f"{os.sep}{root}{os.sep}") + 1 :]
                    break
            return f"{path}:{f.f_lineno}"

        _m.register_event_listener(_event)
        _m.register_event_duration_secs_listener(_duration)
        _compile = _c.compile_or_get_cached

        def _timed(backend, computation, *a, **k):
            h, t = _hits[0], time.perf_counter()
            try:
                return _compile(backend, computation, *a, **k)
            finally:
                try:
                    name = str(computation.operation.attributes["sym_name"]).strip('"')
                except Exception:
                    name = "?"
                secs = time.perf_counter() - t
                hit = "hit" if _hits[0] > h else "miss"
                _write("compile", _test(), name, f"{secs:.4f}", hit, _caller())

        _c.compile_or_get_cached = _timed
    except Exception:
        pass


def _census(module):
    # Each program jfdi._exported asks for (traced, read or in memory), once per process: its
    # key, and digests of its static text and argument shapes as they are, with the time grid
    # blanked (SimConfig's horizon and step, the static integers: windows, counts) and with the
    # lane axis (the last) dropped, so the summary can count what sharing either would merge.
    import hashlib
    import re

    key, seen = module._key, set()

    def digest(text):
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def census_key(name, dyn_def, stat_def, stat_leaves, leaves):
        k = key(name, dyn_def, stat_def, stat_leaves, leaves)
        if k is None or k in seen:
            return k
        seen.add(k)
        try:
            static = f"{module._environment()}\n{dyn_def!r}\n{stat_def!r}"
            grid = re.sub(r"SimConfig\[\(Missing, [^,]+, [^,]+,", "SimConfig[T, DT,", static)
            ints = re.sub(r"\b\d+\b", "N", repr(stat_leaves))
            shapes = [tuple(a.shape) for a in leaves]
            long = repr([tuple("N" if d >= 100 else d for d in sh) for sh in shapes])
            lanes = repr([sh[:-1] for sh in shapes])
            _write(
                "program", _test(), name, k, digest(static + repr(stat_leaves)),
                digest(grid + ints), digest(repr(shapes)), digest(long), digest(lanes),
            )
        except Exception:
            pass
        return k

    module._key = census_key


_AFTER = {"jax": lambda m: _install(), "jfdi._exported": _census}


class _After(importlib.abc.MetaPathFinder):
    # The listeners go in once JAX is imported, not before: a process that never imports
    # JAX (jfdi --help, the registry) stays without it, as the tests that check so expect.
    def find_spec(self, name, path, target=None):
        if name not in _AFTER or getattr(self, "_busy", False):
            return None
        self._busy = True
        try:
            spec = importlib.util.find_spec(name)
        finally:
            self._busy = False
        if spec is None or spec.loader is None:
            return spec
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            _AFTER[name](module)

        spec.loader.exec_module = exec_module
        return spec


sys.meta_path.insert(0, _After())
"""


def _walls(junit: Path) -> dict[str, float]:
    out = {}
    for tc in ET.parse(junit).iter("testcase"):
        path = tc.get("classname", "").replace(".", "/") + ".py"
        out[f"{path}::{tc.get('name')}"] = float(tc.get("time", 0.0))
    return out


def summarise(log: Path, junit: Path) -> dict:
    walls = _walls(junit)
    jax_s = collections.Counter()  # per test: trace + lowering + compile
    phases = collections.Counter()
    programs = collections.defaultdict(lambda: {"seconds": 0.0, "compiles": 0, "misses": 0})
    # Programs that compile in under SMALL s (eager ops, small jitted helpers), by the line
    # that asked for them: the compiles a program shared by shapes would remove.
    small = collections.defaultdict(lambda: {"seconds": 0.0, "compiles": 0, "misses": 0})
    census: dict[str, tuple] = {}  # key -> (function, static, grid-free static, shapes...)
    for line in log.read_text().splitlines():
        kind, test, name, secs, *rest = line.split("\t")
        if kind == "program":
            census[secs] = (name, *rest)
            continue
        s = float(secs)
        jax_s[test] += s
        if kind == "phase":
            phases[name] += s
        else:
            phases["compile (or load from the cache)"] += s
            p = programs[name]
            p["seconds"] += s
            p["compiles"] += 1
            p["misses"] += rest[0] == "miss"
            if s < SMALL:
                c = small[rest[1] if len(rest) > 1 else "-"]
                c["seconds"] += s
                c["compiles"] += 1
                c["misses"] += rest[0] == "miss"
    files = collections.defaultdict(lambda: {"wall": 0.0, "jax": 0.0, "tests": 0})
    for test, w in walls.items():
        f = files[test.split("::")[0]]
        f["wall"] += w
        f["jax"] += jax_s.get(test, 0.0)
        f["tests"] += 1
    slowest = sorted(walls.items(), key=lambda kv: -kv[1])[:10]
    return {
        "tests": len(walls),
        "test_seconds": sum(walls.values()),
        "phases": dict(phases),
        "files": dict(sorted(files.items(), key=lambda kv: -kv[1]["wall"])),
        "programs": dict(sorted(programs.items(), key=lambda kv: -kv[1]["seconds"])[:30]),
        "slowest": [{"test": t, "seconds": s} for t, s in slowest],
        "small_by_caller": dict(sorted(small.items(), key=lambda kv: -kv[1]["seconds"])[:30]),
        "exported": _exported_census(census),
    }


def _exported_census(census: dict) -> dict:
    """How many distinct programs ``jfdi._exported`` was asked for in the whole suite, by
    function, and how many would remain if programs shared a time grid given as data (the
    horizon, the step and the static integers blanked, record-length axes too) or any lane
    count (the last axis dropped), or both: what either structural change could merge."""
    rows = list(census.values())

    def distinct(*fields):
        return len({(r[0], *(r[i] for i in fields)) for r in rows})

    by = collections.Counter(r[0] for r in rows)
    return {
        "programs": len(rows),
        "by_function": dict(by.most_common()),
        "time_grid_as_data": distinct(2, 4),
        "any_lane_count": distinct(1, 5),
        "both": len({(r[0], r[2], r[5]) for r in rows}),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "suite_profile.json")
    ap.add_argument("--events", type=Path, help="keep the raw event log here (one line each)")
    ap.add_argument("--junit", type=Path, help="keep pytest's JUnit XML (every test's wall) here")
    args, pytest_args = ap.parse_known_args()
    with tempfile.TemporaryDirectory() as tmp:
        hook, log, junit = Path(tmp) / "hook", Path(tmp) / "events.log", Path(tmp) / "junit.xml"
        hook.mkdir()
        (hook / "sitecustomize.py").write_text(HOOK)
        log.touch()
        env = dict(os.environ, JFDI_SUITE_PROFILE_LOG=str(log))
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(hook), env.get("PYTHONPATH")]))
        cmd = [sys.executable, "-m", "pytest", "-q", f"--junitxml={junit}", *pytest_args]
        rc = subprocess.run(cmd, cwd=ROOT, env=env).returncode
        result = summarise(log, junit) | {"pytest_args": pytest_args, "returncode": rc}
        if args.events:
            shutil.copyfile(log, args.events)
        if args.junit and junit.exists():
            shutil.copyfile(junit, args.junit)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    total = result["test_seconds"]
    print(f"\n{result['tests']} tests, {total:.0f} test-seconds; JAX phases (s):")
    for k, v in result["phases"].items():
        print(f"  {k:>34} {v:8.1f} ({100 * v / max(total, 1e-9):.0f} %)")
    print("\nfiles by wall time (s): wall, of it JAX")
    for f, d in list(result["files"].items())[:15]:
        print(f"  {d['wall']:7.1f} {d['jax']:7.1f}  {f}")
    print("\nprograms by compile time (s): seconds, compiles, cache misses")
    for name, p in list(result["programs"].items())[:10]:
        print(f"  {p['seconds']:7.1f} {p['compiles']:5d} {p['misses']:5d}  {name}")
    print(f"\nsmall programs (compile < {SMALL} s) by the line asking: seconds, compiles, misses")
    for where, c in list(result["small_by_caller"].items())[:10]:
        print(f"  {c['seconds']:7.1f} {c['compiles']:5d} {c['misses']:5d}  {where}")
    ex = result["exported"]
    print(
        f"\njfdi._exported programs asked for: {ex['programs']} distinct "
        f"({', '.join(f'{k} {v}' for k, v in ex['by_function'].items())}); if the time grid "
        f"were data {ex['time_grid_as_data']}, with any lane count {ex['any_lane_count']}, "
        f"both {ex['both']}"
    )
    return rc


if __name__ == "__main__":
    sys.exit(main())
