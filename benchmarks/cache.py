"""The persistent compilation cache, cold against warm, whole processes side by side.

Three commands, each a cold invocation (a fresh cache folder, ``JFDI_CACHE_DIR``: every
program compiled and stored) and then a warm one into another output folder:

- ``detect, a new log``: ``jfdi detect`` of one log of the paper motor (``jfdi simulate
  dc_motor --t-end 6 --dt 0.001 --fault b=1.0@3.5 --noise 0.001``, docs/detect.md's example)
  cold, then of another log of the same rig warm: another length (6.5 s), noise seed, fault
  size and onset (``b=0.8@4.0``): what an engineer replaying a rig's logs waits for;
- ``detect, the same log``: the first log again, warm;
- ``run --scenarios N``: ``jfdi run paper_dc_motor --scenarios N`` twice;
- ``run, another scenario count``: ``--scenarios N`` cold, then ``--scenarios 2.5·N`` warm
  (a sweep's next size).

Whole-process wall time, and the phases the run wrote (``timings`` and ``compilation_cache``
of manifest.json and detection.json: where the warm time goes). ``--against CHECKOUT``: each
repeat runs that checkout's cold and warm pair (from its source tree) just before this one's,
so that a machine whose speed drifts (other tenants) meets both alike.

    python benchmarks/cache.py [--repeats 3] [--scenarios 200] [--out benchmarks/cache.json]
        [--only PREFIX] [--against CHECKOUT]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FAULT = ["--t-end", "6", "--dt", "0.001", "--fault", "b=1.0@3.5", "--noise", "0.001"]
# Another log of the same rig: another length, seed, fault size and onset.
OTHER = ["--t-end", "6.5", "--dt", "0.001", "--fault", "b=0.8@4.0", "--noise", "0.001"]
OTHER += ["--seed", "7"]


def _jfdi(tree: Path | None = None) -> list[str]:
    if tree is not None:  # another checkout, from its source tree (PYTHONPATH, below)
        return [sys.executable, "-c", "import sys; from jfdi._cli import main; sys.exit(main())"]
    script = Path(sys.executable).with_name("jfdi")
    return [str(script)] if script.exists() else [sys.executable, "-m", "jfdi._cli"]


def _timed(argv, cache: Path, result: Path, tree: Path | None = None) -> dict:
    """One whole process (of checkout ``tree``, default this one): its wall time, and the
    JSON it wrote (``result``)."""
    env = {**os.environ, "JFDI_CACHE_DIR": str(cache)}
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    t0 = time.perf_counter()
    p = subprocess.run([*_jfdi(tree), *argv], capture_output=True, text=True, env=env, cwd=tree)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(argv)}: exit {p.returncode}\n{p.stderr[-2000:]}")
    d = json.loads(result.read_text())
    return {"wall": wall, "timings": d["timings"], "cache": d["compilation_cache"]}


def _commands(tmp: Path, scenarios: int, logs: dict) -> dict:
    """``{name: (cold, warm)}``: each a function of the output folder giving the argv and
    the JSON the command writes."""

    def detect(log):
        def make(out):
            return ["detect", "dc_motor", str(log), "--out", str(out)], out / "detection.json"

        return make

    def run(n):
        def make(out):
            args = ["run", "paper_dc_motor", "--scenarios", str(n), "--out", str(out)]
            return args, out / "manifest.json"

        return make

    more = int(2.5 * scenarios)
    return {
        "detect, a new log": (detect(logs["first"]), detect(logs["other"])),
        "detect, the same log": (detect(logs["first"]), detect(logs["first"])),
        f"run --scenarios {scenarios}": (run(scenarios), run(scenarios)),
        f"run --scenarios {scenarios}, then {more}": (run(scenarios), run(more)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenarios", type=int, default=200)
    ap.add_argument("--out", default="benchmarks/cache.json")
    ap.add_argument("--table", action="store_true", help="only print the table of --out")
    ap.add_argument("--only", default="", help="only the commands whose name starts so")
    ap.add_argument(
        "--against",
        type=Path,
        help="another checkout (a git worktree): each repeat runs its cold and warm pair "
        "before this one's, so that both meet the same machine",
    )
    args = ap.parse_args()
    if args.table:
        _table(json.loads(Path(args.out).read_text())["results"])
        return
    tmp = Path(tempfile.mkdtemp(prefix="jfdi-cache-bench-"))
    logs = {"first": tmp / "log.csv", "other": tmp / "other.csv"}
    off = {**os.environ, "JFDI_CACHE_DIR": "off"}
    for log, spec in ((logs["first"], FAULT), (logs["other"], OTHER)):
        subprocess.run(
            [*_jfdi(), "simulate", "dc_motor", *spec, "--out", str(log)],
            env=off,
            check=True,
            capture_output=True,
        )
    results: dict = {}
    trees = ([(f"{args.against.name}: ", args.against.resolve())] if args.against else []) + [
        ("", None)
    ]
    for r in range(args.repeats):
        for i, (name, makes) in enumerate(_commands(tmp, args.scenarios, logs).items()):
            if not name.startswith(args.only):
                continue
            for prefix, tree in trees:
                cache = tmp / f"cache-{r}-{i}"
                for state, make in zip(("cold", "warm"), makes, strict=True):
                    argv, result = make(tmp / f"out-{r}-{i}-{state}")
                    rec = _timed(argv, cache, result, tree)
                    results.setdefault(prefix + name, {}).setdefault(state, []).append(rec)
                    line = f"{prefix + name:24s} {state}: {rec['wall']:6.1f} s"
                    print(f"{line}  cache {rec['cache']}", flush=True)
                    shutil.rmtree(result.parent, ignore_errors=True)
                shutil.rmtree(cache)
    meta = {"repeats": args.repeats, "against": str(args.against) if args.against else None}
    Path(args.out).write_text(json.dumps(meta | {"results": results}, indent=1))
    shutil.rmtree(tmp)
    _table(results)


def _median(xs) -> float:
    # (not the statistics module: benchmarks/statistics.py shadows it when run from here)
    xs = sorted(xs)
    return 0.5 * (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2])


def _table(results: dict) -> None:
    print("\n| command | cold (s) | warm (s) | warm / cold | each repeat's warm / cold |")
    print("|---|---|---|---|---|")
    for name, r in results.items():
        cold = _median(x["wall"] for x in r["cold"])
        warm = _median(x["wall"] for x in r["warm"])
        each = [w["wall"] / c["wall"] for c, w in zip(r["cold"], r["warm"], strict=True)]
        pairs = ", ".join(f"{x:.0%}" for x in each)
        print(f"| `jfdi {name}` | {cold:.1f} | {warm:.1f} | {warm / cold:.0%} | {pairs} |")
    print("\nmedian phases (s), from the runs' timings:")
    for name, r in results.items():
        for state in ("cold", "warm"):
            t = r[state]
            keys = [k for k in t[0]["timings"] if k != "compile_parts"]
            parts = {k: _median(x["timings"][k] or 0 for x in t) for k in keys}
            parts |= {
                f"compile.{k}": _median(x["timings"]["compile_parts"][k] for x in t)
                for k in t[0]["timings"]["compile_parts"]
            }
            print(f"  {name} {state}: " + ", ".join(f"{k} {v:.2f}" for k, v in parts.items()))


if __name__ == "__main__":
    main()
