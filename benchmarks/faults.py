"""The cost of sensor and actuator faults (issue 15): the benchmark workload
(``studies/bench_dc_motor.toml``: DC motor, 10 s at 1 ms, σ = 1e-3, float32) as a
parametric-only study and as a mixed one (targets parameters, sensors, actuators; every
sensor and actuator mode), in the same run.

Default (``--kernel``): in one process, N scenarios of each (default 10 240) through the study
kernel in chunks of 2 048 after one warm-up chunk each (compile excluded), alternating
parametric and mixed ``--repeat`` times, the fastest kept: the simulation cost the faults add.
``--processes``: ``jfdi run`` as whole processes at two sizes N₁ < N₂, wall times and the
marginal cost (t(N₂) − t(N₁))/(N₂ − N₁) (start-up noise of several seconds dominates it on
2 cores).

    python benchmarks/faults.py [--n 10240] [--repeat 3]
    python benchmarks/faults.py --processes [--sizes 2048 10240] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import jfdi

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from run import timed  # noqa: E402


def study_file(tmp: Path, mixed: bool) -> Path:
    study = jfdi.load_study(ROOT / "studies" / "bench_dc_motor.toml")
    if mixed:
        study = study.replace(
            name="bench_dc_motor_mixed",
            targets=("parameters", "sensors", "actuators"),
            sensor_modes=("bias", "gain", "stuck", "noise"),
            actuator_modes=("gain", "offset", "stuck"),
        )
    path = tmp / f"{study.name}.toml"
    path.write_text(study.to_toml())
    return path


def run(path: Path, n: int, tmp: Path, repeat: int) -> float:
    best = float("inf")
    for r in range(repeat):
        out = tmp / f"{path.stem}-{n}-{r}"
        cmd = [sys.executable, "-m", "jfdi._cli", "run", str(path), "--out", str(out)]
        wall, _, _ = timed([*cmd, "--scenarios", str(n)])
        best = min(best, wall)
    return best


def kernel(n: int, repeat: int, chunk: int = 2048) -> dict:
    """Seconds for ``n`` scenarios of each study through its compiled chunk kernel."""
    import time

    jfdi.use_cpu_flags()
    from jfdi._study.generate import generate_scenarios
    from jfdi._study.kernel import make_runner

    with tempfile.TemporaryDirectory() as d:
        runners = {}
        for label, mixed in (("parametric", False), ("mixed", True)):
            study = jfdi.load_study(study_file(Path(d), mixed))
            model = jfdi.load_model(study.model)
            table = generate_scenarios(study, model, n)
            runner = make_runner(study, model, 1.0, chunk)
            runner.run(table, 0, chunk)  # compile
            runners[label] = (runner, table)
    best = {k: float("inf") for k in runners}
    for _ in range(repeat):
        for label, (runner, table) in runners.items():
            t = time.perf_counter()
            for lo in range(0, n, chunk):
                runner.run(table, lo, min(lo + chunk, n))
            best[label] = min(best[label], time.perf_counter() - t)
    res = {k: {"seconds": v, "scenarios_per_s": n / v} for k, v in best.items()}
    res["n"] = n
    res["ratio"] = best["mixed"] / best["parametric"]
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--processes", action="store_true")
    ap.add_argument("--n", type=int, default=10240)
    ap.add_argument("--sizes", type=int, nargs=2, default=[2048, 10240])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(HERE / "faults.json"))
    a = ap.parse_args()
    if not a.processes:
        res = kernel(a.n, a.repeat)
        print(json.dumps(res))
        Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
        return
    n1, n2 = a.sizes
    res = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for label, mixed in (("parametric", False), ("mixed", True)):
            path = study_file(tmp, mixed)
            t1, t2 = run(path, n1, tmp, a.repeat), run(path, n2, tmp, a.repeat)
            res[label] = {
                "wall_n2_s": t2,
                "wall_n1_s": t1,
                "marginal_ms_per_scenario": 1e3 * (t2 - t1) / (n2 - n1),
            }
            print(label, json.dumps(res[label]), flush=True)
    p, m = res["parametric"], res["mixed"]
    res["sizes"] = [n1, n2]
    res["ratio_wall_n2"] = m["wall_n2_s"] / p["wall_n2_s"]
    res["ratio_marginal"] = m["marginal_ms_per_scenario"] / p["marginal_ms_per_scenario"]
    print(json.dumps({k: res[k] for k in ("sizes", "ratio_wall_n2", "ratio_marginal")}))
    Path(a.out).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
