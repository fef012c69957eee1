"""Source signals u(t) of a model, as array leaves (so studies can batch them)."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _x64  # noqa: F401


@dataclasses.dataclass(frozen=True)
class SquareWave:
    """A square wave's timing (static: its jumps shape the plant's event splits): high while
    frac(frequency·t + offset) < duty, with offset = phase/(2π) mod 1. It rises where
    frequency·t + offset is an integer n and falls at n + duty.

    - ``source``: the source's name (for messages).
    """

    frequency: float
    offset: float
    duty: float
    source: str = ""

    @classmethod
    def of(cls, frequency: float, phase: float, duty: float, source: str = "") -> SquareWave:
        return cls(float(frequency), float(phase / (2 * math.pi)) % 1.0, float(duty), source)

    def high(self, t):
        """Whether the wave is high at ``t`` (any array)."""
        q = self.frequency * t + self.offset
        return q - jnp.floor(q) < self.duty

    def next_edges(self, t):
        """(next rise, next fall) after ``t``: the first instants > t of each kind (to
        rounding)."""
        q = self.frequency * t + self.offset
        rise = (jnp.floor(q) + 1 - self.offset) / self.frequency
        fall = (jnp.floor(q - self.duty) + 1 + self.duty - self.offset) / self.frequency
        return rise, fall

    def times(self, t_end: float) -> np.ndarray:
        """Every jump in (0, t_end), sorted (numpy, float64)."""
        n = np.arange(math.floor(-self.offset), math.ceil(self.frequency * t_end) + 2)
        e = np.sort(np.concatenate([n, n + self.duty]) - self.offset) / self.frequency
        return e[(e > 0) & (e < t_end)]


class Sources(eqx.Module):
    """The sources' signals. ``kinds`` is static (one of ``constant``, ``step``, ``sine``,
    ``square`` per source); the numbers are arrays of shape (input,); ``square``: the timing
    of each square source, in order (its ``frequency`` and ``phase`` entries are not read)."""

    kinds: tuple[str, ...] = eqx.field(static=True)
    value: Float[Array, " input"]
    before: Float[Array, " input"]
    at: Float[Array, " input"]
    amplitude: Float[Array, " input"]
    frequency: Float[Array, " input"]
    phase: Float[Array, " input"]
    square: tuple[SquareWave, ...] = eqx.field(static=True, default=())

    def __call__(self, t: Float[Array, ""], t_side=None) -> Float[Array, " input"]:
        """u(t). Steps and square waves switch at ``t_side`` (default ``t``), so that an
        integration step ending exactly on a jump sees its own side's value."""
        ts = t if t_side is None else t_side
        out = []
        waves = iter(self.square)
        for i, kind in enumerate(self.kinds):
            if kind == "constant":
                out.append(self.value[i] + 0 * t)
            elif kind == "step":
                out.append(jnp.where(ts >= self.at[i], self.value[i], self.before[i]))
            elif kind == "square":
                a = self.amplitude[i]
                out.append(self.value[i] + jnp.where(next(waves).high(ts), a, -a))
            else:
                w = 2 * jnp.pi * self.frequency[i]
                out.append(self.value[i] + self.amplitude[i] * jnp.sin(w * t + self.phase[i]))
        if not out:
            return jnp.zeros((0,), self.value.dtype)
        # Jumps follow t_side, the others t: per-lane sides with a shared t differ in shape.
        return jnp.stack(jnp.broadcast_arrays(*out))

    def jump_times(self) -> list[Float[Array, ""]]:
        """Instants where a step source jumps; integration steps onto them (square waves'
        jumps, many and the same in every lane: :attr:`square`)."""
        return [self.at[i] for i, k in enumerate(self.kinds) if k == "step"]
