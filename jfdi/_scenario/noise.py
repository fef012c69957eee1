"""Counter-based Gaussian noise, elementwise over lanes.

Each sample's noise is a pure function of (scenario key, sample index, channel), so a scenario
gets the same noise whatever batch or chunk it runs in, and the generator runs on
states-major ``(channel, batch)`` arrays without ``vmap``. The bits come from Threefry-2x32
(20 rounds, the generator behind ``jax.random``), the normals from Box–Muller on 32-bit
uniforms (tails are exact to about 6.6σ), its sine and cosine from short polynomials, which
cost far less than ``jnp.sin``/``jnp.cos`` on XLA:CPU (measured: benchmarks/README.md).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, UInt32

from .pack import pack_pairs, unpack_pairs

_ROT = ((13, 15, 26, 6), (17, 29, 16, 24))


def _rotl(x, r):
    return (x << np.uint32(r)) | (x >> np.uint32(32 - r))


def threefry2x32(k0, k1, c0, c1):
    """Threefry-2x32, 20 rounds, elementwise on uint32 arrays (broadcasting)."""
    k0 = jnp.asarray(k0, jnp.uint32)
    k1 = jnp.asarray(k1, jnp.uint32)
    k2 = k0 ^ k1 ^ np.uint32(0x1BD11BDA)
    ks = (k0, k1, k2)
    x0 = jnp.asarray(c0, jnp.uint32) + k0
    x1 = jnp.asarray(c1, jnp.uint32) + k1
    for i in range(5):
        for r in _ROT[i % 2]:
            x0 = x0 + x1
            x1 = _rotl(x1, r) ^ x0
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def _sincos_2pi(u, dtype):
    """(sin 2πu, cos 2πu) for u in [0, 1]: the quadrant from round(4u), then Taylor
    polynomials on |θ| ≤ π/4, long enough for the dtype (error ≤ 1e-7 in float32, ≤ 1e-16 in
    float64)."""
    n = 5 if jnp.dtype(dtype) == jnp.float32 else 9
    q = jnp.round(4 * u)
    th = (2 * np.pi) * (u - 0.25 * q)
    t2 = th * th
    s = c = 0.0
    for k in reversed(range(n)):  # Horner in θ²
        s = (-1) ** k / math.factorial(2 * k + 1) + t2 * s
        c = (-1) ** k / math.factorial(2 * k) + t2 * c
    s = th * s
    quad = q.astype(jnp.int32) & 3
    sin = jnp.where(quad == 0, s, jnp.where(quad == 1, c, jnp.where(quad == 2, -s, -c)))
    cos = jnp.where(quad == 0, c, jnp.where(quad == 1, -s, jnp.where(quad == 2, -c, s)))
    return sin, cos


def scenario_keys(seed: int, index) -> UInt32[Array, " 2 *batch"]:
    """Per-scenario keys from a study seed and scenario indices (any integer array)."""
    idx = np.asarray(index).astype(np.uint32)  # on the host: no program before _keys
    s0 = np.uint32(seed & 0xFFFFFFFF)
    s1 = np.uint32((seed >> 32) & 0xFFFFFFFF)
    return _keys(s0, s1, idx)


@jax.jit
def _keys(s0, s1, idx):
    # Compiled once per shape: run op by op, the hash costs the host time on every chunk.
    a, b = threefry2x32(s0, s1, idx, jnp.full_like(idx, 0x5EED))
    return jnp.stack([a, b])


def normal_lanes(key, step, n: int, dtype, stream: int = 0) -> list:
    """``n`` standard normals (a list of batch-shaped arrays) for sample ``step`` of each
    lane's key ``(2, *batch)``; the counter pairs (step, stream + j) for j < ⌈n/2⌉ (another
    ``stream``: independent normals)."""
    step = jnp.asarray(step, jnp.uint32)
    out = []
    for j in range((n + 1) // 2):
        b0, b1 = threefry2x32(key[0], key[1], step, np.uint32(stream + j))
        scale = 2.0**-32
        u1 = (b0.astype(dtype) + 0.5) * scale
        u2 = (b1.astype(dtype) + 0.5) * scale
        rad = jnp.sqrt(-2.0 * jnp.log(u1))
        sn, c = _sincos_2pi(u2, dtype)
        out += [rad * c, rad * sn]
    return out[:n]


def packed_normals(key, step, n: int, dtype) -> list:
    """:func:`normal_lanes` as loop state: in float32, each hash's two normals packed into
    one uint64 (see ``_pack``), so that the hash and transform of a pair run once (as separate
    arrays, XLA:CPU computes each normal in its own loop, repeating its pair's hash and
    transform). Read them back with :func:`unpack_normals`."""
    return pack_pairs(normal_lanes(key, step, n, dtype), dtype)


def unpack_normals(z: list, n: int, dtype) -> list:
    """The ``n`` normals of :func:`packed_normals`."""
    return unpack_pairs(z, dtype)[:n]
