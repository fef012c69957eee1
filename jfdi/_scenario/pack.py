"""Loop state packed in pairs: two float32 arrays bit for bit in one uint64 array.

XLA:CPU compiles every fused loop with a single output, so two loop-state arrays computed
from a shared expression (the two normals of one hash) are two loops that each evaluate the
whole expression. Packed into one uint64, the pair is one loop and the shared part runs
once; the next iteration unpacks them (a shift and a bitcast each). Only float32 pairs pack
(and only with x64 on, for uint64); any other list is returned as it is.

It pays where the shared part is long and off the loop's critical path, as for the noise
(the hash and Box–Muller transform of a pair). It does not pay for the coupled plant states
after an RK4 step: the parameter reciprocals then fuse into the one loop's dependency chain
(measurements of both: benchmarks/README.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def packable(dtype) -> bool:
    return jnp.dtype(dtype) == jnp.float32 and bool(jax.config.jax_enable_x64)


def pack_pairs(vs: list, dtype) -> list:
    """Same-shape arrays ``vs`` of ``dtype`` as loop state: consecutive float32 pairs packed
    into one uint64 each (an odd last one stays as it is)."""
    vs = list(vs)
    if not packable(dtype) or len(vs) < 2:
        return vs
    u = [jax.lax.bitcast_convert_type(v, jnp.uint32).astype(jnp.uint64) for v in vs]
    out = [(a << np.uint64(32)) | b for a, b in zip(u[0::2], u[1::2], strict=False)]
    if len(vs) % 2:
        out.append(vs[-1])
    return out


def unpack_pairs(ws: list, dtype) -> list:
    """The arrays of :func:`pack_pairs`, in order."""
    ws = list(ws)
    if not packable(dtype):
        return ws
    out = []
    for w in ws:
        if w.dtype != jnp.uint64:
            out.append(w)
            continue
        for word in ((w >> np.uint64(32)).astype(jnp.uint32), w.astype(jnp.uint32)):
            out.append(jax.lax.bitcast_convert_type(word, jnp.float32))
    return out
