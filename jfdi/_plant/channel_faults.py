"""Sensor and actuator faults as small parts of the plant stage: :class:`SensorFaultPart`
changes the measured channels in the measurement step, :class:`ActuatorFaultPart` the
inputs the plant integrates (the commanded inputs the detector reads stay nominal). Either
is ``None`` in a scenario without such faults, so that the loop is the parametric one."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._scenario.faults import ChannelFaults, Mode


class SensorFaultPart(eqx.Module):
    """Sensor faults on ``n`` measured channels. Per channel, in order: the reading times
    1 + Σ gain·s(t); its noise σ·z times 1 + Σ noise·s(t); plus Σ bias·s(t); and, from a
    stuck fault's onset on, the value it had at the onset (carried by the loop: ``held``)."""

    faults: ChannelFaults
    n: int = eqx.field(static=True)

    def apply(self, true: list, noise: list | None, t, held: list | None):
        """``(readings, held)`` at time ``t``: ``true`` the fault-free noise-free channels,
        ``noise`` their σ·z terms (``None``: noise-free), ``held`` each channel's value at its
        stuck fault's onset so far (``None``: the first sample)."""
        f = self.faults
        out, new_held = [], []
        for i in range(self.n):
            gain = bias = extra = 0.0
            stuck_on = jnp.zeros_like(f.active[0])
            t0 = jnp.zeros_like(f.t0[0])
            for j in range(f.n):
                s = f.switch(j, t)
                gain = gain + jnp.where(f.hits(j, i, Mode.GAIN), f.value[j] * s, 0.0)
                bias = bias + jnp.where(f.hits(j, i, Mode.BIAS), f.value[j] * s, 0.0)
                extra = extra + jnp.where(f.hits(j, i, Mode.NOISE), f.value[j] * s, 0.0)
                hit = f.hits(j, i, Mode.STUCK)
                t0 = jnp.where(hit, f.t0[j], t0)
                stuck_on = stuck_on | hit
            r = true[i] if noise is None else true[i] + noise[i] * (1 + extra)
            r = r * (1 + gain) + bias
            # The held value follows the reading up to the onset, then stays.
            h = r if held is None else jnp.where(t <= t0, r, held[i])
            new_held.append(h)
            out.append(jnp.where(stuck_on & (t >= t0), h, r))
        return out, new_held


class ActuatorFaultPart(eqx.Module):
    """Actuator faults on the sources: u·(1 + Σ gain·s(t)) + Σ offset·s(t), and from a stuck
    fault's onset on the source's value at the onset (``frozen``, from its signal)."""

    faults: ChannelFaults
    frozen: list  # per source: u(t0) of its stuck fault (lanes; 0 where none)
    n: int = eqx.field(static=True)

    @classmethod
    def of(cls, faults: ChannelFaults, model, dtype) -> ActuatorFaultPart:
        frozen = []
        for k in range(model.n_inputs):
            v = jnp.zeros_like(faults.value[0])
            for j in range(faults.n):
                u0 = model.inputs(faults.t0[j]).astype(dtype)[k]
                v = jnp.where(faults.hits(j, k, Mode.STUCK), u0, v)
            frozen.append(v)
        return cls(faults, frozen, model.n_inputs)

    def apply(self, u: list, t, t_side=None) -> list:
        """The inputs the plant gets at ``t`` (jumps at ``t_side``) from the nominal ``u``."""
        f = self.faults
        ts = t if t_side is None else t_side
        out = []
        for k in range(self.n):
            gain = offset = 0.0
            stuck = jnp.zeros(jnp.shape(f.active[0]), bool)
            for j in range(f.n):
                s = f.switch(j, t, t_side)
                gain = gain + jnp.where(f.hits(j, k, Mode.GAIN), f.value[j] * s, 0.0)
                offset = offset + jnp.where(f.hits(j, k, Mode.OFFSET), f.value[j] * s, 0.0)
                stuck = stuck | (f.hits(j, k, Mode.STUCK) & (ts >= f.t0[j]))
            out.append(jnp.where(stuck, self.frozen[k], u[k] * (1 + gain) + offset))
        return out
