"""Fault identification: the faulty value and the onset of a candidate parameter fitted to the
measurements of a window, through the simulation's own plant.

**Model of the data.** An abrupt fault: the candidate θ steps from its nominal value to the
fitted value at the onset τ, on the sample grid. The window's plant is
:class:`~jfdi._plant.rk4.RK4Plant` (fixed-step RK4 with the simulation's substeps) on
:class:`~jfdi._plant.dynamics.Dynamics` with the fault's
:class:`~jfdi._scenario.faults.FaultProfile`, and the predicted channels come from
:class:`~jfdi._plant.measure.Sensors` (states, then port outputs y): pure JAX, so the
residuals are differentiable in the value and the initial state. The onset is an event
instant of the plant, as in a simulation: an onset between samples splits its step there, one
on a sample needs no split (a step ending on τ sees the value before, the next one the value
after: the RK4 side rule).

**Fit.** Unknowns y = (θ/θ_nom, x(t_s)/scale): the value and the window's initial state (so the
fit needs no model of what happened before the window). A sensor or actuator candidate
(``Window.channels``: a sensor's bias or gain, a source's gain or offset, through the plant's
channel-fault parts) has its size itself as the first unknown, starting from 0 (no fault).
Residuals (prediction − measurement) × weight per channel, weight = 1/σ̂ (σ̂ floored at 10⁻⁶ ×
the channel's RMS for noise-free data), so the cost Σ r² is in units of the noise.
Levenberg–Marquardt (:mod:`jfdi._identify.lm`, the one least-squares path), at most
``MAX_STEPS`` steps, stopping when a kept step moves the unknowns by less than 10⁻⁶
(relative) and the residuals by about 10⁻³ noise units (see :func:`small_move`), then one
Gauss–Newton step from the final Jacobian (kept if it lowers the cost), which also tells
whether the fit converged. Every evaluation (the start, each step, the Gauss–Newton step) is
one forward-mode pass through the plant giving the residuals, their Jacobian and the
prediction together: one copy of the window's scan in the compiled fit.

**Onset.** The cost is not smooth in τ: it is profiled on the samples of [lo, hi] — a grid of
``grid`` onsets fitted side by side (vmapped; one compiled call per candidate, so the program
does not depend on how many there are), then a grid over the best one's neighbours, down to
single samples (resolution dt). Each level starts from the previous level's best fit.

**Interval.** cov = (JᵀJ)⁻¹·σ̂², σ̂² = cost/(n − p) (n residuals, p unknowns); ci95 = value ±
1.96·sd.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._exported import persistent
from .._model.ph import AbstractPortHamiltonian
from .._plant.channel_faults import ActuatorFaultPart, SensorFaultPart
from .._plant.dynamics import Dynamics
from .._plant.measure import Sensors
from .._plant.rk4 import RK4Plant
from .._registry import TARGET_REGISTRY
from .._scenario.faults import ABRUPT, ChannelFaults, Faults
from . import lm

MAX_STEPS = 16  # Levenberg–Marquardt steps per fit
GRID = 16  # onsets fitted side by side per level
RTOL = ATOL = 1e-6
RESIDUAL_SLACK = 1e3  # the residuals' stopping tolerance, relative to the unknowns'
WEIGHT_FLOOR = 1e-6  # σ̂ floor, relative to the channel's RMS (noise-free data)
Z95 = 1.959963984540054
# Channel candidates' targets: their registry codes.
SENSOR, ACTUATOR = (TARGET_REGISTRY[t].code for t in ("sensor", "actuator"))


class Window(eqx.Module):
    """One fit window: the measured channels at its samples and what predicts them.

    - ``model``: the nominal model with its sources in window time (t = 0 at the window's
      first sample), e.g. :meth:`~jfdi._replay.inputs.RecordedInputs.shifted`.
    - ``meas``: (channel, sample) states then port outputs; ``weight``: (channel,) 1/σ̂;
      ``mask``: (sample,) 1 for samples that count, 0 for padding.
    - ``scale``: (state,) the initial state's unit in the unknowns.
    - ``dt``: the sample period; ``substeps``: RK4 steps per sample.
    - ``sensed``: the channels are a sensed model's detector readings (the plant's, noise-free)
      instead of states and outputs; ``x_start``: the initial state the fit starts from
      (default: the first measured state).
    - ``channels``: sensor and actuator candidates, one row each (target ``SENSOR`` or
      ``ACTUATOR``, the channel or source index, the :class:`~jfdi._scenario.faults.Mode`);
      candidate ``P + j`` (P parameters) is row j. ``None``: parameters only.
    """

    model: AbstractPortHamiltonian
    meas: Float[Array, "channel sample"]
    weight: Float[Array, " channel"]
    mask: Float[Array, " sample"]
    scale: Float[Array, " state"]
    dt: float = eqx.field(static=True)
    substeps: int = eqx.field(static=True, default=1)
    sensed: bool = eqx.field(static=True, default=False)
    x_start: Float[Array, " state"] | None = None
    channels: Int[Array, "candidate 3"] | None = None

    @property
    def n_samples(self) -> int:
        return self.meas.shape[-1]

    def unit_of(self, index) -> Float[Array, ""]:
        """The unit of candidate ``index``'s unknown: a parameter's nominal value (the
        unknown is θ/θ_nom), 1 for a sensor or actuator fault (its size itself)."""
        names = self.model.parameter_names
        units = [jnp.asarray(self.model.params[k], float) for k in names]
        if self.channels is not None:
            units += [jnp.ones((), float)] * self.channels.shape[0]
        return jnp.stack(units)[index]


def _channel_faults(w: Window, index, value, onset, target: int):
    """The one-slot :class:`ChannelFaults` of candidate ``index`` where it is a ``target``
    fault (inactive otherwise)."""
    p = len(w.model.parameter_names)
    row = w.channels[jnp.clip(index - p, 0, w.channels.shape[0] - 1)]
    dtype = jnp.result_type(float)
    return ChannelFaults(
        index=row[1:2],
        mode=row[2:3],
        kind=jnp.full((1,), ABRUPT),
        value=jnp.reshape(value, (1,)).astype(dtype),
        t0=jnp.reshape(onset, (1,)).astype(dtype),
        t1=jnp.reshape(onset, (1,)).astype(dtype),
        active=jnp.reshape((index >= p) & (row[0] == target), (1,)),
    )


# Jitted on its own: a plain function's every trace (the fit loop's shapes, then its body)
# walks the whole RK4 window again in Python; a jitted one is traced once per shape and the
# transforms reuse its program (benchmarks/README: the cold fit's trace with and without).
@eqx.filter_jit
def predict(w: Window, index: Int[Array, ""], value, onset, x0) -> Float[Array, "channel sample"]:
    """The channels the plant gives with candidate ``index`` (a parameter, or a sensor or
    actuator fault: ``Window.channels``) stepping to ``value`` at ``onset`` (window time, s)
    from the initial state ``x0`` (state,)."""
    model = w.model
    dtype = jnp.result_type(float)
    nominal = {k: jnp.asarray(v, dtype) for k, v in model.params.items()}
    p = len(model.parameter_names)
    faults = Faults(
        param=jnp.reshape(jnp.clip(index, 0, p - 1), (1,)),
        kind=jnp.full((1,), ABRUPT),
        value=jnp.reshape(value, (1,)).astype(dtype),
        t0=jnp.reshape(onset, (1,)).astype(dtype),
        t1=jnp.reshape(onset, (1,)).astype(dtype),
        active=jnp.reshape(index < p, (1,)),
    )
    actuator = sensor = None
    if w.channels is not None:  # static: a fit of parameters only carries no channel parts
        act = _channel_faults(w, index, value, onset, ACTUATOR)
        actuator = ActuatorFaultPart.of(act, model, dtype)
        n_channels = len(model.detector_names) if w.sensed else model.n_states + model.n_inputs
        sensor = SensorFaultPart.of(_channel_faults(w, index, value, onset, SENSOR), n_channels)
    dyn = Dynamics(model, faults.profile(nominal, model.parameter_names).at, dtype, actuator)
    n_steps = w.n_samples - 1
    dt = jnp.asarray(w.dt, dtype)
    # The onset is an event instant, as in the simulation: an onset between samples splits
    # its step there (one on a sample splits nothing).
    events = [jnp.asarray(onset, dtype)] + [jnp.asarray(e, dtype) for e in model.input_jump_times()]
    plant = RK4Plant(dyn, events, dt, (), w.substeps, n_steps, n_steps * w.dt)
    zeros = [jnp.zeros((), dtype)]
    key = jnp.zeros((2,), jnp.uint32)
    if w.sensed:
        d = zeros * len(model.detector_names)
        sensors = Sensors(dyn, [], [], key, dt, False, d, nominal, sensor)
    else:
        sx, sy = zeros * model.n_states, zeros * model.n_inputs
        sensors = Sensors(dyn, sx, sy, key, dt, False, faults=sensor)

    def channels(x, k):
        xk, yk, _, rk, _ = sensors.observe(x, k, [])
        return jnp.stack(rk if w.sensed else xk + yk)

    state, flags, _ = plant.init([x0[i] for i in range(model.n_states)])
    first = channels(plant.states(state), jnp.asarray(0, jnp.int32))

    def body(s, inp):
        k, flag = inp
        s = plant.step(s, k, flag)
        return s, channels(plant.states(s), k)

    ks = jnp.arange(1, n_steps + 1, dtype=jnp.int32)
    _, rest = jax.lax.scan(body, state, (ks, flags))
    return jnp.concatenate([first[None], rest]).T


def _weighted(w: Window, pred) -> Float[Array, " n"]:
    """The residual vector (prediction − measurement) × weight, zero at padding samples."""
    return jnp.where(w.mask[None, :] > 0, (pred - w.meas) * w.weight[:, None], 0.0).reshape(-1)


def _predicted(w: Window, index, onset, y) -> Float[Array, "channel sample"]:
    return predict(w, index, y[0] * w.unit_of(index), onset, y[1:] * w.scale)


def evaluate(w: Window, index, onset, y):
    """(residuals, their Jacobian (n, p), the predicted channels) at ``y``: the fit's one
    pass through the plant, forward mode, every column with the primal."""

    def f(v):
        pred = _predicted(w, index, onset, v)
        r = _weighted(w, pred)
        return r, (r, pred)

    jac, (r, pred) = jax.jacfwd(f, has_aux=True)(y)
    return r, jac, pred


def start(w: Window) -> Float[Array, " p"]:
    """Unknowns at the nominal value and the window's first measured state (``x_start``)."""
    if w.x_start is not None:
        return jnp.concatenate([jnp.ones((1,)), w.x_start / w.scale])
    n = w.model.n_states
    return jnp.concatenate([jnp.ones((1,)), w.meas[:n, 0] / w.scale])


