"""A study's running and its second size's compiles, this checkout against another
(``OTHER_CHECKOUT``, e.g. a worktree of the commit before): whole ``jfdi run`` processes
interleaved, each checkout with its own warm persistent cache (a first run of each fills it,
and is not counted), so the phases compare the running, not the compiles.

Reports per checkout the medians of the wall time and of ``manifest.json``'s ``timings``
(``kernel``: the chunks' simulation; ``compile``), and the misses of a second scenario count
run on the warm cache (``--other-size``): what a sweep's next size costs to compile.

    python benchmarks/ab_sizes.py OTHER_CHECKOUT [--scenarios 8192] [--other-size 5000]
        [--repeats 3] [--study studies/bench_dc_motor.toml]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from fixed_cost import _run as fixed_cost_run

ROOT = Path(__file__).resolve().parents[1]


def _run(tree: Path, study: str, n: int, out: Path, cache: Path) -> dict:
    wall, m = fixed_cost_run(sys.executable, tree, n, out, cache=cache, study=study)
    return {"wall": wall, **{k: m["timings"][k] for k in ("kernel", "compile", "total")}} | {
        "misses": m["compilation_cache"]["misses"]
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path)
    ap.add_argument("--scenarios", type=int, default=8192)
    ap.add_argument("--other-size", dest="size2", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--study", default=str(ROOT / "studies" / "bench_dc_motor.toml"))
    a = ap.parse_args()
    trees = {"this": ROOT, "other": a.other.resolve()}
    tmp = Path(tempfile.mkdtemp(prefix="jfdi-ab-sizes-"))
    caches = {k: tmp / f"cache-{k}" for k in trees}
    for k, tree in trees.items():  # fill each cache (not counted)
        _run(tree, a.study, a.scenarios, tmp / f"warmup-{k}", caches[k])
    runs: dict = {k: [] for k in trees}
    for r in range(a.repeats):
        for k, tree in trees.items():
            runs[k].append(_run(tree, a.study, a.scenarios, tmp / f"{k}-{r}", caches[k]))
            print(k, r, {x: round(v, 2) for x, v in runs[k][-1].items()}, flush=True)
    second = {
        k: _run(t, a.study, a.size2, tmp / f"{k}-second", caches[k]) for k, t in trees.items()
    }
    print(f"\n| checkout | wall (s) | kernel (s) | compile (s) | misses at --scenarios {a.size2} |")
    print("|---|---:|---:|---:|---:|")
    for k in trees:
        med = {x: float(np.median([v[x] for v in runs[k]])) for x in ("wall", "kernel", "compile")}
        print(
            f"| {k} ({trees[k].name}) | {med['wall']:.2f} | {med['kernel']:.2f} | "
            f"{med['compile']:.2f} | {second[k]['misses']} ({second[k]['compile']:.1f} s) |"
        )


if __name__ == "__main__":
    main()
