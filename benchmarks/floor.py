"""The floor: a hand-fused single-``lax.scan`` kernel of the benchmark workload, written for
the DC motor alone (nothing generic): states-major lanes, RK4 at dt, parametric faults as
per-lane ramps, noise on the 5 measured channels (3 states, 2 port outputs), online R_d
(trapezoid) and max |R_d| per scenario, nothing saved per step.

Run as a script: ``python benchmarks/floor.py N [--no-noise] [--float64]`` runs N scenarios
of the workload and prints one JSON line (scenarios, seconds, compile seconds).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jfdi  # its XLA settings and its noise generator; the rest of the kernel is standalone

# The same XLA:CPU settings as the engine: one host device per core (lanes split over them),
# and the time loop compiled as one function.
os.environ["XLA_FLAGS"] = jfdi.cpu_flags()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

# x64 on, as in the engine (every array below has an explicit dtype): the packed normals
# need uint64.
jax.config.update("jax_enable_x64", True)

# Nominal DC motor (jfdi/models/dc_motor.toml): Ra, La, k, J, b, Re, Le; sources Va, Ve.
NOMINAL = np.array([1.0, 0.5, 0.1, 0.5, 0.5, 10.0, 5.0])
VA, VE = 12.0, 10.0
T_END, DT = 10.0, 1e-3
LANES = 256  # lanes per pass of the loop: the working set stays in cache (as in the engine)


def normals6(k0, k1, step, dtype):
    # The engine's counter-based generator (Threefry-2x32 and Box–Muller), one normal per
    # measured channel plus one spare: the floor pays the same for its noise as the engine.
    return jfdi.normal_lanes((k0, k1), step, 6, dtype)


def packed6(k0, k1, step, dtype):
    # The 6 normals of a step as loop state, float32 pairs packed into one uint64 each, as in
    # the engine (see jfdi.packed_normals).
    return jfdi.packed_normals((k0, k1), step, 6, dtype)


def unpack6(z, dtype):
    return jfdi.unpack_normals(z, 6, dtype)


def make_kernel(n_steps: int, noise: bool, dtype, carry: bool | None = None):
    # carry: the normals drawn a step ahead and carried packed (float32: the faster form
    # here); else drawn in place. Default: carried in float32.
    carry = (dtype == jnp.float32) if carry is None else carry
    dt = jnp.asarray(DT, dtype)

    def fault_coefficients(th0, idx, target, t0, t1, kind):
        # Once per scenario, before the loop: the per-parameter change, the drift rate and
        # the abrupt/drift weight (then each parameter at a time is one multiply-add; 5 %
        # faster than selecting per parameter inside the loop).
        inv = 1 / jnp.maximum(t1 - t0, 1e-12)
        wa = (kind == 0).astype(dtype)
        d = [jnp.where(idx == i, target - th0[i], 0) for i in range(7)]
        return t0, inv, wa, d

    def params_at(t, th0, coef):
        t0, inv, wa, d = coef
        s = wa * (t >= t0).astype(dtype) + (1 - wa) * jnp.clip((t - t0) * inv, 0, 1)
        th = [th0[i] + s * d[i] for i in range(7)]
        # Reciprocals once per time point, products in the stages (17 % faster than dividing
        # in every stage).
        return th + [1 / th[1], 1 / th[3], 1 / th[6]]

    def f(a, p, e, th):
        Ra, La, k, J, b, Re, Le, rLa, rJ, rLe = th
        ia, w, ie = a * rLa, p * rJ, e * rLe
        g = k * e
        return VA - Ra * ia - g * w, g * ia - b * w, VE - Re * ie

    use_carry = noise and carry

    def run_local(th0, idx, target, t0, t1, kind, k0, k1, sigma):
        lanes = (idx, target, t0, t1, kind, k0, k1)
        n = idx.shape[0]
        if n <= LANES or n % LANES:
            return run_pass(th0, *lanes, sigma)
        split = tuple(v.reshape(n // LANES, LANES) for v in lanes)
        return jax.lax.map(lambda a: run_pass(th0, *a, sigma), split).reshape(n)

    def run_pass(th0, idx, target, t0, t1, kind, k0, k1, sigma):
        B = idx.shape[0]
        z = jnp.zeros(B, dtype)
        Ra, La, k, J, b, Re, Le = nominal = [jnp.asarray(v, dtype) for v in NOMINAL]
        coef = fault_coefficients(nominal, idx, target, t0, t1, kind)

        def meas(a, p, e, th, step, zc=None):
            ya, ye = a * th[7], e * th[9]
            if noise:
                n = unpack6(zc, dtype) if zc is not None else normals6(k0, k1, step, dtype)
                return (
                    a + sigma * n[0],
                    p + sigma * n[1],
                    e + sigma * n[2],
                    ya + sigma * n[3],
                    ye + sigma * n[4],
                )
            return a, p, e, ya, ye

        rLa, rJ, rLe = 1 / La, 1 / J, 1 / Le

        def g_of(a, p, e, ya, ye):
            ia, w, ie = a * rLa, p * rJ, e * rLe
            return VA * ya + VE * ye - (Ra * ia * ia + b * w * w + Re * ie * ie)

        def H(a, p, e):
            return 0.5 * (a * a * rLa + p * p * rJ + e * e * rLe)

        def draw(step):  # (here: the body's k1 is an RK4 stage, not the key)
            return packed6(k0, k1, step, dtype)

        def body(c, step):
            a, p, e, E, g0, h0, mx, zc = c
            t = (step - 1).astype(dtype) * dt
            th = params_at(t, nominal, coef)
            th_m = params_at(t + dt / 2, nominal, coef)
            th_e = params_at(t + dt, nominal, coef)
            k1 = f(a, p, e, th)
            k2 = f(a + dt / 2 * k1[0], p + dt / 2 * k1[1], e + dt / 2 * k1[2], th_m)
            k3 = f(a + dt / 2 * k2[0], p + dt / 2 * k2[1], e + dt / 2 * k2[2], th_m)
            k4 = f(a + dt * k3[0], p + dt * k3[1], e + dt * k3[2], th_e)
            a = a + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            p = p + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            e = e + dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            u32 = step.astype(jnp.uint32)
            am, pm, em, ya, ye = meas(a, p, e, th_e, u32, zc if use_carry else None)
            if use_carry:
                zc = draw(u32 + 1)
            g = g_of(am, pm, em, ya, ye)
            E = E + dt / 2 * (g0 + g)
            rd = E - (H(am, pm, em) - h0)
            return (a, p, e, E, g, h0, jnp.maximum(mx, jnp.abs(rd)), zc), None

        th0 = params_at(jnp.zeros((), dtype), nominal, coef)
        am, pm, em, ya, ye = meas(z, z, z, th0, jnp.uint32(0))
        zc = draw(jnp.uint32(1)) if use_carry else ()
        c0 = (z, z, z, z, g_of(am, pm, em, ya, ye), H(am, pm, em), z, zc)
        c, _ = jax.lax.scan(body, c0, jnp.arange(1, n_steps + 1, dtype=jnp.int32))
        return c[-2]

    P = jax.sharding.PartitionSpec
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("lanes",))
    lane = P("lanes")
    run = jax.jit(
        jax.shard_map(
            run_local, mesh=mesh, in_specs=(P(), *[lane] * 7, P()), out_specs=lane, check_vma=False
        )
    )
    return run


def workload(n: int, seed: int = 1):
    """Single-parameter abrupt/drift faults, ±5–50 %, onsets in [1, 8] s, 50 % healthy."""
    rng = np.random.default_rng(seed)
    healthy = rng.random(n) < 0.5
    idx = np.where(healthy, -1, rng.integers(0, 7, n))
    mag = rng.uniform(0.05, 0.5, n) * rng.choice([-1.0, 1.0], n)
    target = NOMINAL[np.maximum(idx, 0)] * (1 + mag)
    t0 = rng.uniform(1.0, 8.0, n)
    t1 = t0 + rng.uniform(0.2, 1.5, n)
    kind = rng.integers(0, 2, n)
    return idx, target, t0, t1, kind


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("n", type=int)
    ap.add_argument("--no-noise", action="store_true")
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--chunk", type=int, default=2048)
    a = ap.parse_args()
    dtype = jnp.float64 if a.float64 else jnp.float32
    run = make_kernel(int(round(T_END / DT)), not a.no_noise, dtype)
    idx, target, t0, t1, kind = workload(a.n)
    t_start = time.perf_counter()
    compile_s = None
    scores = []
    for lo in range(0, a.n, a.chunk):
        hi = min(lo + a.chunk, a.n)
        pad = a.chunk - (hi - lo)

        def sl(v, fill=0):
            return jnp.asarray(np.pad(v[lo:hi], (0, pad), constant_values=fill))

        lanes = np.arange(lo, lo + a.chunk, dtype=np.uint32)
        args = (
            jnp.asarray(NOMINAL, dtype),
            sl(idx, -1),
            sl(target).astype(dtype),
            sl(t0).astype(dtype),
            sl(t1).astype(dtype),
            sl(kind),
            jnp.asarray(lanes),
            jnp.asarray(lanes * np.uint32(2654435761)),
            jnp.asarray(1e-3, dtype),
        )
        t = time.perf_counter()
        scores.append(np.asarray(run(*args))[: hi - lo])
        if compile_s is None:
            compile_s = time.perf_counter() - t
    print(
        json.dumps(
            {
                "scenarios": a.n,
                "seconds": time.perf_counter() - t_start,
                "first_chunk_seconds": compile_s,
                "mean_score": float(np.mean(np.concatenate(scores))),
            }
        )
    )


if __name__ == "__main__":
    main()