def small_move(y, dy, r, dr) -> Array:
    """Per lane, whether a kept step is below the stopping tolerance: it moved every unknown
    by less than RTOL (relative) + ATOL, and the residuals by less than ``RESIDUAL_SLACK``
    × that tolerance in RMS (about 10⁻³ noise units). A test on every residual (optimistix's)
    at 10⁻⁶ is never met at the rounding floor: only the step budget would end the fit."""
    y_ok = jnp.max(jnp.abs(dy) / (ATOL + RTOL * jnp.abs(y)), axis=1) < 1
    f_rel = jnp.abs(dr) / (ATOL + RTOL * jnp.abs(r))
    return y_ok & (jnp.sqrt(jnp.mean(f_rel**2, axis=1)) < RESIDUAL_SLACK)


class Fit(eqx.Module):
    """One fit (or lanes of them, leading axis): the unknowns ``y``, ``cost``, their
    Gauss–Newton covariance ``cov``, ``converged`` (the final Gauss–Newton step was below 1 %
    of each unknown's sd, or 10⁻⁸ relative), the Levenberg–Marquardt ``steps`` tried and the
    predicted channels ``pred`` (channel, sample)."""

    y: Float[Array, "*lane p"]
    cost: Float[Array, " *lane"]
    cov: Float[Array, "*lane p p"]
    converged: Array
    steps: Array
    pred: Float[Array, "*lane channel sample"]


