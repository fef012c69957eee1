"""The residual statistics' cost in a time loop (jfdi._detect.statistics), and the variants
the moving mean was chosen against: a 2 048-lane float32 ``lax.scan`` of 10 000 samples whose
body is a cheap 3-state linear recurrence (a stand-in for the plant) feeding one statistic;
the minimum of ``--runs`` after compile, reported as ns per lane and sample over the bare
loop. Run pinned to one core: ``taskset -c 1 python benchmarks/statistics.py``.

Variants: ``block`` (the mean of consecutive blocks of w samples, scored at block ends: O(1)
state, but a decimated moving mean), ``ema`` (an exponential average, not a window mean),
``ring-read-first`` (the exact moving mean reading the leaving sample from the ring buffer
before writing the new one: XLA:CPU then copies the whole buffer every sample).
"""

from __future__ import annotations

import argparse
import time

import jfdi

jfdi.use_cpu_flags()

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jfdi._detect.statistics import Cusum, MaxAbs, MovingMean, StatisticState  # noqa: E402


class _Carry(eqx.Module):
    base: StatisticState
    a: jax.Array
    b: jax.Array | None = None


class Block(MaxAbs):
    window: int = eqx.field(static=True)

    def init(self, batch, dtype):
        return _Carry(self._start(batch, dtype), jnp.zeros(batch, dtype))

    def step(self, state, r, k):
        slot = k % self.window
        block = jnp.where(slot == 0, r, state.a + r)
        stat = jnp.where(slot == self.window - 1, jnp.abs(block) / self.window, 0.0)
        return _Carry(self._reduce(state.base, stat, k), block)


class Ema(MaxAbs):
    alpha: float

    def init(self, batch, dtype):
        return _Carry(self._start(batch, dtype), jnp.zeros(batch, dtype))

    def step(self, state, r, k):
        m = state.a + self.alpha * (r - state.a)
        return _Carry(self._reduce(state.base, jnp.abs(m), k), m)


class RingReadFirst(MaxAbs):
    window: int = eqx.field(static=True)

    def init(self, batch, dtype):
        z = jnp.zeros(batch, dtype)
        return _Carry(self._start(batch, dtype), jnp.zeros((self.window, *batch), dtype), z)

    def step(self, state, r, k):
        slot = k % self.window
        old = jax.lax.dynamic_index_in_dim(state.a, slot, keepdims=False)
        ring = jax.lax.dynamic_update_index_in_dim(state.a, r, slot, 0)
        total = state.b + (r - old)
        stat = jnp.where(k >= self.window - 1, jnp.abs(total) / self.window, 0.0)
        return _Carry(self._reduce(state.base, stat, k), ring, total)


def loop(stat, lanes: int, n: int, dtype):
    @jax.jit
    def run(x0):
        def body(c, k):
            x, s = c
            x = [
                x[0] * 0.999 + 0.01 * x[1],
                x[1] * 0.998 - 0.01 * x[0] + 0.001,
                x[2] * 0.99 + 0.001 * x[0],
            ]
            if stat is not None:
                s = stat.step(s, x[0] - x[2], k)
            return (x, s), None

        s0 = None if stat is None else stat.init((lanes,), dtype)
        (x, s), _ = jax.lax.scan(body, ([x0] * 3, s0), jnp.arange(n, dtype=jnp.int32))
        return x[0] if stat is None else stat.value(s) + x[0]

    return run


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=2048)
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    dtype = jnp.float32
    thr, dt = jnp.asarray(jnp.inf, dtype), jnp.asarray(1e-3, dtype)
    variants = {"bare loop": None, "max": MaxAbs(thr, dt)}
    variants["cusum"] = Cusum(thr, dt, jnp.asarray(1.0, dtype), jnp.asarray(0.5, dtype))
    variants["ema"] = Ema(thr, dt, 0.01)
    for w in (100, 1000):
        variants[f"block, w = {w}"] = Block(thr, dt, w)
        variants[f"mean, w = {w}"] = MovingMean(thr, dt, w)
    variants["ring-read-first, w = 100"] = RingReadFirst(thr, dt, 100)
    x0 = jnp.linspace(0, 1, args.lanes, dtype=dtype)
    fns = {k: loop(v, args.lanes, args.samples, dtype) for k, v in variants.items()}
    for f in fns.values():
        f(x0).block_until_ready()
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(args.runs):
        for k, f in fns.items():
            t = time.perf_counter()
            f(x0).block_until_ready()
            best[k] = min(best[k], time.perf_counter() - t)
    per = args.lanes * args.samples
    for k, v in best.items():
        extra = (v - best["bare loop"]) / per * 1e9
        print(f"{k:26s} {v * 1e3:9.2f} ms  {extra:8.3f} ns/lane/sample")


if __name__ == "__main__":
    main()
