"""Sensor and actuator faults as small parts of the plant stage: :class:`SensorFaultPart`
changes the measured channels in the measurement step, :class:`ActuatorFaultPart` the
inputs the plant integrates (the commanded inputs the detector reads stay nominal). Either
is ``None`` in a scenario without such faults, so that the loop is the parametric one.

Both are built once outside the time loop as per-lane coefficients (which slot hits which
channel in which mode, the reciprocal drift durations), so that a step costs one switch per
fault slot and a multiply-add per channel, mode and slot (a blend of 0/1 weights, not
selects: the loop body stays arithmetic)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._scenario.faults import ABRUPT, ChannelFaults, Mode


class Switches(eqx.Module):
    """Each fault slot's switch s_j(t): abrupt, a step at t0 (taken at ``t_side``); drift,
    the ramp (t − t0)/(t1 − t0) clipped to [0, 1]; 0 when inactive."""

    onset: list
    inv_duration: list
    w_abrupt: list
    w_drift: list

    @classmethod
    def of(cls, f: ChannelFaults) -> Switches:
        dtype = f.value.dtype
        onset, inv, wa, wd = [], [], [], []
        for j in range(f.n):
            onset.append(f.t0[j])
            inv.append(1 / jnp.where(f.t1[j] > f.t0[j], f.t1[j] - f.t0[j], 1.0))
            wa.append((f.active[j] & (f.kind[j] == ABRUPT)).astype(dtype))
            wd.append((f.active[j] & (f.kind[j] != ABRUPT)).astype(dtype))
        return cls(onset, inv, wa, wd)

    def at(self, t, t_side=None) -> list:
        ts = t if t_side is None else t_side
        out = []
        for t0, inv, wa, wd in zip(
            self.onset, self.inv_duration, self.w_abrupt, self.w_drift, strict=True
        ):
            ramp = jnp.clip((t - t0) * inv, 0.0, 1.0)
            out.append(wa * (ts >= t0).astype(wa.dtype) + wd * ramp)
        return out


def _coefficients(f: ChannelFaults, n: int, mode: Mode) -> list:
    """Per channel, per slot: the slot's value where it is an active ``mode`` fault of that
    channel, else 0 (lanes)."""
    return [[jnp.where(f.hits(j, i, mode), f.value[j], 0.0) for j in range(f.n)] for i in range(n)]


def _stuck(f: ChannelFaults, n: int):
    """Per channel: whether a stuck fault hits it, and its onset (lanes)."""
    on, t0 = [], []
    for i in range(n):
        hit, onset = jnp.zeros_like(f.active[0]), jnp.zeros_like(f.t0[0])
        for j in range(f.n):
            h = f.hits(j, i, Mode.STUCK)
            hit, onset = hit | h, jnp.where(h, f.t0[j], onset)
        on.append(hit)
        t0.append(onset)
    return on, t0


def _blend(coefs: list, s: list):
    out = 0.0
    for c, sj in zip(coefs, s, strict=True):
        out = out + c * sj
    return out


class SensorFaultPart(eqx.Module):
    """Sensor faults on ``n`` measured channels. Per channel, in order: the noise σ·z times
    1 + Σ noise·s(t); the reading times 1 + Σ gain·s(t); plus Σ bias·s(t); and, from a stuck
    fault's onset on, the value it had at the onset (carried by the loop: ``held``)."""

    switches: Switches
    gain: list
    bias: list
    noise: list
    stuck: list
    stuck_t0: list
    n: int = eqx.field(static=True)

    @classmethod
    def of(cls, faults: ChannelFaults, n: int) -> SensorFaultPart:
        on, t0 = _stuck(faults, n)
        return cls(
            Switches.of(faults),
            _coefficients(faults, n, Mode.GAIN),
            _coefficients(faults, n, Mode.BIAS),
            _coefficients(faults, n, Mode.NOISE),
            on,
            t0,
            n,
        )

    def apply(self, true: list, noise: list | None, t, held: list | None):
        """``(readings, held)`` at time ``t``: ``true`` the fault-free noise-free channels,
        ``noise`` their σ·z terms (``None``: noise-free), ``held`` each channel's value at its
        stuck fault's onset so far (``None``: the first sample)."""
        s = self.switches.at(t)
        out, new_held = [], []
        for i in range(self.n):
            r = true[i]
            if noise is not None:
                r = r + noise[i] * (1 + _blend(self.noise[i], s))
            r = r * (1 + _blend(self.gain[i], s)) + _blend(self.bias[i], s)
            t0 = self.stuck_t0[i]
            # The held value follows the reading up to the onset, then stays.
            h = r if held is None else jnp.where(t <= t0, r, held[i])
            new_held.append(h)
            out.append(jnp.where(self.stuck[i] & (t >= t0), h, r))
        return out, new_held


class ActuatorFaultPart(eqx.Module):
    """Actuator faults on the sources: u·(1 + Σ gain·s(t)) + Σ offset·s(t), and from a stuck
    fault's onset on the source's value at the onset (``frozen``, from its signal)."""

    switches: Switches
    gain: list
    offset: list
    stuck: list
    stuck_t0: list
    frozen: list  # per source: u(t0) of its stuck fault (lanes; 0 where none)
    n: int = eqx.field(static=True)

    @classmethod
    def of(cls, faults: ChannelFaults, model, dtype) -> ActuatorFaultPart:
        n = model.n_inputs
        frozen = []
        for k in range(n):
            v = jnp.zeros_like(faults.value[0])
            for j in range(faults.n):
                u0 = model.inputs(faults.t0[j]).astype(dtype)[k]
                v = jnp.where(faults.hits(j, k, Mode.STUCK), u0, v)
            frozen.append(v)
        on, t0 = _stuck(faults, n)
        return cls(
            Switches.of(faults),
            _coefficients(faults, n, Mode.GAIN),
            _coefficients(faults, n, Mode.OFFSET),
            on,
            t0,
            frozen,
            n,
        )

    def apply(self, u: list, t, t_side=None) -> list:
        """The inputs the plant gets at ``t`` (jumps at ``t_side``) from the nominal ``u``."""
        ts = t if t_side is None else t_side
        s = self.switches.at(t, t_side)
        out = []
        for k in range(self.n):
            v = u[k] * (1 + _blend(self.gain[k], s)) + _blend(self.offset[k], s)
            stuck = self.stuck[k] & (ts >= self.stuck_t0[k])
            out.append(jnp.where(stuck, self.frozen[k], v))
        return out
