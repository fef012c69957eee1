"""One study kernel's compile and run, this checkout against another, processes side by side.

Each process (cases interleaved, no persistent cache) builds the chunk kernel of a study
(default: the test suite's base study, tests/helpers.py: the DC motor over 50 s at 10 ms
with noise) for one
chunk of ``--lanes`` scenarios, runs it once (tracing, lowering, XLA compile: JAX's own
duration events), then ``--reps`` more times (the fastest is the run time), and reports a
digest of the chunk's outputs (equal digests: bit-identical results) and the optimized
program's size (lines of XLA's HLO dump).

    python benchmarks/compile_kernel.py OTHER_CHECKOUT [--study FILE] [--lanes 2048]
        [--processes 3] [--reps 6]

Each checkout runs from its own source tree (``PYTHONPATH``; see fixed_cost.py).
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import hashlib, json, os, sys, time
from pathlib import Path
import jfdi
jfdi.use_cpu_flags(devices=1)  # keeps the dump flags; JFDI_CACHE_DIR=off: no cache
import jax, jax.monitoring as mon, numpy as np
jax.config.update("jax_enable_x64", True)
from jfdi._study import kernel
durs = {}
mon.register_event_duration_secs_listener(lambda n, d, **k: durs.__setitem__(n, durs.get(n, 0) + d))
study = jfdi.load_study(Path(sys.argv[1]))
lanes, reps = int(sys.argv[2]), int(sys.argv[3])
model = jfdi.load_model(study.model)
runner = kernel.make_runner(study, model, 1.0, lanes)
table = jfdi.generate_scenarios(study, model, lanes)
t = time.perf_counter(); out = runner.run(table, 0, lanes); first = time.perf_counter() - t
runs = []
for _ in range(reps):
    t = time.perf_counter(); out = runner.run(table, 0, lanes); runs.append(time.perf_counter() - t)
digest = hashlib.sha256(b"".join(np.asarray(a).tobytes() for a in jax.tree.leaves(out)))
print(json.dumps({
    "xla": durs.get("/jax/core/compile/backend_compile_duration", 0.0),
    "trace": durs.get("/jax/core/compile/jaxpr_trace_duration", 0.0),
    "first": first, "run": min(runs), "digest": digest.hexdigest()[:16],
}))
"""


def _base_study() -> str:
    """The test suite's base study (``BASE_STUDY`` of tests/helpers.py), read without
    importing the helpers (they import JAX and pytest)."""
    tree = ast.parse((ROOT / "tests" / "helpers.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            getattr(t, "id", None) == "BASE_STUDY" for t in node.targets
        ):
            return ast.literal_eval(node.value)
    raise SystemExit("tests/helpers.py defines no BASE_STUDY")


def _child(tree: Path, study: Path, lanes: int, reps: int, dump: Path | None) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "XLA_FLAGS": "", "JFDI_CACHE_DIR": "off"}
    if dump is not None:
        env["XLA_FLAGS"] = f"--xla_dump_to={dump} --xla_dump_hlo_as_text"
    p = subprocess.run(
        [sys.executable, "-c", CHILD, str(study), str(lanes), str(reps)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tree,
    )
    if p.returncode != 0:
        raise SystemExit(f"{tree}: exit {p.returncode}: {p.stderr.strip()[-600:]}")
    out = json.loads(p.stdout.strip().splitlines()[-1])
    if dump is not None:
        f = max(dump.glob("*sharded_chunk_kernel*after_optimizations.txt"), key=os.path.getsize)
        out["hlo_lines"] = f.read_text().count("\n")
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("other", type=Path, help="the other checkout (e.g. a git worktree)")
    ap.add_argument("--study", type=Path, help="study file (default: the base study)")
    ap.add_argument("--lanes", type=int, default=2048)
    ap.add_argument("--processes", type=int, default=3)
    ap.add_argument("--reps", type=int, default=6)
    a = ap.parse_args()
    trees = {"other": a.other.resolve(), "this": ROOT}
    got = {k: [] for k in trees}
    with tempfile.TemporaryDirectory() as tmp:
        study = a.study.resolve() if a.study else Path(tmp) / "base.toml"
        if not a.study:
            study.write_text(_base_study())
        for i in range(a.processes):
            for k, tree in trees.items():
                dump = Path(tmp) / f"dump-{k}" if i == 0 else None  # the size, once
                got[k].append(_child(tree, study, a.lanes, a.reps, dump))
                print(f"{k} process {i + 1}: {got[k][-1]}", file=sys.stderr)
    print(
        "| checkout | XLA compile (s), median | tracing (s) | run (s), median of fastest |"
        " optimized HLO lines | digest |"
    )
    print("|---|---:|---:|---:|---:|---|")
    for k, tree in trees.items():
        rs = got[k]
        med = {f: np.median([r[f] for r in rs]) for f in ("xla", "trace", "run")}
        xla = ", ".join(f"{r['xla']:.2f}" for r in rs)
        digests = sorted({r["digest"] for r in rs})
        print(
            f"| {k} ({tree.name}) | {med['xla']:.2f} ({xla}) | {med['trace']:.2f} | "
            f"{med['run']:.3f} | {rs[0]['hlo_lines']} | {', '.join(digests)} |"
        )


if __name__ == "__main__":
    main()
