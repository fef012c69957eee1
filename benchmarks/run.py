"""The performance benchmark of issue 5, side by side in one run.

Runs the benchmark workload (``studies/bench_dc_motor.toml``: DC motor, 10 s at 1 ms, σ = 1e-3
on the 5 measured channels, single-parameter abrupt/drift faults, 50 % healthy) with

  (a) a scipy ``solve_ivp`` loop over scenarios with numpy residuals,
  (b) a numpy batch RK4 integrator (states × batch) with numpy noise and residuals,
  (c) the floor: a hand-fused single ``lax.scan`` JAX kernel of this one model,
  (d) ``jfdi run`` on the workload (the whole pipeline: calibration, simulation, detection,
      isolation, statistics, parquet, figures),

each as whole processes at two sizes N₁ < N₂, and reports the marginal throughput
(N₂ − N₁)/(t(N₂) − t(N₁)) — start-up and compile cancel — the start-up/compile overhead, peak
RSS, and the ratios. The same for the noise-free variant.

    python benchmarks/run.py            # default sizes, each twice (≈ 12 min on 2 cores)
    python benchmarks/run.py --quick    # small sizes, a smoke run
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

import jfdi

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def timed(cmd, env=None):
    """Wall time, peak RSS (MiB) and stdout of a whole process."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=HERE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    out = p.stdout.read().decode()
    err = p.stderr.read().decode()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed:\n{err[-2000:]}")
    return wall, usage.ru_maxrss / 1024, out


def study_file(tmp: Path, noise: bool) -> Path:
    study = jfdi.load_study(ROOT / "studies" / "bench_dc_motor.toml")
    if not noise:
        study = study.replace(name="bench_dc_motor_noise_free", noise=(0.0,))
    path = tmp / f"{study.name}.toml"
    path.write_text(study.to_toml())
    return path


def variants(tmp: Path, noise: bool, quick: bool):
    py = sys.executable
    nn = [] if noise else ["--no-noise"]
    study = study_file(tmp, noise)

    def jfdi_cmd(n):
        out = tmp / f"out-{noise}-{n}"
        shutil.rmtree(out, ignore_errors=True)
        return [py, "-m", "jfdi._cli", "run", str(study), "--out", str(out), "--scenarios", str(n)]

    q = quick
    return {
        "scipy": (
            (10, 30) if q else (50, 250),
            lambda n: [py, "baselines.py", "scipy", str(n), *nn],
        ),
        "numpy": (
            (128, 384) if q else (1024, 4096),
            lambda n: [py, "baselines.py", "numpy", str(n), *nn],
        ),
        "floor": ((1024, 3072) if q else (16384, 131072), lambda n: [py, "floor.py", str(n), *nn]),
        "jfdi": ((1024, 3072) if q else (16384, 131072), jfdi_cmd),
    }


def measure(tmp, noise, quick, repeat):
    rows = {}
    for name, ((n1, n2), cmd) in variants(tmp, noise, quick).items():
        # Each size `repeat` times, alternating, and the fastest of each: timings on a shared
        # machine only ever err slow.
        runs = [(timed(cmd(n1)), timed(cmd(n2))) for _ in range(repeat)]
        (t1, r1, _), (t2, r2, _) = (min(r[i] for r in runs) for i in (0, 1))
        # Below 0.2 s the difference is within the run-to-run spread: no rate (--quick sizes).
        rate = (n2 - n1) / (t2 - t1) if t2 - t1 > 0.2 else float("nan")
        rows[name] = {
            "n1": n1,
            "n2": n2,
            "t1": t1,
            "t2": t2,
            "marginal_per_s": rate,
            "overhead_s": t1 - n1 / rate,
            "peak_rss_mib": max(r1, r2),
        }
        print(
            f"  {name:6s} N={n1:>6d}: {t1:7.1f} s   N={n2:>6d}: {t2:7.1f} s   "
            f"{rate:9.0f} scenarios/s   start-up+compile {t1 - n1 / rate:5.1f} s   "
            f"peak RSS {max(r1, r2):6.0f} MiB",
            flush=True,
        )
    j = rows["jfdi"]["marginal_per_s"]
    ratios = {k: j / v["marginal_per_s"] for k, v in rows.items() if k != "jfdi"}
    print("  jfdi / " + ", jfdi / ".join(f"{k} = {v:.2f}×" for k, v in ratios.items()))
    return {"rows": rows, "ratios": ratios}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / "results.json"))
    ap.add_argument("--repeat", type=int, default=2, help="runs per size (fastest kept)")
    a = ap.parse_args()
    results = {
        "machine": f"{os.cpu_count()} cores",
        "when": time.strftime("%Y-%m-%d %H:%M"),
        "repeat": a.repeat,
    }
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for noise in (True, False):
            label = "with noise σ = 1e-3" if noise else "noise-free"
            print(f"workload {label}:")
            results["noise" if noise else "noise_free"] = measure(tmp, noise, a.quick, a.repeat)
    Path(a.out).write_text(json.dumps(results, indent=2))
    print(f"written {a.out}")


if __name__ == "__main__":
    main()
