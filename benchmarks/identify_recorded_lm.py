"""The recorded-data fit (``jfdi.identify``, ``jfdi detect``'s identification) with its
Levenberg–Marquardt steps in one loop (``jfdi._identify.fit``, the steps of
``jfdi._identify.lm``) against the same fits by ``optimistix.least_squares``
(``LevenbergMarquardt``, followed by a Gauss–Newton polish: the fit before 2026-12-25),
side by side in one run.

The workload: ``--logs`` records (24) of the paper's DC motor (``jfdi.run_single``, 6 s at 1 ms,
σ = 10⁻³ on every channel, b 0.5 → 1.0 at 3.5 s, fresh noise per log), each identified for
``b`` at the alarm of the first one (as ``rig_log.ipynb`` does). Both variants share the
window, the start, the onset profile and the stopping tolerances (unknowns 10⁻⁶ relative,
residuals 10⁻³ noise units, at most ``MAX_STEPS`` steps); only the steps differ. Each variant
runs in a subprocess of its own, the compilation cache off: the first log's identify (its
trace and compile included: a cold ``jfdi detect``'s identification), then the others, the
median kept; JAX's own compile events give the trace and XLA seconds of the first.
Agreement: value, sd and onset per log against the loop's, and each variant's 95 % coverage.

    python benchmarks/identify_recorded_lm.py [--logs 24]
        [--out benchmarks/identify_recorded_lm.json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from variants import report, run_variants

VARIANTS = ("loop", "optimistix")
MEASURED = ["t", "phi_a", "phi_e", "p", "y_Va", "y_Ve", "u_Va", "u_Ve"]


def optimistix_fit_lanes():
    """``fit.fit_lanes`` as it was: optimistix's Levenberg–Marquardt, then one Gauss–Newton
    step from a Jacobian of its own (kept if it lowers the cost)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    from jfdi._exported import persistent
    from jfdi._identify import fit as F

    def norm_of(p):
        def norm(x):
            if jnp.size(x) == p:
                return optx.max_norm(x)
            return optx.rms_norm(x) / F.RESIDUAL_SLACK

        return norm

    def plain(y, args):
        w, index, onset = args
        return F._weighted(w, F._predicted(w, index, onset, y))

    # Its derivative materialised by forward mode (p columns in one pass): optimistix's
    # linearisation then costs one batched simulation, as in the fit before.
    @jax.custom_jvp
    def residuals(y, args):
        return plain(y, args)

    @residuals.defjvp
    def _jvp(primals, tangents):
        y, args = primals
        jac, r = jax.jacfwd(lambda v: (plain(v, args),) * 2, has_aux=True)(y)
        return r, jac @ tangents[0]

    def polish(w, index, onset, y):
        args = (w, index, onset)
        jac, r = jax.jacfwd(lambda v: (residuals(v, args),) * 2, has_aux=True)(y)
        jtj = jac.T @ jac
        step = -jnp.linalg.solve(jtj, jac.T @ r)
        c1, c2 = jnp.sum(r**2), jnp.sum(residuals(y + step, args) ** 2)
        better = jnp.isfinite(c2) & (c2 < c1)
        y_out, c_out = jnp.where(better, y + step, y), jnp.where(better, c2, c1)
        n = jnp.sum(w.mask) * w.meas.shape[0]
        cov = jnp.linalg.inv(jtj) * (c_out / jnp.maximum(n - y.shape[0], 1))
        sd = jnp.sqrt(jnp.abs(jnp.diag(cov)))
        converged = jnp.all(jnp.abs(step) <= 1e-2 * sd + 1e-8 * (1 + jnp.abs(y)))
        pred = F.predict(w, index, y_out[0] * w.unit_of(index), onset, y_out[1:] * w.scale)
        return F.Fit(y_out, c_out, cov, converged, jnp.zeros((), jnp.int32), pred)

    def one(w, index, onset, y0, max_steps):
        solver = optx.LevenbergMarquardt(rtol=F.RTOL, atol=F.ATOL, norm=norm_of(y0.shape[0]))
        sol = optx.least_squares(
            residuals, solver, y0, args=(w, index, onset), max_steps=max_steps, throw=False
        )
        y = jnp.where(jnp.all(jnp.isfinite(sol.value)), sol.value, y0)
        out = polish(w, index, onset, y)
        return eqx.tree_at(lambda f: f.steps, out, sol.stats["num_steps"])

    @persistent
    def fit_lanes(w, index, onset, y0, max_steps: int = F.MAX_STEPS):
        return jax.vmap(lambda i, o, y: one(w, i, o, y, max_steps))(index, onset, y0)

    return fit_lanes


