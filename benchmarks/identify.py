"""Identification cost and accuracy on recorded files (``jfdi.identify``, the fit behind
``jfdi detect``).

For the paper's damper fault (dc_motor, b 0.5 → 1.0 at 3.5 s, 6 s at 1 ms) and a fault in the
three-parameter class {J, La, k} (J 0.5 → 0.75 at 3 s), a record is simulated, written as CSV
and identified: cold (the first call in the process, compile included) and warm (the same call
again). Then ``--seeds`` noisy records of the damper fault are identified warm, for the spread
of the error against the reported sd and the coverage of the 95 % intervals.

    python benchmarks/identify.py [--sigma 1e-3] [--seeds 20] [--out benchmarks/identify.json]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

import jfdi

CASES = {"damper": ("b=1.0@3.5", "b"), "class_JLak": ("J=0.75@3.0", "J")}


def _record(model, spec: str, sigma: float, seed: int, path: Path):
    run = jfdi.run_single(
        model,
        [jfdi.FaultSpec.parse(spec)],
        t_end=6.0,
        dt=1e-3,
        noise=sigma,
        seed=seed,
        threshold=0.1 if sigma else 1e-3,
        iso_thresholds=0.02 if sigma else 1e-3,
    )
    run.to_csv(path)
    return run


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def case(model, name: str, sigma: float, folder: Path) -> dict:
    spec, true_param = CASES[name]
    fault = jfdi.FaultSpec.parse(spec)
    path = folder / f"{name}-{sigma:g}.csv"
    run = _record(model, spec, sigma, 3, path)
    cands = sorted(run.isolated) if run.isolated else [true_param]

    def go():
        return jfdi.identify(model, path, cands, alarm=run.alarm)

    est, cold, cold_cpu = _timed(go)
    est, warm, warm_cpu = _timed(go)
    best = est[0]
    return {
        "fault": spec,
        "sigma": sigma,
        "candidates": cands,
        "best": best.parameter,
        "value": best.value,
        "true_value": fault.value,
        "rel_error": (best.value - fault.value) / fault.value,
        "sd": best.sd,
        "ci95": best.ci95,
        "onset": best.onset,
        "onset_error": best.onset - fault.t0,
        "costs": {e.parameter: e.cost for e in est},
        "fit_samples": best.samples,
        "cold_s": cold,
        "cold_cpu_s": cold_cpu,
        "warm_s": warm,
        "warm_cpu_s": warm_cpu,
    }


def coverage(model, sigma: float, seeds: int, folder: Path) -> dict:
    z, cover, times = [], [], []
    for seed in range(100, 100 + seeds):
        path = folder / f"seed-{seed}.csv"
        run = _record(model, "b=1.0@3.5", sigma, seed, path)
        (est,), wall, _ = _timed(lambda: jfdi.identify(model, path, ["b"], alarm=run.alarm))
        z.append((est.value - 1.0) / est.sd)
        cover.append(est.ci95[0] <= 1.0 <= est.ci95[1])
        times.append(wall)
    z = np.asarray(z)
    return {
        "seeds": seeds,
        "sigma": sigma,
        "coverage_95": float(np.mean(cover)),
        "z_mean": float(z.mean()),
        "z_sd": float(z.std(ddof=1)) if seeds > 1 else math.nan,
        "warm_s_median": float(np.median(times)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigma", type=float, default=1e-3)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    jfdi.use_cpu_flags()
    model = jfdi.load_model("dc_motor")
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        out = {
            "cases": [case(model, name, s, folder) for name in CASES for s in (0.0, args.sigma)],
            "coverage": coverage(model, args.sigma, args.seeds, folder) if args.seeds else None,
        }
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
