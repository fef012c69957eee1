"""The fixed cost of a study run, this checkout against another one, whole processes side by
side: ``jfdi run studies/bench_dc_motor.toml`` at two sizes, cases interleaved, no persistent
compilation cache (``JFDI_CACHE_DIR=off``; a checkout older than the cache has none).

From the medians at the two sizes n₁ < n₂: the marginal cost per scenario
m = (T(n₂) − T(n₁)) / (n₂ − n₁) and the fixed cost F = T(n₁) − n₁·m (start-up, compiles,
calibration, report: what a run costs before and after its scenarios). Also the phases each
checkout's ``manifest.json`` ``timings`` report at n₁ (``compile_parts``: tracing, lowering,
XLA), where it reports them.

    python benchmarks/fixed_cost.py OTHER_CHECKOUT [--sizes 2048 8192] [--repeats 3]

Each checkout runs from its own source tree (``PYTHONPATH``), by an interpreter that has the
dependencies but not this project's editable install (``--python``: default this one; an
editable install would shadow ``PYTHONPATH``: make a venv whose site-packages is a ``.pth``
to this one's, see benchmarks/README.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CODE = "import sys; from jfdi._cli import main; sys.exit(main())"


def _run(python: str, tree: Path, n: int, out: Path, cache="off", study=None) -> tuple[float, dict]:
    """``jfdi run STUDY --scenarios n`` of checkout ``tree`` as a whole process (compilation
    cache ``cache``; default the benchmark workload, no cache): its wall time and manifest."""
    env = {**os.environ, "PYTHONPATH": str(tree), "JFDI_CACHE_DIR": str(cache)}
    study = study or str(ROOT / "studies" / "bench_dc_motor.toml")
    argv = [python, "-c", CODE, "run", study, "--scenarios", str(n), "--out", str(out)]
    t0 = time.perf_counter()
    p = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tree)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{tree}: exit {p.returncode}: {p.stderr.strip()[-400:]}")
    manifest = json.loads((out / "manifest.json").read_text())
    return wall, manifest


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("other", type=Path, help="the other checkout (e.g. a git worktree)")
    ap.add_argument("--sizes", type=int, nargs=2, default=(2048, 8192))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--python", default=sys.executable)
    a = ap.parse_args()
    trees = {"other": a.other.resolve(), "this": ROOT}
    walls = {(k, n): [] for k in trees for n in a.sizes}
    phases = {k: [] for k in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeats):
            for n in a.sizes:
                for k, tree in trees.items():
                    out = Path(tmp) / f"{k}-{n}-{r}"
                    wall, manifest = _run(a.python, tree, n, out)
                    walls[k, n].append(wall)
                    if n == a.sizes[0]:
                        t = manifest.get("timings", {})
                        parts = {f"compile.{p}": v for p, v in t.get("compile_parts", {}).items()}
                        phases[k].append(t | parts)
                    print(f"{k} n={n} run {r + 1}: {wall:.2f} s", file=sys.stderr)
    n1, n2 = a.sizes
    print(f"| checkout | T({n1}) s | T({n2}) s | marginal (ms/scenario) | fixed (s) |")
    print("|---|---:|---:|---:|---:|")
    for k, tree in trees.items():
        t1 = np.median(walls[k, n1])
        t2 = np.median(walls[k, n2])
        m = (t2 - t1) / (n2 - n1)
        runs = ", ".join(f"{v:.1f}" for v in walls[k, n1])
        cells = [f"{k} ({tree.name})", f"{t1:.2f} ({runs})", f"{t2:.2f}", f"{m * 1e3:.3f}"]
        print("| " + " | ".join([*cells, f"{t1 - n1 * m:.2f}"]) + " |")
    for k, runs in phases.items():
        keys = [key for key in runs[0] if isinstance(runs[0][key], int | float)] if runs else []
        if not keys:
            continue
        med = {key: np.median([p[key] for p in runs if key in p]) for key in keys}
        print(f"\n{k} checkout's phases at n = {n1} (medians, s):")
        print(", ".join(f"{key} {v:.2f}" for key, v in med.items()))


if __name__ == "__main__":
    main()
