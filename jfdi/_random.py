"""Counter-based Gaussian noise, elementwise over lanes.

Each sample's noise is a pure function of (scenario key, sample index, channel), so a scenario
gets the same noise whatever batch or chunk it runs in, and the generator runs on
states-major ``(channel, batch)`` arrays without ``vmap``. The bits come from Threefry-2x32
(20 rounds, the generator behind ``jax.random``), the normals from Box–Muller on 32-bit
uniforms (tails are exact to about 6.6σ), the sine taken from the cosine.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, UInt32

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


def scenario_keys(seed: int, index) -> UInt32[Array, " 2 *batch"]:
    """Per-scenario keys from a study seed and scenario indices (any integer array)."""
    idx = jnp.asarray(index, jnp.uint32)
    s0 = np.uint32(seed & 0xFFFFFFFF)
    s1 = np.uint32((seed >> 32) & 0xFFFFFFFF)
    a, b = threefry2x32(s0, s1, idx, jnp.full_like(idx, 0x5EED))
    return jnp.stack([a, b])


def normal_lanes(key, step, n: int, dtype) -> list:
    """``n`` standard normals (a list of batch-shaped arrays) for sample ``step`` of each
    lane's key ``(2, *batch)``."""
    step = jnp.asarray(step, jnp.uint32)
    out = []
    for j in range((n + 1) // 2):
        b0, b1 = threefry2x32(key[0], key[1], step, np.uint32(j))
        scale = 2.0**-32
        u1 = (b0.astype(dtype) + 0.5) * scale
        u2 = (b1.astype(dtype) + 0.5) * scale
        rad = jnp.sqrt(-2.0 * jnp.log(u1))
        # cos(2πu₂) and sin(2πu₂) from one cosine: |sin| = sqrt(1 − cos²), sign from u₂ < ½.
        c = jnp.cos((2 * np.pi) * u2)
        sn = jnp.sqrt(jnp.maximum(1.0 - c * c, 0.0))
        out += [rad * c, rad * jnp.where(u2 < 0.5, sn, -sn)]
    return out[:n]
