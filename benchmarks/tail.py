"""Proof by Monte Carlo of the tail thresholds (issue 23): on a study's detect-rule family,
fit the generalised Pareto tail (``jfdi._stats.tail``, the rule ``threshold_method =
"tail"`` uses) on ``--sets`` independent calibration sets of ``--cal`` healthy runs, at each
target, and measure the false-alarm rate of each fitted threshold on ``--fresh`` other
healthy runs (Wilson 95 %). Reported: the first set's threshold, interval, predicted rate
with its interval and the measured rate; over the sets, how often the predicted rate's
interval holds the measured rate, how often the threshold's interval holds the fresh runs'
own empirical quantile (where they have at least 10 runs above it), and how often the
measured rate lies within a factor 2 of the target. A measured rate of 0 (no alarm in the
fresh runs) lies below any predicted interval; "Wilson overlaps" counts the sets whose
measured rate's Wilson interval meets the predicted one.

All healthy runs come from one pool of the study's kernel (calibration code path, one
seed; every run has its own noise stream): sets are disjoint slices, the fresh runs the
rest. A normalised family's spreads are fixed from a pilot calibration of ``--cal`` runs
(another seed), so every set and the fresh runs score on one scale and only the threshold
varies; the energy floor (10⁻⁶ × supplied energy) is far below these studies' scores and
left out.

    python benchmarks/tail.py --study bench_dc_motor --fresh 1000000
    python benchmarks/tail.py --study friction_rig --fresh 1000000

Writes ``benchmarks/tail.json`` (merged per study) and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

import jfdi

jfdi.use_cpu_flags()

from jfdi._simulate.families import available_families  # noqa: E402
from jfdi._stats.metrics import threshold_for_far, wilson  # noqa: E402
from jfdi._stats.tail import BadFit, fit_tail  # noqa: E402
from jfdi._study.calibrate import _healthy_runs, _spreads  # noqa: E402
from jfdi._study.kernel import chunk_size  # noqa: E402
from jfdi._study.run import prepare  # noqa: E402

HERE = Path(__file__).parent


PIECE = 1_000_000  # healthy runs per pool piece (a study's calibration is at most this)


def pool(study, model, n: int, seed: int) -> tuple[np.ndarray, float]:
    """``n`` healthy scores of the detect rule's family (its threshold's units) and the
    seconds they took: pieces of at most ``PIECE`` runs, the j-th with seed ``seed + j``
    (independent noise streams; the first piece's runs are those of a smaller pool)."""
    (fam,) = study.detect
    names = list(available_families(model))
    i = names.index(fam)
    t0 = time.perf_counter()
    parts = []
    for j, lo in enumerate(range(0, n, PIECE)):
        m = min(PIECE, n - lo)
        size = chunk_size(study.replace(scenarios=max(m, 256)), model)
        cat, _ = _healthy_runs(study.replace(calibration=m, seed=seed + j), model, size)
        parts.append(cat(lambda s: s.families[i].score))
    return np.concatenate(parts), time.perf_counter() - t0


def fixed_spreads(study, model, n: int):
    """The study with the rule family's spreads fixed from a pilot calibration (seed + 7)."""
    (fam,) = study.detect
    f = study.family(fam)
    if not f.normalised(fam) or f.spread is not None:
        return study
    pilot = study.replace(calibration=n, seed=study.seed + 7)
    size = chunk_size(pilot.replace(scenarios=max(n, 256)), model)
    cat, _ = _healthy_runs(pilot, model, size)
    names = list(available_families(model))
    spread = _spreads(pilot, model, cat, names)[fam]
    return study.replace(**{fam: dataclasses.replace(f, spread=tuple(float(v) for v in spread))})


def evaluate(scores, sets: int, cal: int, targets) -> dict:
    """Fits on the ``sets`` calibration slices, measured on the rest."""
    fresh = scores[sets * cal :]
    out = {"fresh": int(fresh.size), "sets": sets, "calibration": cal, "targets": {}}
    for q in targets:
        rows, refused = [], []
        quantile = threshold_for_far(fresh, q) if fresh.size * q >= 10 else None
        for j in range(sets):
            t0 = time.perf_counter()
            try:
                fit = fit_tail(scores[j * cal : (j + 1) * cal], q)
            except BadFit as e:
                refused.append(str(e))
                continue
            z = fit.threshold
            k = int((fresh > z).sum())
            w_lo, w_hi = wilson(k, fresh.size)
            p_lo, p_hi = fit.rate_ci95(z)
            lo, hi = fit.threshold_ci95
            rows.append(
                {
                    "threshold": z,
                    "threshold_ci95": [lo, hi],
                    "shape": fit.shape,
                    "predicted": fit.rate(z),
                    "predicted_ci95": [p_lo, p_hi],
                    "alarms": k,
                    "measured": k / fresh.size,
                    "measured_ci95": list(wilson(k, fresh.size)),
                    "covered": bool(p_lo <= k / fresh.size <= p_hi),
                    "overlap": bool(p_lo <= w_hi and w_lo <= p_hi),
                    "quantile_covered": None if quantile is None else bool(lo <= quantile <= hi),
                    "within_2x": bool(q / 2 <= k / fresh.size <= 2 * q),
                    "fit_seconds": time.perf_counter() - t0,
                }
            )
        out["targets"][f"{q:g}"] = {
            "fresh_quantile": quantile,
            "refused": refused,
            "covered": sum(r["covered"] for r in rows),
            "overlap": sum(r["overlap"] for r in rows),
            "quantile_covered": (
                None if quantile is None else sum(r["quantile_covered"] for r in rows)
            ),
            "within_2x": sum(r["within_2x"] for r in rows),
            "pooled_measured": float(np.mean([r["measured"] for r in rows])) if rows else None,
            "sets": rows,
        }
    return out


def table(name: str, res: dict) -> str:
    lines = [
        f"**{name}**: {res['sets']} sets × {res['calibration']} calibration runs, "
        f"{res['fresh']:,} fresh healthy runs ({res['pool_seconds']:.0f} s for the pool of "
        f"{res['pool']:,}: {res['pool'] / res['pool_seconds']:.0f} runs/s)",
        "",
        "| target | set 1: threshold [95 %] | predicted rate [95 %] | measured rate [Wilson 95 %] "
        "| predicted interval holds measured (Wilson overlaps) "
        "| threshold interval holds fresh quantile | measured within 2× | mean measured |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for q, t in res["targets"].items():
        n = len(t["sets"])
        if not n:
            lines.append(f"| {q} | refused: {t['refused'][0]} | | | | | | |")
            continue
        r = t["sets"][0]
        lo, hi = r["threshold_ci95"]
        qc = (
            "n/a (too few fresh runs)"
            if t["quantile_covered"] is None
            else f"{t['quantile_covered']}/{n}"
        )
        lines.append(
            f"| {q} | {r['threshold']:.4g} [{lo:.4g}, {hi:.4g}] "
            f"| {r['predicted']:.2g} [{r['predicted_ci95'][0]:.2g}, {r['predicted_ci95'][1]:.2g}] "
            f"| {r['measured']:.2g} [{r['measured_ci95'][0]:.2g}, {r['measured_ci95'][1]:.2g}] "
            f"({r['alarms']} alarms) | {t['covered']}/{n} ({t['overlap']}/{n}) | {qc} "
            f"| {t['within_2x']}/{n} | {t['pooled_measured']:.2g} |"
            + (f" ({len(t['refused'])} fits refused)" if t["refused"] else "")
        )
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", default="bench_dc_motor")
    ap.add_argument("--fresh", type=int, default=1_000_000)
    ap.add_argument("--sets", type=int, default=20)
    ap.add_argument("--cal", type=int, default=1000)
    ap.add_argument("--targets", type=float, nargs="+", default=[1e-3, 1e-4, 1e-5])
    ap.add_argument("--out", default=str(HERE / "tail.json"))
    ap.add_argument("--scores", help="a .npy file: the pool's scores, read if there, else saved")
    a = ap.parse_args()
    study, model = prepare(a.study)
    n = a.sets * a.cal + a.fresh
    cached = Path(a.scores) if a.scores else None
    if cached is not None and cached.exists():
        saved = np.load(cached, allow_pickle=False)
        scores, seconds = saved[:n], float(saved[-1])
        assert scores.size == n and saved.size == n + 1, "the saved pool has another size"
    else:
        study = fixed_spreads(study, model, a.cal)
        scores, seconds = pool(study, model, n, study.seed + 101)
        if cached is not None:
            np.save(cached, np.r_[scores, seconds])
    res = evaluate(scores, a.sets, a.cal, a.targets)
    res |= {"pool": int(scores.size), "pool_seconds": seconds, "detect": list(study.detect)}
    path = Path(a.out)
    allres = json.loads(path.read_text()) if path.exists() else {}
    allres[a.study] = res
    path.write_text(json.dumps(allres, indent=1))
    print(table(a.study, res))


if __name__ == "__main__":
    main()
