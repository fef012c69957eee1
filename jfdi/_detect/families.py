"""Residual families as detectors, side by side in one time loop: ``energy`` (R_d), ``state``
(the state residuals r_i) and ``arr`` (a sensed model's ARRs), each reduced by its own
statistic (:mod:`jfdi._detect.statistics`: ``max``, ``mean``, ``cusum``).

A family is a list of residual streams (components: R_d alone, one per state, one per ARR).
Every residual here is in integral form (R_d an energy balance, r_i and the ARRs integrals
since their last restart), so the statistics read two different streams:

- ``max`` reads the residual r itself (the paper's max |R_d|);
- ``mean`` and ``cusum`` read its increments Δr_k = r_k − r_{k−1} (the per-sample balance
  error, nearly independent from sample to sample, as CUSUM assumes): the moving mean of
  Δr is the residual over the last ``window`` seconds (a sliding window instead of the
  restart window), and the CUSUM of Δr accumulates a persistent mismatch while measurement
  noise, which only enters r as the difference of two readings, telescopes. At a restart the
  increment is taken from zero (the restarted integral), so no restart reads as a jump.

Each component's stream is divided by its healthy spread s_i (``scale``: the RMS of that
stream over the calibration's healthy runs; 1 for the energy family's max, whose threshold
stays in joules as the paper's), and the family's alarm is the first time any component's
statistic exceeds the family's threshold; its score is the largest component statistic. The
normalisation makes one family's components comparable (a current and a speed residual), so
one threshold per family meets a false-alarm target. Every component also accumulates Σ of
its stream squared: the calibration's measure of the healthy spread (the same compiled loop
calibrates and runs a study).

``directed`` (the ARR family) is designed for one fault, a parameter θ changed by δ =
θ·magnitude: with the increment's sensitivity Δs_k = ∂Δr_k/∂θ (the ARR evaluated on fused
readings, :mod:`jfdi._residuals.sensitivity`), the fault adds −δ·Δs_k to an increment of
healthy spread σ (the residual holds the nominal θ on data that obey θ + δ: to first order
r(θ) = r(θ + δ) − δ·s = −δ·s), and the stream is the log-likelihood ratio of that change,
ℓ_k = u_k·y_k − u_k²/2 with y_k = Δr_k/σ and u_k = −δ·Δs_k/σ (white Gaussian increments),
reduced by a one-sided CUSUM (:class:`~jfdi._detect.statistics.Directed`).
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._host import device_array
from .._registry import FAMILIES, REGISTRY, STATISTIC_REGISTRY, STATISTICS
from .._residuals.quadrature import restarting
from .._validate import DEFAULT_DRIFT
from .statistics import AbstractStatistic, make_statistic


@dataclasses.dataclass(frozen=True)
class FamilySettings:
    """A study's ``[detector.FAMILY]``: ``statistic`` (one of :data:`STATISTICS`), ``window``
    (s, the moving mean's), ``drift`` (CUSUM's, in healthy spreads per sample) and
    ``threshold`` (``"auto"``: calibrated; the energy family's is ``[detector] threshold``)
    and ``spread`` (each residual's healthy spread s_i; ``None``: measured by the
    calibration); ``"directed"``: the fault it is designed for, ``parameter`` with the
    relative size ``magnitude``; ``options``: its part's settings (registry ``options``),
    ``((key, σ per state or one σ), ...)`` in key order."""

    statistic: str = "max"
    window: float | None = None
    drift: float = DEFAULT_DRIFT
    threshold: float | str = "auto"
    spread: tuple[float, ...] | None = None
    parameter: str | None = None
    magnitude: float | None = None
    options: tuple = ()

    def __post_init__(self):
        if self.statistic not in STATISTICS:
            raise ValueError(f"unknown statistic {self.statistic!r}")

    def normalised(self, family: str) -> bool:
        """Whether the family's components are divided by their healthy spread."""
        return not (REGISTRY[family].joules and self.statistic == "max")

    @property
    def increments(self) -> bool:
        """Whether the statistic reads the residual's increments (module docstring)."""
        return STATISTIC_REGISTRY[self.statistic].increments

    def units(self, family: str) -> str:
        """What the family's score and threshold measure (summary text)."""
        r = REGISTRY[family].symbol
        stat = STATISTIC_REGISTRY[self.statistic]
        if stat.designed:
            return stat.text.format(r=r, parameter=self.parameter, magnitude=self.magnitude) + (
                " (nats)"
            )
        text = stat.text.format(r=r if not self.normalised(family) else f"{r}/s")
        return text + (" (J)" if not self.normalised(family) else " (s: healthy spread)")


def part_options(settings: dict) -> tuple:
    """``Detector.options`` of families' settings ({family: :class:`FamilySettings`}): those
    that give part settings, ``((family, ((key, σ array), ...)), ...)``."""
    return tuple(
        (n, tuple((k, device_array(v)) for k, v in f.options))
        for n, f in settings.items()
        if f.options
    )


class FamilyState(eqx.Module):
    """A family's carried state: each component's statistic state, Σ of its stream squared
    and (increments) the residual at the previous sample."""

    stats: list
    sumsq: list
    prev: list
    prev_reg: list = dataclasses.field(default_factory=list)  # directed: Δs's previous s


class FamilyMonitor(eqx.Module):
    """One family's statistics (one per component) in the loop (lane layout).

    - ``name``: the family; ``stats``: one statistic per component, on its stream / ``scale_i``.
    - ``scale``: the components' healthy spreads (1: not normalised).
    - ``increments``: the stream is Δr (else r); ``restart``, ``lag``: the residuals restart
      every ``restart`` samples (0: never), and the sample ``lag`` after a restart sample is
      the first of the new integral (0 for the state residuals, 1 for the ARRs).
    - ``design``: ``directed``'s designed change δ (``None``: another statistic).
    """

    name: str = eqx.field(static=True)
    stats: list
    scale: list
    increments: bool = eqx.field(static=True, default=False)
    # An int (static) or an integer array (data: records of any length, one program).
    restart: int | Array = 0
    lag: int = eqx.field(static=True, default=0)
    design: Float[Array, ""] | None = None

    def init(self, batch, dtype) -> FamilyState:
        zeros = jnp.zeros(batch, dtype)
        n = len(self.stats)
        reg = [zeros] * n if self.design is not None else []
        return FamilyState(
            [s.init(batch, dtype) for s in self.stats], [zeros] * n, [zeros] * n, reg
        )

    def _increments(self, values: list, prev: list, k) -> list:
        """Δ of each component from its previous value (from zero after a restart)."""
        fresh = restarting(k, self.restart, self.lag)
        if fresh is not False:
            prev = [jnp.where(fresh, 0.0, p) for p in prev]
        return [v - p for v, p in zip(values, prev, strict=True)]

    def step(self, state: FamilyState, values: list, k, regressors=None) -> FamilyState:
        """``state`` with sample ``k`` of the components' residuals ``values`` (lanes) and,
        for ``directed``, their sensitivities ``regressors`` to the designed parameter."""
        stream = self._increments(values, state.prev, k) if self.increments else list(values)
        y = [v / sc for v, sc in zip(stream, self.scale, strict=True)]
        prev_reg = state.prev_reg
        if self.design is not None:
            ds = self._increments(regressors, state.prev_reg, k)
            u = [-self.design * d / sc for d, sc in zip(ds, self.scale, strict=True)]
            y = [ui * yi - 0.5 * ui * ui for ui, yi in zip(u, y, strict=True)]
            prev_reg = list(regressors)
        stats = [st.step(s, v, k) for st, s, v in zip(self.stats, state.stats, y, strict=True)]
        sumsq = [q + v * v for q, v in zip(state.sumsq, stream, strict=True)]
        prev = list(values) if self.increments else state.prev
        return FamilyState(stats, sumsq, prev, prev_reg)

    def peaks(self, state: FamilyState) -> list:
        """Each component's statistic (its score)."""
        return [st.value(s) for st, s in zip(self.stats, state.stats, strict=True)]

    def score(self, state: FamilyState, batch, dtype):
        """The family's score: the largest component statistic."""
        vals = self.peaks(state)
        return functools.reduce(jnp.maximum, vals) if vals else jnp.zeros(batch, dtype)

    def alarm(self, state: FamilyState, batch, dtype):
        """The family's alarm: the first crossing of any component (NaN: none)."""
        times = [st.alarm(s) for st, s in zip(self.stats, state.stats, strict=True)]
        return functools.reduce(jnp.fmin, times) if times else jnp.full(batch, jnp.nan, dtype)


class FamilyDetector(eqx.Module):
    """A family's detector settings for the loop (array leaves: one compile for every
    threshold and spread).

    - ``name``: one of :data:`~jfdi._registry.FAMILIES`; ``statistic``, ``window`` (samples).
    - ``threshold``: the family's (``inf``: no alarm, as while calibrating).
    - ``scale``: each component's healthy spread (ones where not normalised).
    - ``drift``: CUSUM's drift; ``design``: ``directed``'s designed change δ of
      ``parameter`` (``None`` for the other statistics).
    """

    name: str = eqx.field(static=True)
    statistic: str = eqx.field(static=True)
    window: int = eqx.field(static=True)
    threshold: Float[Array, ""]
    scale: Float[Array, " component"]
    drift: Float[Array, ""]
    design: Float[Array, ""] | None = None
    parameter: str | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.name not in FAMILIES:
            raise ValueError(f"unknown residual family {self.name!r}")
        if self.statistic not in STATISTICS:
            raise ValueError(f"unknown statistic {self.statistic!r}")
        if STATISTIC_REGISTRY[self.statistic].designed != (self.design is not None):
            raise ValueError("a directed statistic, and only it, has a designed change")

    def monitor(self, dt: float, dtype, restart: int = 0) -> FamilyMonitor:
        """The loop part: one statistic per component at the family's threshold (``dt``:
        the sample period, a Python float; ``restart``: the residuals' restart period in
        samples, 0 for R_d, which never restarts)."""
        n = self.scale.shape[0]
        window_s = self.window * dt if STATISTIC_REGISTRY[self.statistic].window else None
        stats: list[AbstractStatistic] = [
            make_statistic(
                self.statistic,
                self.threshold,
                dt,
                window=window_s,
                drift=self.drift,
                dtype=dtype,
            )
            for _ in range(n)
        ]
        scale = [jnp.asarray(self.scale[i], dtype) for i in range(n)]
        kind = REGISTRY[self.name]
        restart, lag = (restart if kind.restarts else 0), kind.lag
        if kind.white:  # each sample's value is its own increment (from zero every sample)
            restart, lag = 1, 0
        design = None if self.design is None else jnp.asarray(self.design, dtype)
        increments = STATISTIC_REGISTRY[self.statistic].increments
        return FamilyMonitor(self.name, stats, scale, increments, restart, lag, design)


def family_detector(
    name: str,
    settings: FamilySettings,
    threshold,
    scale,
    dt: float,
    dtype="float64",
    nominal: dict | None = None,
) -> FamilyDetector:
    """The :class:`FamilyDetector` of ``settings`` with ``threshold`` (``inf`` while
    calibrating) and component spreads ``scale`` (a sequence; ones where not normalised);
    ``nominal``: the model's parameters (``directed``: δ = θ·magnitude)."""
    stat = STATISTIC_REGISTRY[settings.statistic]
    window = max(1, int(round(settings.window / dt))) if stat.window else 0
    scale = device_array(scale if settings.normalised(name) else np.ones(len(scale)), dtype)
    design = None
    if stat.designed:
        if nominal is None or settings.parameter not in nominal:
            raise ValueError(f"a directed statistic needs the nominal {settings.parameter!r}")
        theta = np.asarray(nominal[settings.parameter], dtype)
        design = device_array(theta * np.asarray(settings.magnitude, dtype))
    return FamilyDetector(
        name,
        settings.statistic,
        window,
        device_array(threshold, dtype),
        scale,
        device_array(settings.drift, dtype),
        design,
        settings.parameter if design is not None else None,
    )


class FamilySummary(eqx.Module):
    """A family's per-scenario results: ``score``, ``alarm`` (NaN: none), each component's
    statistic (``peaks``: the max and moving mean scale with the residual, so a calibration
    normalises them afterwards) and Σ r² of each component (for the healthy spread)."""

    score: Float[Array, " *batch"]
    alarm: Float[Array, " *batch"]
    peaks: Float[Array, " component *batch"]
    sumsq: Float[Array, " component *batch"]


def run_family(detector: FamilyDetector, values, dt: float, restart: int = 0, regressors=None):
    """``(running score, alarm, peaks)`` of a family over a whole record: the loop's
    :class:`FamilyMonitor` fed sample by sample from k = 0 (``jfdi detect`` on recorded
    residuals; the same rule as the study kernel's, restarts and increments included).

    - ``detector``: the family's settings, threshold and spreads (:func:`family_detector`).
    - ``values``: the family's residuals, (sample, component).
    - ``dt``: the sample period (s); ``restart``: the residuals' restart period in samples.
    - ``regressors``: ``directed``'s sensitivities ∂r/∂θ, (sample, component).

    **Returns:** the family's score after each sample (sample,), its alarm (s, NaN: none)
    and each component's statistic (component,).
    """
    values = jnp.asarray(values)
    dtype = values.dtype
    monitor = detector.monitor(dt, dtype, restart)
    if (regressors is None) != (detector.design is None):
        raise ValueError("a directed statistic, and only it, reads regressors")
    regs = values if regressors is None else jnp.asarray(regressors, dtype)

    def body(state, item):
        k, v, s = item
        state = monitor.step(state, list(v), k, None if regressors is None else list(s))
        return state, monitor.score(state, (), dtype)

    ks = jnp.arange(values.shape[0], dtype=jnp.int32)
    final, running = jax.lax.scan(body, monitor.init((), dtype), (ks, values, regs))
    peaks = monitor.peaks(final)
    peaks = jnp.stack(peaks) if peaks else jnp.zeros((0,), dtype)
    return running, monitor.alarm(final, (), dtype), peaks
