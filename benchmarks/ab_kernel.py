"""Same-process A/B of the study kernel against the code of an earlier commit (``--old``,
imported as ``jfdi_old``): the refactors of issue 22 must keep the kernel within 5 %.

Workloads, one chunk of ``--lanes`` scenarios each, noisy and noise-free:

- ``bench``: ``studies/bench_dc_motor.toml`` (DC motor, 10 s at 1 ms, float32), every family
  that runs on it (energy and state, max);
- ``sensed``: its sensed twin (``dc_motor_sensed``) with every family and statistic kind:
  energy max, state CUSUM, ARR moving mean (50 ms).

Old and new run alternately after one compile each; the minimum of ``--runs`` timed runs is
reported, and whether their scores and statuses are bit-identical.

    python benchmarks/ab_kernel.py [--old a8de3e3] [--runs 5] [--lanes 2048]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OLD_SRC = Path("/tmp/jfdi_ab_kernel_src")
sys.path.insert(0, str(ROOT / "benchmarks"))

from ab_loop import alternate, extract_old  # noqa: E402


def _study(pkg, workload: str, noisy: bool):
    from_run = __import__(f"{pkg.__name__}._study.run", fromlist=["prepare"])
    fams = __import__(f"{pkg.__name__}._detect.families", fromlist=["FamilySettings"])
    study, model = from_run.prepare(str(ROOT / "studies" / "bench_dc_motor.toml"))
    if workload == "sensed":
        study = study.replace(
            model="dc_motor_sensed",
            state=fams.FamilySettings("cusum"),
            arr=fams.FamilySettings("mean", window=0.05),
        )
        study, model = from_run.prepare(study)
    if not noisy:
        study = study.replace(noise=(0.0,))
    return study, model


def _side(pkg, workload: str, noisy: bool, lanes: int):
    kernel = __import__(f"{pkg.__name__}._study.kernel", fromlist=["make_runner"])
    gen = __import__(f"{pkg.__name__}._study.generate", fromlist=["generate_scenarios"])
    study, model = _study(pkg, workload, noisy)
    table = gen.generate_scenarios(study, model, lanes)
    # A fixed threshold near the calibrated one (the grid branch runs as in a study).
    return kernel.make_runner(study, model, 1e-3 if noisy else 1e-5, lanes), table


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--old", default="a8de3e3")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--lanes", type=int, default=2048)
    args = ap.parse_args()
    extract_old(args.old, OLD_SRC)
    sys.path.insert(0, str(OLD_SRC))
    sys.path.insert(0, str(ROOT))
    import jfdi

    os.environ["XLA_FLAGS"] = jfdi.cpu_flags(devices=1)  # before JAX starts its backend
    os.environ["JFDI_CACHE_DIR"] = "off"
    import jax
    import jfdi_old
    import numpy as np

    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(f"old {args.old} ({jfdi_old.__file__}), new {head} (+ working tree); {jax.devices()}")
    for workload in ("bench", "sensed"):
        for noisy in (True, False):
            sides = {
                "old": _side(jfdi_old, workload, noisy, args.lanes),
                "new": _side(jfdi, workload, noisy, args.lanes),
            }

            outs, times = alternate(sides, args.lanes, args.runs)
            same = all(
                np.asarray(getattr(outs["old"], f)).tobytes()
                == np.asarray(getattr(outs["new"], f)).tobytes()
                for f in ("score", "status")
            )
            old, new = min(times["old"]), min(times["new"])
            label = f"{workload}, {'noisy' if noisy else 'noise-free'}"
            print(
                f"{label:22s} old {old * 1e3:7.1f} ms  new {new * 1e3:7.1f} ms  "
                f"new/old {new / old:.3f}  bit-identical {same}"
            )


if __name__ == "__main__":
    main()
