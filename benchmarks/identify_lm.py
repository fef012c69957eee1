"""One least-squares path or two: a study's identification (``jfdi._study.identify``) with its
own fused Levenberg–Marquardt steps (``jfdi._identify.joint.identify``) against the same fits
by ``optimistix.least_squares`` (``LevenbergMarquardt``, configured as the recorded-data
path ``jfdi._identify.fit`` configured it before 2026-12-25), side by side in one run.

Both variants share everything but the fit's steps: the same chunks of the same study
(``benchmarks/identify_study.py``'s workload: the DC motor, 6 s at 1 ms, σ = 10⁻³, abrupt
faults of b, Re and Ra, onsets anywhere in [1.5, 4.5] s), the same start (profile levels,
the fit window around the start's onset) and the same covariance and value from the final
unknowns (``joint.result``). The optimistix variant minimises the same weighted residuals
(``joint._residuals``) with the same bounds (the value's floor ``V_MIN`` and the onset's
interval), which optimistix has no form for, as a projection inside the residual function;
its budget is the fused path's steps (``--steps``, the study's default 4) or the recorded
path's ``MAX_STEPS`` (16).

Each variant runs in a subprocess of its own (one compiled program per process, the
compilation cache off): compile (the first chunk, timed apart), then ``--repeat`` timed
passes over every chunk, the fastest kept. Agreement: the estimates' value, sd and onset
against the fused path's, lane by lane, and each variant's ci95 coverage of the true value.

    python benchmarks/identify_lm.py [--n 4096] [--repeat 3] [--devices 1]
        [--out benchmarks/identify_lm.json]

``--devices 2`` splits each group of lanes over two XLA devices as ``jfdi run`` does on this
machine (``shard_map``); a variant that fails there is reported with its error.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from variants import report, run_variants

VARIANTS = ("fused", "optimistix", "optimistix-16")


def optimistix_identify(max_steps: int | None):
    """``joint.identify`` with its Levenberg–Marquardt steps done by optimistix (``None``:
    as many steps as the fused path's budget)."""
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    from jfdi._identify import fit as F, joint as J

    def identify(plan, lanes, end, schedule, n_levels, steps, second):
        st = J._Stages(plan, lanes, end, schedule, second)
        batch = jax.vmap(J.columns, in_axes=(None, 0, 0, None, None))
        body = J.stage_loop(plan, st, n_levels)  # the start and the switch, as the fused path
        c = jax.lax.fori_loop(0, n_levels + 2, body, st.initial(lanes))
        t, dtype = st.t, st.dtype
        ones, park = jnp.ones((t - 1,), dtype), jnp.full((t - 1,), st.top, dtype)

        def project(y, bounds):
            u = jnp.maximum(y[:1], J.V_MIN)
            return jnp.concatenate([u, jnp.clip(y[1:2], bounds[:1], bounds[1:]), y[2:]])

        def residuals(y, args):
            lane, bounds = args
            y = project(y, bounds)
            z = jnp.concatenate([y[2:], y[:1], ones, y[1:2], park])  # as _Stages.z_fit
            return J._residuals(plan, lane, z, t)

        def norm(x):  # the recorded fit's tolerances (fit.small_move) as an optimistix norm
            if jnp.size(x) == st.p:
                return optx.max_norm(x)
            return optx.rms_norm(x) / F.RESIDUAL_SLACK

        solver = optx.LevenbergMarquardt(rtol=F.RTOL, atol=F.ATOL, norm=norm)

        def one(y0, lane, bounds):
            sol = optx.least_squares(
                residuals,
                solver,
                y0,
                args=(lane, bounds),
                max_steps=steps if max_steps is None else max_steps,
                throw=False,
            )
            y = jnp.where(jnp.all(jnp.isfinite(sol.value)), sol.value, y0)
            return project(y, bounds), sol.stats["num_steps"]

        y, n = jax.vmap(one)(c.y, c.lane, c.bounds)
        r, cols = batch(plan, c.lane, st.z_fit(y), st.fit_dirs, t)
        return J.result(plan, c.lane, y, r, cols[:, :, : st.p], n.astype(jnp.int32))

    return identify


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def run_variant(args) -> None:
    """One variant in this process: its timings (stdout, JSON) and estimates (parquet)."""
    import jfdi

    jfdi.use_cpu_flags(devices=args.devices)
    from jfdi._identify import joint as J
    from jfdi._study.generate import generate_scenarios
    from jfdi._study.identify import IdentifySettings, identify_chunk
    from jfdi._study.kernel import chunk_size, make_runner
    from jfdi._study.run import calibrate

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from identify_study import study_of

    if args.variant != "fused":
        J.identify = optimistix_identify(16 if args.variant == "optimistix-16" else None)
    ns = argparse.Namespace(n=args.n, parameters="b,Re,Ra", healthy=0.0, sigma=1e-3)
    study = study_of(ns)
    model = jfdi.load_model(study.model)
    size = chunk_size(study, model)
    thr, _ = calibrate(study, model, size)
    runner = make_runner(study, model, thr, size)
    table = generate_scenarios(study, model)
    settings = IdentifySettings(True, None, args.steps)
    chunks = [(lo, min(lo + size, len(table))) for lo in range(0, len(table), size)]
    summaries = [runner.run(table, lo, hi) for lo, hi in chunks]

    def identify_all():
        out = [
            identify_chunk(runner, table, lo, hi, s, settings)
            for (lo, hi), s in zip(chunks, summaries, strict=True)
        ]
        return {k: np.concatenate([o[k] for o in out]) for k in out[0]}

    lo, hi = chunks[0]
    _, t_compile, _ = _timed(lambda: identify_chunk(runner, table, lo, hi, summaries[0], settings))
    runs = []
    for _ in range(args.repeat):
        cols, wall, cpu = _timed(identify_all)
        runs.append((wall, cpu))
    frame = pd.DataFrame(cols)
    nominal = np.asarray([float(model.params[k]) for k in model.parameter_names])
    frame["true"] = np.where(table.param >= 0, nominal[table.param] * (1 + table.magnitude), np.nan)
    frame["true_onset"] = table.onset
    frame.to_parquet(args.frame)
    wall, cpu = (min(v) for v in zip(*runs, strict=True))
    print(json.dumps({"compile_s": t_compile, "wall_s": wall, "cpu_s": cpu, "chunk": size}))


def _compare(frames: dict) -> dict:
    ref = frames["fused"]
    out = {}
    for name, f in frames.items():
        ok = np.isfinite(f["estimate_value"]) & np.isfinite(f["estimate_sd"])
        both = ok & np.isfinite(ref["estimate_value"]) & np.isfinite(ref["estimate_sd"])
        z = (f["estimate_value"] - f["true"]) / f["estimate_sd"]
        rel_v = np.abs(f["estimate_value"] - ref["estimate_value"]) / ref["estimate_sd"]
        rel_sd = np.abs(f["estimate_sd"] / ref["estimate_sd"] - 1)
        d_on = np.abs(f["estimate_onset"] - ref["estimate_onset"]) * 1e3
        out[name] = {
            "identified": int(ok.sum()),
            "coverage": float(np.mean(np.abs(z[ok]) <= 1.959963984540054)),
            "value_diff_in_sd": {
                q: float(np.quantile(rel_v[both], p))
                for q, p in (("median", 0.5), ("p99", 0.99), ("max", 1.0))
            },
            "sd_rel_diff_max": float(np.max(rel_sd[both])),
            "onset_diff_ms_max": float(np.max(d_on[both])),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--devices", type=int, default=1)
    ap.add_argument("--out", default=None)
    ap.add_argument("--variant", choices=VARIANTS, help=argparse.SUPPRESS)
    ap.add_argument("--frame", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.variant:
        return run_variant(args)
    extra = ["--n", str(args.n), "--steps", str(args.steps), "--repeat", str(args.repeat)]
    timings, frames = run_variants(__file__, VARIANTS, extra + ["--devices", str(args.devices)])
    agreement = _compare(frames) if "fused" in frames else {}
    result = {
        "scenarios": args.n,
        "devices": args.devices,
        "steps": args.steps,
        "variants": {v: timings[v] | agreement.get(v, {}) for v in VARIANTS},
    }
    report(result, args.out)


if __name__ == "__main__":
    main()
