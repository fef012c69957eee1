"""Source signals u(t) of a model, as array leaves (so studies can batch them)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import _x64  # noqa: F401


class Sources(eqx.Module):
    """The sources' signals. ``kinds`` is static (one of ``constant``, ``step``, ``sine`` per
    source); the numbers are arrays of shape (input,)."""

    kinds: tuple[str, ...] = eqx.field(static=True)
    value: Float[Array, " input"]
    before: Float[Array, " input"]
    at: Float[Array, " input"]
    amplitude: Float[Array, " input"]
    frequency: Float[Array, " input"]
    phase: Float[Array, " input"]

    def __call__(self, t: Float[Array, ""], t_side=None) -> Float[Array, " input"]:
        """u(t). Steps switch at ``t_side >= at`` (default ``t``), so that an integration
        step ending exactly on a jump sees its own side's value."""
        ts = t if t_side is None else t_side
        out = []
        for i, kind in enumerate(self.kinds):
            if kind == "constant":
                out.append(self.value[i] + 0 * t)
            elif kind == "step":
                out.append(jnp.where(ts >= self.at[i], self.value[i], self.before[i]))
            else:
                w = 2 * jnp.pi * self.frequency[i]
                out.append(self.value[i] + self.amplitude[i] * jnp.sin(w * t + self.phase[i]))
        if not out:
            return jnp.zeros((0,), self.value.dtype)
        return jnp.stack(out)

    def jump_times(self) -> list[Float[Array, ""]]:
        """Instants where a source jumps (step sources); integration steps onto them."""
        return [self.at[i] for i, k in enumerate(self.kinds) if k == "step"]
