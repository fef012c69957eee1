"""Host data placed on the device without a program. Outside a trace JAX runs
``jnp.asarray``, ``jnp.zeros``, ``jnp.stack`` and arithmetic on arrays as small XLA programs,
one per shape and dtype, each traced, lowered and compiled (or loaded from the cache): a run
that builds its model, scenarios and detector that way pays for dozens of them. The helpers
here compute with numpy and place the result (``jax.device_put``); they take host values or
concrete arrays, never tracers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _x64  # noqa: F401  (float means float64, as jnp.asarray's under x64)


def device_array(x, dtype=None) -> jax.Array:
    """``jnp.asarray(x, dtype)`` of a host value, the same dtype and weak type (a Python
    number without ``dtype`` stays weakly typed), with no program run."""
    if dtype is None and isinstance(x, (bool, int, float, complex)):
        return jax.device_put(x)
    return jax.device_put(np.asarray(x, dtype))


def device_stack(arrays, axis: int = 0) -> jax.Array:
    """``jnp.stack(arrays, axis)`` of concrete arrays, with no program run where none is
    weakly typed (numpy has no weak type to keep: those are stacked by JAX)."""
    arrays = list(arrays)
    if any(getattr(a, "weak_type", False) or isinstance(a, (int, float)) for a in arrays):
        return jnp.stack(arrays, axis=axis)
    return jax.device_put(np.stack([np.asarray(a) for a in arrays], axis=axis))