STEPPING, POLISH, DONE = 0, 1, 2  # a lane's phase in the fit's loop


class _Loop(eqx.Module):
    """The fit loop's state (lanes first): the current point's unknowns, residuals,
    Jacobian and prediction, the damping, the steps tried, each lane's phase and the last
    Gauss–Newton step (the polish's)."""

    s: Array
    y: Array
    r: Array
    jac: Array
    pred: Array
    lam: Array
    steps: Array
    phase: Array
    gn: Array


def _fit_loop(w: Window, index, onset, y0, max_steps: int) -> _Loop:
    """Iteration 0 evaluates the start ``y0``; then Levenberg–Marquardt steps until a kept
    step is small (:func:`small_move`) or ``max_steps`` were tried; then one Gauss–Newton
    step from the final Jacobian, kept if it lowers the cost. Every iteration is the one
    pass of :func:`evaluate` (one copy of the plant's scan in the program)."""
    batch = jax.vmap(evaluate, in_axes=(None, 0, 0, 0))

    def body(c: _Loop) -> _Loop:
        first = c.s == 0
        stepping = c.phase == STEPPING
        delta = lm.damped_step(c.jac, c.r, jnp.where(stepping, c.lam, 0.0))
        trial = jnp.where(first, y0, c.y + delta)
        r, jac, pred = batch(w, index, onset, trial)
        ok = first | (lm.accepted(c.r, r, jac) & (c.phase != DONE))
        tried = stepping & ~first
        steps = c.steps + tried.astype(jnp.int32)
        stop = ok & small_move(trial, trial - c.y, r, r - c.r)
        polish = tried & (stop | (steps >= max_steps))
        phase = jnp.where(polish, POLISH, jnp.where(c.phase == POLISH, DONE, c.phase))
        return _Loop(
            c.s + 1,
            lm.where(ok, trial, c.y),
            lm.where(ok, r, c.r),
            lm.where(ok, jac, c.jac),
            lm.where(ok, pred, c.pred),
            jnp.where(tried, lm.damping(ok, c.lam), c.lam),
            steps,
            phase,
            lm.where(c.phase == POLISH, delta, c.gn),
        )

    n_lanes, p = y0.shape
    r, jac, pred = jax.eval_shape(batch, w, index, onset, y0)
    zeros = [jnp.zeros(a.shape, a.dtype) for a in (r, jac, pred)]
    c = _Loop(
        jnp.zeros((), jnp.int32),
        y0,
        *zeros,
        jnp.full((n_lanes,), lm.LAMBDA0, y0.dtype),
        jnp.zeros((n_lanes,), jnp.int32),
        jnp.full((n_lanes,), STEPPING, jnp.int32),
        jnp.zeros_like(y0),
    )
    return jax.lax.while_loop(lambda c: (c.s == 0) | jnp.any(c.phase != DONE), body, c)


