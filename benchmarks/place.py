"""Where the time of ``jfdi place`` goes: the analytic search (one ARR derivation per
candidate set) on the three tanks and the DC motor, each set's derivation timed, from a
fresh derivation cache, side by side with the causality searches shared between the sets
(``jfdi._bondgraph.arrs._SEARCHES``, as ``jfdi place`` runs) and without; then, with
``--study``, the ranking: each ranked set's study, its phases
from the set's ``manifest.json`` (calibration, kernel, report; compile is inside the
first chunk's kernel time).

    python benchmarks/place.py
    python benchmarks/place.py --study place_dc_motor --scenarios 800

Writes ``benchmarks/place.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import jfdi

jfdi.use_cpu_flags()

import jfdi._bondgraph.arrs as A  # noqa: E402
import jfdi._place.search as S  # noqa: E402

KEPT = A._SEARCHES.maxsize  # the searches jfdi place keeps (0 for the variant without)

CASES = {
    "three_tank": "h1=De@t1,h2=De@t2,h3=De@t3,q12=Df@p12,q23=Df@p23",
    "dc_motor": "ia=Df@1a,w=Df@1m,ie=Df@1e",
}


def search_times(model: str, spec: str, shared: bool) -> dict:
    A._derive.cache_clear()
    A._SEARCHES.clear()
    A._SEARCHES.maxsize = KEPT if shared else 0
    times = []
    evaluate = S.evaluate

    def timed(graph, sensors):
        t0 = time.perf_counter()
        out = evaluate(graph, sensors)
        times.append((len(sensors), time.perf_counter() - t0))
        return out

    S.evaluate = timed
    try:
        t0 = time.perf_counter()
        p = jfdi.place(model, spec)
        wall = time.perf_counter() - t0
    finally:
        S.evaluate = evaluate
    by_size = {}
    for k, t in times:
        by_size.setdefault(k, []).append(t)
    return {
        "model": model,
        "shared_searches": shared,
        "candidates": len(p.candidates),
        "examined": p.search.examined,
        "wall_s": round(wall, 2),
        "derivation_s_by_sensors": {
            k: {"n": len(v), "median": round(float(np.median(v)), 3), "max": round(max(v), 3)}
            for k, v in sorted(by_size.items())
        },
    }


def ranking_times(model: str, spec: str, study: str, scenarios: int | None) -> dict:
    s = jfdi.load_study(study)
    if scenarios is not None:
        s = s.replace(scenarios=scenarios)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        p = jfdi.place(model, spec, study=s, out=d, log=lambda *a: None, progress=False)
        wall = time.perf_counter() - t0
        sets = []
        for e in sorted(p.ranking, key=lambda e: e["set"]):
            m = json.loads((Path(d) / e["study"] / "manifest.json").read_text())
            sets.append(
                {
                    "sensors": e["sensors"],
                    "timings_s": {
                        k: round(v, 2) for k, v in m["timings"].items() if isinstance(v, float)
                    },
                }
            )
    return {"study": s.name, "scenarios": s.scenarios, "wall_s": round(wall, 1), "sets": sets}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--study", default=None)
    ap.add_argument("--scenarios", type=int, default=None)
    args = ap.parse_args()
    out = {"search": [search_times(m, c, sh) for m, c in CASES.items() for sh in (False, True)]}
    A._SEARCHES.maxsize = KEPT
    print(
        "| model | searches shared | candidates | sets derived | wall (s) "
        "| derivation median / max (s) by sensors |"
    )
    print("|---|---|---:|---:|---:|---|")
    for r in out["search"]:
        per = "; ".join(
            f"{k}: {v['median']} / {v['max']} (n={v['n']})"
            for k, v in r["derivation_s_by_sensors"].items()
        )
        shared = "yes" if r["shared_searches"] else "no"
        print(
            f"| {r['model']} | {shared} | {r['candidates']} | {r['examined']} "
            f"| {r['wall_s']} | {per} |"
        )
    if args.study:
        model = jfdi.load_study(args.study).model
        out["ranking"] = ranking_times(model, CASES[model], args.study, args.scenarios)
        r = out["ranking"]
        print(f"\nranking {r['study']} ({r['scenarios']} scenarios per set): {r['wall_s']} s")
        for s in r["sets"]:
            print(f"  {'+'.join(s['sensors'])}: {s['timings_s']}")
    path = Path(__file__).with_name("place.json")
    path.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
