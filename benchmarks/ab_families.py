"""The residual families' cost in the study kernel, same process, side by side: the bench
workload (``studies/bench_dc_motor.toml``: DC motor, 10 s at 1 ms, σ = 10⁻³, float32) and its
sensed twin (``dc_motor_sensed``: currents and speed detectors, so the ARR family runs too),
each with

- ``energy only``: the kernel with no family parts (the monitor's max|R_d| alone: the kernel
  before residual families);
- ``families, max``: every available family with the max statistic (what a default study
  runs);
- ``families, mean/cusum``: energy max, state CUSUM, ARR moving mean (50 ms);
- ``families, arr directed`` (the sensed twin): every family max but the ARRs', ``directed``
  at a damper fault b × 2 (the ARRs' sensitivities by forward differentiation in the loop).

Each case: one chunk of ``--lanes`` scenarios, compile excluded, the minimum of ``--runs``
warm runs (interleaved, so load drifts hit every case alike); the ratio to ``energy only``.

    python benchmarks/ab_families.py [--lanes 1024] [--runs 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jfdi

jfdi.use_cpu_flags()

import numpy as np  # noqa: E402

from jfdi._detect.families import FamilySettings  # noqa: E402
from jfdi._study import kernel  # noqa: E402
from jfdi._study.generate import generate_scenarios  # noqa: E402
from jfdi._study.run import prepare  # noqa: E402


def _runners(study, model, lanes):
    """{case: runner}: the same study and lanes, three detector layouts."""
    base = kernel.make_runner(study, model, 1.0, lanes)
    cusum = study.replace(
        state=FamilySettings("cusum", spread=None), arr=FamilySettings("mean", window=0.05)
    )
    out = {
        "energy only": dataclasses.replace(
            base, detector=dataclasses.replace(base.detector, families=())
        ),
        "families, max": base,
        "families, mean/cusum": kernel.make_runner(cusum, model, 1.0, lanes),
    }
    if model.detector_names:
        directed = study.replace(arr=FamilySettings("directed", parameter="b", magnitude=1.0))
        out["families, arr directed"] = kernel.make_runner(directed, model, 1.0, lanes)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lanes", type=int, default=1024)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    for model_name in ("dc_motor", "dc_motor_sensed"):
        study, model = prepare("studies/bench_dc_motor.toml")
        if model_name != "dc_motor":
            study, model = prepare(study.replace(model=model_name))
        table = generate_scenarios(study, model, args.lanes)
        runners = _runners(study, model, args.lanes)
        for r in runners.values():  # compile
            r.run(table, 0, args.lanes)
        best = {k: np.inf for k in runners}
        for _ in range(args.runs):
            for name, r in runners.items():
                t0 = time.perf_counter()
                r.run(table, 0, args.lanes)
                best[name] = min(best[name], time.perf_counter() - t0)
        base = best["energy only"]
        fams = ", ".join(f.name for f in runners["families, max"].detector.families)
        print(f"{model_name} ({args.lanes} lanes; families: {fams})")
        for name, t in best.items():
            print(f"  {name:22s} {t:7.3f} s  {args.lanes / t:8.0f} scen/s  {t / base:5.2f}×")


if __name__ == "__main__":
    main()
