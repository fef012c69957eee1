"""Scaling of ``jfdi run`` on the benchmark workload: marginal cost per scenario at 10⁴ vs
10⁵ scenarios, linearity in the horizon, and peak RSS against the number of scenarios.

    python benchmarks/scaling.py [--big N]     # default N = 100 000 (≈ 2 min on 2 cores)
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from run import ROOT, timed

import jfdi


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--big", type=int, default=100_000)
    ap.add_argument("--out", default=str(Path(__file__).with_name("scaling.json")))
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

        small, mid, big = 2048, 10_000, a.big
        t_s, r_s = run(base, small)
        t_m, r_m = run(base, mid)
        t_b, r_b = run(base, big)
        res["per_scenario_ms_1e4"] = 1e3 * (t_m - t_s) / (mid - small)
        res["per_scenario_ms_big"] = 1e3 * (t_b - t_m) / (big - mid)
        res["rss_mib"] = {small: r_s, mid: r_m, big: r_b}
        half = base.replace(
            name="bench_half_horizon",
            t_end=base.t_end / 2,
            onset=(0.5, 4.0),
            drift_duration=(0.1, 0.75),
        )
        h1, _ = run(half, small)
        h2, _ = run(half, mid)
        res["per_scenario_ms_half_horizon"] = 1e3 * (h2 - h1) / (mid - small)
    res["constant_in_N"] = res["per_scenario_ms_big"] / res["per_scenario_ms_1e4"]
    res["horizon_ratio"] = res["per_scenario_ms_1e4"] / res["per_scenario_ms_half_horizon"]
    print(json.dumps(res, indent=2))
    Path(a.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
