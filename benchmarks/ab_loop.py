"""Same-process A/B of the study kernel: the simulation loop before the redesign into parts
(commit 86e5130, imported as ``jfdi_old``) against the current one, on one chunk of the
benchmark workload (``studies/bench_dc_motor.toml``, float32, 2048 lanes), noisy and
noise-free. Old and new run alternately; the minimum of ``--runs`` timed runs after compile
is reported.

    taskset -c 1 python benchmarks/ab_loop.py [--runs 7] [--lanes 2048]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OLD = "86e5130"
OLD_SRC = Path("/tmp/jfdi_old_src")


def extract_old(rev: str = OLD, dest: Path = OLD_SRC) -> None:
    """The package at ``rev`` as ``dest/jfdi_old`` (its imports are relative)."""
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "jfdi"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    (dest / "jfdi").rename(dest / "jfdi_old")


def alternate(sides: dict, lanes: int, runs: int) -> tuple[dict, dict]:
    """``sides``: {name: (runner, table)}: one compile run each, then ``runs`` timed runs
    of one chunk of ``lanes``, alternating. **Returns:** each side's first outputs and its
    run times (s)."""
    import jax

    def once(side):
        runner, table = sides[side]
        t = time.perf_counter()
        out = runner.launch(table, 0, lanes)
        jax.block_until_ready(out)
        return time.perf_counter() - t, out

    outs = {s: once(s)[1] for s in sides}  # compile
    times = {s: [] for s in sides}
    for _ in range(runs):
        for s in sides:
            times[s].append(once(s)[0])
    return outs, times


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--lanes", type=int, default=2048)
    args = ap.parse_args()
    extract_old()
    sys.path.insert(0, str(OLD_SRC))
    sys.path.insert(0, str(ROOT))
    import jfdi

    os.environ["XLA_FLAGS"] = jfdi.cpu_flags(devices=1)  # before JAX starts its backend
    import jax
    import jfdi_old
    import numpy as np
    from jfdi_old import _engine as old_engine
    from jfdi_old._study import generate_scenarios as old_generate, load_study as old_load_study

    from jfdi._study import kernel as new_kernel
    from jfdi._study.generate import generate_scenarios as new_generate
    from jfdi._study.spec import load_study as new_load_study

    print(f"jfdi {jfdi.__file__}\njfdi_old {jfdi_old.__file__}\n{jax.devices()}")
    path = ROOT / "studies" / "bench_dc_motor.toml"
    for noisy in (True, False):
        sides = {}
        for name, load_study, load_model, generate, engine in (
            ("old", old_load_study, jfdi_old.load_model, old_generate, old_engine),
            ("new", new_load_study, jfdi.load_model, new_generate, new_kernel),
        ):
            study = load_study(path)
            if not noisy:
                study = study.replace(noise=(0.0,))
            model = load_model(study.model)
            table = generate(study, model, args.lanes)
            # A fixed threshold near the calibrated one (the grid branch runs as in a study).
            runner = engine.make_runner(study, model, 1e-3 if noisy else 1e-5, args.lanes)
            sides[name] = (runner, table)

        outs, times = alternate(sides, args.lanes, args.runs)
        for field in ("score", "status"):
            a, b = (np.asarray(getattr(outs[s], field)) for s in ("old", "new"))
            same = a.tobytes() == b.tobytes()
            print(f"  {'noisy' if noisy else 'noise-free'}: {field} bit-identical old/new: {same}")
        old, new = min(times["old"]), min(times["new"])
        print(
            f"{'noisy' if noisy else 'noise-free'}: old {old * 1e3:.1f} ms, new {new * 1e3:.1f} ms"
            f" (new/old {new / old:.3f}); all old {[round(t * 1e3) for t in times['old']]},"
            f" new {[round(t * 1e3) for t in times['new']]}"
        )


if __name__ == "__main__":
    main()