# Traced once per model and window shape across processes (jfdi._exported): the trace of
# the solver's loop through the window's RK4 steps is most of a warm `jfdi detect`.
@persistent
def fit_lanes(w: Window, index, onset, y0, max_steps: int = MAX_STEPS) -> Fit:
    """Fits side by side: ``index``, ``onset`` (lane,) and starts ``y0`` (lane, p), each
    Levenberg–Marquardt for at most ``max_steps`` steps, then one Gauss–Newton step
    (:func:`_fit_loop`); the covariance cov = (JᵀJ)⁻¹·σ̂² at the final point."""
    c = _fit_loop(w, index, onset, y0, max_steps)
    cost = jnp.sum(c.r**2, axis=1)
    ata = jnp.einsum("lri,lrj->lij", c.jac, c.jac)
    n = jnp.sum(w.mask) * w.meas.shape[0]
    cov = jnp.linalg.inv(ata) * (cost / jnp.maximum(n - y0.shape[1], 1))[:, None, None]
    sd = jnp.sqrt(jnp.abs(jnp.diagonal(cov, axis1=1, axis2=2)))
    converged = jnp.all(jnp.abs(c.gn) <= 1e-2 * sd + 1e-8 * (1 + jnp.abs(c.y)), axis=1)
    return Fit(c.y, cost, cov, converged, c.steps, c.pred)


