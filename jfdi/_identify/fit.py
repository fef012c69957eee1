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
``optimistix.least_squares`` with ``LevenbergMarquardt``, at most ``MAX_STEPS`` steps, stopping
when an accepted step moves the unknowns by less than 10⁻⁶ (relative) and the residuals by
about 10⁻³ noise units (see :func:`_step_norm`), then one Gauss–Newton step from the final
Jacobian (kept if it lowers the cost), which also tells whether the fit converged. The
residuals' derivative is their forward-mode Jacobian, materialised in one batched pass through
the plant.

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
import optimistix as optx
from jaxtyping import Array, Float, Int

from .._exported import persistent
from .._model.ph import AbstractPortHamiltonian
from .._plant.channel_faults import ActuatorFaultPart, SensorFaultPart
from .._plant.dynamics import Dynamics
from .._plant.measure import Sensors
from .._plant.rk4 import RK4Plant
from .._registry import TARGET_REGISTRY
from .._scenario.faults import ABRUPT, ChannelFaults, Faults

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


# Jitted on its own: the fit calls it at five places (the solver's residuals, their
# linearisation, the solver's loop, the polish's Jacobian and prediction), and each call of a
# plain function traces the whole RK4 window again in Python; a jitted one is traced once per
# shape and the others transform its stored program.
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


def _residuals(y, args) -> Float[Array, " n"]:
    w, index, onset = args
    value = y[0] * w.unit_of(index)
    pred = predict(w, index, value, onset, y[1:] * w.scale)
    r = jnp.where(w.mask[None, :] > 0, (pred - w.meas) * w.weight[:, None], 0.0)
    return r.reshape(-1)


@jax.custom_jvp
def residuals(y, args) -> Float[Array, " n"]:
    """The weighted residual vector of unknowns ``y`` (θ/θ_nom, x₀/scale); ``args`` =
    (window, parameter index, onset).

    Its derivative is the forward-mode Jacobian, materialised (p columns in one pass through
    the plant): the solver's linearisation then costs one batched simulation, not a stored
    primal pass and a separate tangent pass per column."""
    return _residuals(y, args)


@residuals.defjvp
def _residuals_jvp(primals, tangents):
    y, args = primals
    dy, _ = tangents
    jac, r = jax.jacfwd(lambda v: (_residuals(v, args),) * 2, has_aux=True)(y)
    return r, jac @ dy


def cost(y, w: Window, index, onset) -> Float[Array, ""]:
    """Σ r² of :func:`residuals` (differentiable: the fit's objective)."""
    return jnp.sum(residuals(y, (w, index, onset)) ** 2)


def start(w: Window) -> Float[Array, " p"]:
    """Unknowns at the nominal value and the window's first measured state (``x_start``)."""
    if w.x_start is not None:
        return jnp.concatenate([jnp.ones((1,)), w.x_start / w.scale])
    n = w.model.n_states
    return jnp.concatenate([jnp.ones((1,)), w.meas[:n, 0] / w.scale])


def _step_norm(p: int):
    """The solver's norm: the max norm on the unknowns (p entries) and the RMS on the
    residuals, the latter over ``RESIDUAL_SLACK`` × the tolerance: a fit stops when an
    accepted step moves the unknowns by less than RTOL (relative) + ATOL and the residuals
    by about 10⁻³ noise units (RMS). optimistix's own test asks every residual to move by
    less than 10⁻⁶, which at the rounding floor only the step budget ends (each further
    step is rejected)."""

    def norm(x):
        if jnp.size(x) == p:
            return optx.max_norm(x)
        return optx.rms_norm(x) / RESIDUAL_SLACK

    return norm


class Fit(eqx.Module):
    """One fit (or lanes of them, leading axis): the unknowns ``y``, ``cost``, their
    Gauss–Newton covariance ``cov``, ``converged`` (the final Gauss–Newton step was below 1 %
    of each unknown's sd, or 10⁻⁸ relative), the solver's ``steps`` and the predicted
    channels ``pred`` (channel, sample)."""

    y: Float[Array, "*lane p"]
    cost: Float[Array, " *lane"]
    cov: Float[Array, "*lane p p"]
    converged: Array
    steps: Array
    pred: Float[Array, "*lane channel sample"]


def polish(w: Window, index, onset, y):
    """From ``y``: one Gauss–Newton step (kept if it lowers the cost), the covariance and
    the prediction there, as a :class:`Fit` (``steps`` 0)."""
    args = (w, index, onset)
    jac, r = jax.jacfwd(lambda v: (residuals(v, args),) * 2, has_aux=True)(y)
    jtj = jac.T @ jac
    step = -jnp.linalg.solve(jtj, jac.T @ r)
    c1, c2 = jnp.sum(r**2), cost(y + step, *args)
    better = jnp.isfinite(c2) & (c2 < c1)
    y_out, c_out = jnp.where(better, y + step, y), jnp.where(better, c2, c1)
    n = jnp.sum(w.mask) * w.meas.shape[0]
    cov = jnp.linalg.inv(jtj) * (c_out / jnp.maximum(n - y.shape[0], 1))
    sd = jnp.sqrt(jnp.abs(jnp.diag(cov)))
    converged = jnp.all(jnp.abs(step) <= 1e-2 * sd + 1e-8 * (1 + jnp.abs(y)))
    pred = predict(w, index, y_out[0] * w.unit_of(index), onset, y_out[1:] * w.scale)
    return Fit(y_out, c_out, cov, converged, jnp.zeros((), jnp.int32), pred)


def _fit(w: Window, index, onset, y0, max_steps: int) -> Fit:
    solver = optx.LevenbergMarquardt(rtol=RTOL, atol=ATOL, norm=_step_norm(y0.shape[0]))
    sol = optx.least_squares(
        residuals, solver, y0, args=(w, index, onset), max_steps=max_steps, throw=False
    )
    y = jnp.where(jnp.all(jnp.isfinite(sol.value)), sol.value, y0)
    out = polish(w, index, onset, y)
    return eqx.tree_at(lambda f: f.steps, out, sol.stats["num_steps"])


# Traced once per model and window shape across processes (jfdi._exported): the trace of
# the solver's loop through the window's RK4 steps is most of a warm `jfdi detect`.
@persistent
def fit_lanes(w: Window, index, onset, y0, max_steps: int = MAX_STEPS) -> Fit:
    """Fits side by side: ``index``, ``onset`` (lane,) and starts ``y0`` (lane, p), each
    Levenberg–Marquardt for at most ``max_steps`` steps, then :func:`polish`."""
    return jax.vmap(lambda i, o, y: _fit(w, i, o, y, max_steps))(index, onset, y0)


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