def run_variant(args) -> None:
    import jfdi

    jfdi.use_cpu_flags(devices=1)
    import jax.monitoring
    import pandas as pd

    from jfdi._identify import fit as F

    if args.variant == "optimistix":
        F.fit_lanes = optimistix_fit_lanes()
    phases = {"trace": 0.0, "xla": 0.0}

    def on_duration(event, secs, **kw):
        if event.endswith("jaxpr_trace_duration"):
            phases["trace"] += secs
        elif event.endswith("backend_compile_duration"):
            phases["xla"] += secs

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    model = jfdi.load_model("dc_motor")
    logs = []
    for seed in range(100, 100 + args.logs):
        r = jfdi.run_single(
            model,
            [jfdi.FaultSpec("b", 1.0, t0=3.5)],
            t_end=6.0,
            dt=1e-3,
            noise=1e-3,
            seed=seed,
            threshold=1.0,
            iso_thresholds=[1.0] * 3,
        )
        logs.append(pd.DataFrame(r.columns())[MEASURED])
    alarm = jfdi.detect(model, logs[0], identify=False).alarm
    rows, walls = [], []
    for k, log in enumerate(logs):
        before = dict(phases)
        t0 = time.perf_counter()
        (e,) = jfdi.identify(model, log, ["b"], alarm=alarm)
        walls.append(time.perf_counter() - t0)
        if k == 0:
            first = {p: phases[p] - before[p] for p in phases}
        rows.append({"value": e.value, "sd": e.sd, "onset": e.onset, "converged": e.converged})
    pd.DataFrame(rows).to_parquet(args.frame)
    out = {
        "first_s": walls[0],
        "first_trace_s": first["trace"],
        "first_xla_s": first["xla"],
        "run_median_s": float(np.median(walls[1:])),
    }
    print(json.dumps(out))


def _compare(frames: dict) -> dict:
    import pandas as pd  # noqa: F401  (the frames are pandas)

    ref = frames["loop"]
    out = {}
    for name, f in frames.items():
        z = (f["value"] - 1.0) / f["sd"]
        out[name] = {
            "coverage": float(np.mean(np.abs(z) <= 1.959963984540054)),
            "converged": int(f["converged"].sum()),
            "value_diff_in_sd_max": float(np.max(np.abs(f["value"] - ref["value"]) / ref["sd"])),
            "sd_rel_diff_max": float(np.max(np.abs(f["sd"] / ref["sd"] - 1))),
            "onset_diff_ms_max": float(np.max(np.abs(f["onset"] - ref["onset"])) * 1e3),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=24)
    ap.add_argument("--out", default=None)
    ap.add_argument("--variant", choices=VARIANTS, help=argparse.SUPPRESS)
    ap.add_argument("--frame", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.variant:
        return run_variant(args)
    timings, frames = run_variants(__file__, VARIANTS, ["--logs", str(args.logs)])
    agreement = _compare(frames) if "loop" in frames else {}
    variants = {v: timings[v] | agreement.get(v, {}) for v in VARIANTS}
    report({"logs": args.logs, "variants": variants}, args.out)


if __name__ == "__main__":
    main()
