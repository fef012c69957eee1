"""Scaling of ``jfdi run`` on the benchmark workload: marginal cost per scenario from 10⁴ to
10⁵ scenarios against that from 10⁵ to N = 2·10⁵, linearity in the horizon (the same at half
the horizon), and peak RSS against the number of scenarios. Each size runs twice, the faster
kept.

    python benchmarks/scaling.py [--big N]     # default N = 200 000 (≈ 6 min on 2 cores)
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

from run import ROOT, timed

import jfdi


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--big", type=int, default=200_000)
    ap.add_argument("--out", default=str(Path(__file__).with_name("scaling.json")))
    ap.add_argument("--repeat", type=int, default=2, help="runs per size (fastest kept)")
    a = ap.parse_args()
    # A fixed chunk size, so that N changes only the number of chunks.
    base = jfdi.load_study(ROOT / "studies" / "bench_dc_motor.toml").replace(chunk=2048)
    res = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)

        def run(study, n):
            path = d / f"{study.name}.toml"
            path.write_text(study.to_toml())
            out = d / f"out-{study.name}-{n}"
            shutil.rmtree(out, ignore_errors=True)  # a fresh run each time, not a resume
            wall, rss, _ = timed(
                [
                    sys.executable,
                    "-m",
                    "jfdi._cli",
                    "run",
                    str(path),
                    "--out",
                    str(out),
                    "--scenarios",
                    str(n),
                ]
            )
            print(
                f"  {study.name} T={study.t_end:g} N={n}: {wall:.1f} s, peak RSS {rss:.0f} MiB",
                flush=True,
            )
            return wall, rss

        def fastest(study, n):
            # Twice, the faster kept: timings on a shared machine only ever err slow.
            runs = [run(study, n) for _ in range(a.repeat)]
            return min(r[0] for r in runs), max(r[1] for r in runs)

        # Marginal cost per scenario from 10⁴ to 10⁵ scenarios and from 10⁵ to N (default
        # 2·10⁵): differences of ≈ 20 s each, well above the few-second spread of whole runs.
        lo_a, lo_b, hi_a, hi_b = 10_000, 100_000, 100_000, a.big
        t1, r1 = fastest(base, lo_a)
        t2, r2 = fastest(base, lo_b)
        t3 = t2
        t4, r4 = fastest(base, hi_b)
        res["per_scenario_ms_1e4"] = 1e3 * (t2 - t1) / (lo_b - lo_a)
        res["per_scenario_ms_big"] = 1e3 * (t4 - t3) / (hi_b - hi_a)
        res["rss_mib"] = {lo_a: r1, lo_b: r2, hi_b: r4}
        half = base.replace(
            name="bench_half_horizon",
            t_end=base.t_end / 2,
            onset=(0.5, 4.0),
            drift_duration=(0.1, 0.75),
        )
        h1, _ = fastest(half, lo_a)
        h2, _ = fastest(half, lo_b)
        res["per_scenario_ms_half_horizon"] = 1e3 * (h2 - h1) / (lo_b - lo_a)
    res["constant_in_N"] = res["per_scenario_ms_big"] / res["per_scenario_ms_1e4"]
    res["horizon_ratio"] = res["per_scenario_ms_1e4"] / res["per_scenario_ms_half_horizon"]
    print(json.dumps(res, indent=2))
    Path(a.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