def _grid(lo: int, hi: int, g: int) -> np.ndarray:
    """``g`` sample indices spread over [lo, hi] (all of them when they fit), padded by
    repeating the last."""
    if hi - lo + 1 <= g:
        pts = np.arange(lo, hi + 1)
    else:
        pts = np.unique(np.round(np.linspace(lo, hi, g)).astype(int))
    return np.concatenate([pts, np.full(g - pts.size, pts[-1])]).astype(int)


@dataclasses.dataclass(frozen=True)
class Profile:
    """The best fit of one candidate: parameter ``index``, onset sample ``onset`` (window),
    its :class:`Fit` (numpy, one lane) and how many onsets were tried."""

    index: int
    onset: int
    fit: Fit
    tried: int


def profile(
    w: Window, indices, lo: int, hi: int, *, grid: int = GRID, max_steps: int = MAX_STEPS
) -> list[Profile]:
    """Each candidate's best onset on the samples lo..hi (window indices) and its fit,
    best (lowest cost) first."""
    indices = [int(i) for i in indices]
    c = len(indices)
    ranges = [(lo, hi)] * c
    y_best = np.tile(np.asarray(start(w)), (c, 1))
    y_best[np.asarray(indices) >= len(w.model.parameter_names), 0] = 0.0  # no fault: size 0
    best: list = [None] * c
    tried = [set() for _ in range(c)]
    done = [False] * c
    while not all(done):
        pts = np.stack([_grid(a, b, grid) for a, b in ranges])  # (cand, grid)
        # One candidate per call (``grid`` lanes): one compiled program whatever the number
        # of candidates; the lanes are independent, so the fits are those of one batch.
        per = [
            fit_lanes(
                w,
                jnp.full((grid,), indices[k]),
                jnp.asarray(pts[k] * w.dt),
                jnp.asarray(np.repeat(y_best[k : k + 1], grid, axis=0)),
                max_steps,
            )
            for k in range(c)
        ]
        fits = jax.tree.map(lambda *a: np.stack([np.asarray(v) for v in a]), *per)
        costs = np.where(np.isfinite(fits.cost), fits.cost, np.inf)
        for k in range(c):
            a, b = ranges[k]
            tried[k].update(pts[k].tolist())
            j = int(np.argmin(costs[k]))
            if best[k] is None or costs[k, j] <= best[k][1].cost:
                best[k] = (int(pts[k, j]), jax.tree.map(lambda v, k=k, j=j: v[k, j], fits))
            y_best[k] = best[k][1].y
            if b - a + 1 <= grid:
                done[k] = True
                continue
            step = math.ceil((b - a) / (grid - 1))
            ranges[k] = (max(lo, best[k][0] - step), min(hi, best[k][0] + step))
    out = [Profile(i, best[k][0], best[k][1], len(tried[k])) for k, i in enumerate(indices)]
    return sorted(out, key=lambda p: (not math.isfinite(p.fit.cost), p.fit.cost))
