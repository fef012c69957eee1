"""Online statistics of a residual sample stream, each with its first threshold crossing (the
alarm), in the lane layout (every array batch-shaped; elementwise over the lanes), so that
they can run inside the time loop:

- ``"max"``: the running max |r_k| (the paper's score);
- ``"mean"``: the moving mean m_k = (1/w)·Σ_{j=k−w+1}^{k} r_j over the last w samples (the
  window in samples; defined from k = w − 1, the first full window), score max_k |m_k|;
- ``"cusum"``: the two-sided CUSUM of r/s (s: the healthy spread, from calibration),
  g⁺_k = max(0, g⁺_{k−1} + r_k/s − drift), g⁻_k = max(0, g⁻_{k−1} − r_k/s − drift),
  g^±_{−1} = 0; score max_k max(g⁺_k, g⁻_k);
- ``"directed"``: the one-sided CUSUM of a log-likelihood ratio stream ℓ_k (Lorden's rule:
  the optimal detector of a known change at an unknown time), S_k = max(0, S_{k−1} + ℓ_k),
  S_{−1} = 0; score max_k S_k. Its stream is the family's (:mod:`jfdi._detect.families`:
  the designed fault's expected increment against the residual's).

Each is a Module with ``init(batch, dtype)``, ``step(state, r, k)`` (sample ``k`` of the
stream, at time k·dt, fed in order from k = 0) and ``value(state)`` (the running score); the
alarm is the first sample time whose statistic exceeds ``threshold`` (NaN: none yet), the
rule of :class:`~jfdi._detect.monitor.Monitor` for |R_d|.

The moving mean is exact, not a block or exponential average: it keeps the window's last w
samples in a ring buffer (w × batch), and the running window sum is replaced by the exact
sum of the block of w samples that ends there every w samples, so that rounding accumulates
over one window at most. Measured against the O(1) block mean (benchmarks/README.md) the
buffer costs little: one row read and written per sample, in place.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import _x64  # noqa: F401
from .._registry import STATISTIC_REGISTRY, STATISTICS, statistic_builder


def _first(alarm, hit, t):
    """``alarm`` with ``t`` where a lane crosses for the first time."""
    return jnp.where(jnp.isnan(alarm) & hit, t, alarm)


class StatisticState(eqx.Module):
    """What every statistic carries: the score so far and the alarm (NaN: none yet)."""

    score: Float[Array, " *batch"]
    alarm: Float[Array, " *batch"]


class AbstractStatistic(eqx.Module):
    """A statistic of one residual stream (see the module docstring).

    - ``threshold``: alarm when the statistic exceeds it (``inf``: never).
    - ``dt``: the sample period (the alarm's time is k·dt).
    """

    threshold: Float[Array, ""]
    dt: Float[Array, ""]

    def _start(self, batch, dtype) -> StatisticState:
        return StatisticState(jnp.zeros(batch, dtype), jnp.full(batch, jnp.nan, dtype))

    def _reduce(self, state: StatisticState, stat, k) -> StatisticState:
        t = k * self.dt
        return StatisticState(
            jnp.maximum(state.score, stat), _first(state.alarm, stat > self.threshold, t)
        )

    @abc.abstractmethod
    def init(self, batch, dtype):
        """The state before the first sample (``batch``: the lanes' shape)."""

    @abc.abstractmethod
    def step(self, state, r, k):
        """The state with sample ``k`` (int32 scalar) of value ``r`` (batch-shaped)."""

    def value(self, state):
        """The running score."""
        return state.base.score

    def alarm(self, state):
        """The first time the statistic exceeded the threshold (NaN: not yet)."""
        return state.base.alarm


class MaxState(eqx.Module):
    base: StatisticState


class MaxAbs(AbstractStatistic):
    """``"max"``: max |r|."""

    def init(self, batch, dtype) -> MaxState:
        return MaxState(self._start(batch, dtype))

    def step(self, state: MaxState, r, k) -> MaxState:
        return MaxState(self._reduce(state.base, jnp.abs(r), k))


class MeanState(eqx.Module):
    base: StatisticState
    ring: Float[Array, " window *batch"]  # the last w samples; sample k at row k mod w
    due: Float[Array, " *batch"]  # the row the next sample overwrites (leaves the window)
    total: Float[Array, " *batch"]  # Σ of the last w samples (fewer before the first w)
    block: Float[Array, " *batch"]  # Σ since the last multiple of w


class MovingMean(AbstractStatistic):
    """``"mean"``: the moving mean over the last ``window`` samples, max |·| (module
    docstring)."""

    window: int = eqx.field(static=True)

    def init(self, batch, dtype) -> MeanState:
        zeros = jnp.zeros(batch, dtype)
        ring = jnp.zeros((self.window, *batch), dtype)
        return MeanState(self._start(batch, dtype), ring, zeros, zeros, zeros)

    def step(self, state: MeanState, r, k) -> MeanState:
        w = self.window
        slot = k % w
        # Write, then read the row due next: a read of the old buffer before the write
        # makes XLA copy the whole buffer every sample (measured 40× slower at w = 100).
        ring = jax.lax.dynamic_update_index_in_dim(state.ring, r, slot, 0)
        due = jax.lax.dynamic_index_in_dim(ring, (k + 1) % w, keepdims=False)
        block = jnp.where(slot == 0, r, state.block + r)
        # At a block's last sample the window is that block: its own sum, exactly.
        total = jnp.where(slot == w - 1, block, state.total + (r - state.due))
        stat = jnp.where(k >= w - 1, jnp.abs(total) / w, 0.0)
        return MeanState(self._reduce(state.base, stat, k), ring, due, total, block)


class CusumState(eqx.Module):
    base: StatisticState
    up: Float[Array, " *batch"]  # g⁺
    down: Float[Array, " *batch"]  # g⁻


class Cusum(AbstractStatistic):
    """``"cusum"``: the two-sided CUSUM of r/``scale`` with ``drift`` (module docstring).

    - ``scale``: the healthy spread s (a scalar or per lane; > 0).
    - ``drift``: subtracted per sample (≥ 0), in units of s.
    """

    scale: Float[Array, " *batch"]
    drift: Float[Array, ""]

    def init(self, batch, dtype) -> CusumState:
        zeros = jnp.zeros(batch, dtype)
        return CusumState(self._start(batch, dtype), zeros, zeros)

    def step(self, state: CusumState, r, k) -> CusumState:
        z = r / self.scale
        up = jnp.maximum(0.0, state.up + z - self.drift)
        down = jnp.maximum(0.0, state.down - z - self.drift)
        return CusumState(self._reduce(state.base, jnp.maximum(up, down), k), up, down)


class DirectedState(eqx.Module):
    base: StatisticState
    sum: Float[Array, " *batch"]  # S


class Directed(AbstractStatistic):
    """``"directed"``: the one-sided CUSUM of a log-likelihood ratio stream (module
    docstring)."""

    def init(self, batch, dtype) -> DirectedState:
        return DirectedState(self._start(batch, dtype), jnp.zeros(batch, dtype))

    def step(self, state: DirectedState, r, k) -> DirectedState:
        s = jnp.maximum(0.0, state.sum + r)
        return DirectedState(self._reduce(state.base, s, k), s)


def make_statistic(
    name: str, threshold, dt: float, *, window=None, scale=1.0, drift=0.0, dtype="float64"
) -> AbstractStatistic:
    """The statistic ``name`` (one of :data:`STATISTICS`), with the settings that
    :func:`jfdi._validate.statistic_settings` checks.

    - ``threshold``: its alarm threshold; ``dt``: the sample period (s).
    - ``window``: the moving mean's window (s), round(window/dt) samples (at least 1).
    - ``scale``, ``drift``: CUSUM's healthy spread (scalar or per lane) and drift.
    """
    if name not in STATISTIC_REGISTRY:
        raise ValueError(f"unknown statistic {name!r} (one of {', '.join(STATISTICS)})")
    if STATISTIC_REGISTRY[name].window and window is None:
        raise ValueError(f"the {name} statistic needs a window")
    samples = None if window is None else max(1, int(round(window / dt)))
    thr, dt_ = jnp.asarray(threshold, dtype), jnp.asarray(dt, dtype)
    scale, drift = jnp.asarray(scale, dtype), jnp.asarray(drift, dtype)
    return statistic_builder(name)(thr, dt_, samples, scale, drift)


# Each statistic's builder (its registry entry names it): (threshold, dt, window in samples or
# None, CUSUM's scale, drift) as arrays of the loop's dtype.


def max_part(thr, dt, window, scale, drift) -> MaxAbs:
    return MaxAbs(thr, dt)


def mean_part(thr, dt, window, scale, drift) -> MovingMean:
    return MovingMean(thr, dt, window)


def cusum_part(thr, dt, window, scale, drift) -> Cusum:
    return Cusum(thr, dt, scale, drift)


def directed_part(thr, dt, window, scale, drift) -> Directed:
    return Directed(thr, dt)


def run_statistic(stat: AbstractStatistic, r):
    """``(score, alarm)`` of ``stat`` over a whole stream ``r`` (samples first, then the
    lanes): a ``lax.scan`` of :meth:`~AbstractStatistic.step` from k = 0 (tests, offline
    use)."""
    r = jnp.asarray(r)
    ks = jnp.arange(r.shape[0], dtype=jnp.int32)
    state0 = stat.init(r.shape[1:], r.dtype)
    out, _ = jax.lax.scan(lambda s, a: (stat.step(s, a[1], a[0]), None), state0, (ks, r))
    return stat.value(out), stat.alarm(out)
