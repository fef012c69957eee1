"""Joint identification of an abrupt parametric fault on a short window: its value, its onset
(a continuous unknown) and the window's initial state, fitted together with a fixed budget
of Levenberg–Marquardt steps, one lane at a time (``jax.vmap`` runs lanes side by side).

**Prediction.** The window's samples t_i = (s + i)·dt, i < L, and the event instants (onsets,
the sources' jumps and square-wave edges), sorted, are the ends of the RK4 steps (each in
``substeps`` steps): the plant splits its step at an onset exactly so (the side rule: a step
ending on τ sees the value before it, the next one the value after). The state at t_i is
read at its place among the sorted ends, so the prediction is smooth in τ between samples
and continuous across them (τ is a step's end, not a branch), and its forward-mode
derivative in τ is the derivative of what the plant computes. The channels are the
simulation's :class:`~jfdi._plant.measure.Sensors` without noise (states then outputs, or a
sensed model's readings). A parameter the channels read directly (:func:`direct`, e.g. an
inductance in a measured current) jumps them at the first sample after τ: the cost then
jumps where τ crosses a sample, and τ is kept in one sample interval.

**Start** (:func:`start`). Near the nominal value a fault's effect is linear in its size, so
one forward pass gives a profile over candidate onsets: the residuals at the nominal value,
their derivatives in the initial state (neither depends on the onset) and in the value of a
fault at each candidate (a fault slot per candidate, at its nominal value: no effect, one
tangent column each). Each candidate's linear least-squares step predicts its cost; further
levels refine around the best, the last one at each sample interval.

**Fit** (:func:`fit`). Unknowns y = (u, (τ − t_0)/dt, x(t_0)/scale), the value θ_nom·u, or
θ_nom/u for a storage element's parameter (the model reads 1/θ there: the fit is then linear
in u). Each step solves (JᵀJ + λ·diag JᵀJ)δ = −Jᵀr, evaluates residuals and Jacobian at
y + δ in one forward pass and keeps the step if it lowers the cost (λ ÷ 3, else λ × 8). The
95 % interval is the value's marginal of cov = (JᵀJ)⁻¹·max(1, cost/(n − p)) at the final y,
J the Jacobian in every unknown, onset included: the residuals are in units of the channels'
known noise σ, so the reduced cost is about 1 when the model fits; larger values (a misfit)
widen the interval, smaller ones (chance) never narrow it. An unknown the window does not
inform (an onset pinned at its first sample: a fault that began before it, detected late)
is held fixed there (:func:`_covariance`).

**Steps.** Levenberg–Marquardt's (:mod:`jfdi._identify.lm`, the recorded-data fit's too; why
not optimistix's is written there). optimistix has no bounds either: the value's floor and
the onset's interval are a projection of each trial step here.
"""

from __future__ import annotations

import math
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._model.ph import AbstractPortHamiltonian
from .._plant.dynamics import Dynamics, rk4_step
from .._plant.measure import Sensors
from . import lm

Z95 = 1.959963984540054
MIN_CANDIDATES = 6  # onsets per profile level (at least)
COARSE = 10  # samples: a start this close is enough for an onset the fit moves freely
V_MIN = 1e-3  # the value's floor, relative to the nominal one (a fault keeps its sign)
# JᵀJ's correlation form: an eigenvalue below RCOND of the largest is rounding (a combination of
# unknowns the data do not inform); the value is estimable with less than ESTIMABLE of it there.
RCOND = 1e-13
ESTIMABLE = 1e-6


class Plan(eqx.Module):
    """What every lane's fit shares: the nominal ``model`` (its parameters are the
    detector's), the sample period, RK4 steps per sample, the window length ``length``
    (samples) and whether the channels are a sensed model's readings."""

    model: AbstractPortHamiltonian
    dt: float = eqx.field(static=True)
    substeps: int = eqx.field(static=True)
    length: int = eqx.field(static=True)
    sensed: bool = eqx.field(static=True, default=False)

    @property
    def dtype(self):
        return jnp.result_type(float)

    def nominal(self) -> dict:
        return {k: jnp.asarray(v, self.dtype) for k, v in self.model.params.items()}


class Lane(eqx.Module):
    """One lane's window: ``meas`` (channel, sample) the measured channels, ``weight``
    (channel,) 1/σ, ``start`` the window's first sample index, ``index`` the faulty
    parameter, ``x_init`` the state the fit starts from and ``scale`` its unit (state,),
    ``reciprocal``: the value's unknown is θ_nom/θ (a storage element's parameter);
    ``direct``: the channels read the parameter (:func:`direct`): they jump at the first
    sample after the onset, whose sample interval the start then settles and the fit keeps."""

    meas: Float[Array, "channel sample"]
    weight: Float[Array, " channel"]
    start: Int[Array, ""]
    index: Int[Array, ""]
    x_init: Float[Array, " state"]
    scale: Float[Array, " state"]
    reciprocal: Array
    direct: Array


def _switched(plan: Plan, index, deltas, onsets):
    """θ(t, side): the nominal parameters, parameter ``index`` changed by ``deltas[g]`` from
    each ``onsets[g]`` on (taken at ``side``, the RK4 side rule). One sum of switches and one
    one-hot blend per parameter: a fault profile's slot-by-parameter sum would cost G × P
    terms per stage time."""
    nominal = plan.nominal()
    names = plan.model.parameter_names
    dtype = plan.dtype
    hot = [(index == i).astype(dtype) for i in range(len(names))]

    def at(t, side=None):
        ts = t if side is None else side
        ts = jnp.asarray(ts)[..., None]
        s = jnp.sum(jnp.where(ts >= onsets, deltas, 0.0), axis=-1)
        return {k: nominal[k] + hot[i] * s for i, k in enumerate(names)}

    return at


def _square_edges(model, t0, span: float) -> list:
    """The square waves' jumps after ``t0`` (as many per wave as a span of ``span`` seconds
    can hold, those beyond it clipped to the window's end by the caller)."""
    out = []
    for w in model.input_square_waves():
        count = math.ceil(w.frequency * span) + 1
        for first in w.next_edges(t0):
            out += [first + k / w.frequency for k in range(count)]
    return out


def predict(plan: Plan, lane: Lane, values, onsets, x0) -> Float[Array, "channel sample"]:
    """The channels over ``lane``'s window from the state ``x0`` (state,) at its first sample,
    with abrupt faults of parameter ``lane.index`` to ``values`` (G,) at ``onsets`` (G,; s,
    clipped to the window: they split the steps)."""
    model, dtype, n_samples = plan.model, plan.dtype, plan.length
    t = (lane.start + jnp.arange(n_samples)) * jnp.asarray(plan.dt, dtype)
    lo, hi = t[0], t[-1]
    onsets = jnp.clip(onsets, lo, hi)
    nominal = plan.nominal()
    theta = jnp.stack([nominal[k] for k in model.parameter_names])[lane.index]
    events = [onsets[j] for j in range(onsets.shape[0])]
    events += [jnp.clip(jnp.asarray(e, dtype), lo, hi) for e in model.input_jump_times()]
    events += [jnp.clip(e, lo, hi) for e in _square_edges(model, lo, n_samples * plan.dt)]
    # An event on a sample sorts before it: the zero-length step from the event to the
    # sample then takes the value after the event (the side rule), so the derivative in τ
    # there is the one from the left, as between the samples.
    ev = jnp.stack(events)
    tie = jnp.concatenate([jnp.ones(n_samples, jnp.int32), jnp.zeros(ev.shape, jnp.int32)])
    ends, _ = jax.lax.sort((jnp.concatenate([t, ev]), tie), num_keys=2)
    pos = jnp.arange(n_samples) + sum((e <= t).astype(jnp.int32) for e in events)
    dyn = Dynamics(model, _switched(plan, lane.index, values - theta, onsets), dtype)

    def step(x, ab):
        a, b = ab
        if plan.substeps == 1:
            x = rk4_step(dyn, x, a, b)
        else:
            h = (b - a) / plan.substeps

            def sub(s, x):
                return rk4_step(dyn, x, a + s * h, a + (s + 1) * h)

            x = jax.lax.fori_loop(0, plan.substeps, sub, x)
        return x, jnp.stack(x)

    x0 = [x0[i] for i in range(model.n_states)]
    _, xs = jax.lax.scan(step, x0, (ends[:-1], ends[1:]))
    states = jnp.concatenate([jnp.stack(x0)[None], xs])[pos]  # (sample, state)
    zero = jnp.zeros((), dtype)
    key = jnp.zeros((2,), jnp.uint32)
    step_dt = jnp.asarray(plan.dt, dtype)
    if plan.sensed:
        d = [zero] * len(model.detector_names)
        sensors = Sensors(dyn, [], [], key, step_dt, False, d, plan.nominal())
    else:
        sensors = Sensors(
            dyn, [zero] * model.n_states, [zero] * model.n_inputs, key, step_dt, False
        )
    k = (lane.start + jnp.arange(n_samples)).astype(jnp.int32)
    xk, yk, _, rk, _ = sensors.observe([states[:, i] for i in range(model.n_states)], k, [])
    return jnp.stack(rk if plan.sensed else xk + yk)


def _weighted(plan: Plan, lane: Lane, values, onsets, x0):
    pred = predict(plan, lane, values, onsets, x0)
    return ((pred - lane.meas) * lane.weight[:, None]).reshape(-1)


def _jacobian(f, y):
    """(residuals, Jacobian) of ``f`` at ``y``: forward mode, every column in one pass."""
    jac, r = jax.jacfwd(lambda v: (f(v),) * 2, has_aux=True)(y)
    return r, jac


def direct(model, sensed: bool = False) -> tuple[bool, ...]:
    """Per parameter, whether the measured channels depend on it directly (at a fixed state:
    a storage element's value in an output or reading), so that an abrupt fault of it jumps
    them at the first sample after its onset (the onset's sample interval is in the data)."""
    x = [jnp.asarray(v, float) + 1.0 for v in model.x0]
    u = [v for v in model.inputs(jnp.asarray(0.0))]

    def channels(p):
        if sensed:
            rates = [jnp.asarray(v, float) for v in model.input_rates(jnp.asarray(0.0))]
            return jnp.stack([jnp.asarray(v, float) for v in model.detector_lanes(x, u, p, rates)])
        y = model.evaluate_lanes(x, None, p)[1]
        return jnp.stack(y) if y else jnp.zeros((0,))

    params = {k: jnp.asarray(v, float) for k, v in model.params.items()}
    jac = jax.jit(jax.jacfwd(channels))(params)  # compiled: op by op it takes seconds
    return tuple(bool(jnp.any(jac[k] != 0)) for k in model.parameter_names)


def _theta(plan: Plan, lane: Lane) -> Float[Array, ""]:
    """The nominal value of the lane's parameter."""
    nom = plan.nominal()
    return jnp.stack([nom[k] for k in plan.model.parameter_names])[lane.index]


def value_of(lane: Lane, theta, u):
    """The parameter's value at the unknown ``u``: θ_nom·u, or θ_nom/u for a storage
    element's parameter (``lane.reciprocal``: the model sees 1/θ, so the fit is linear in
    u there)."""
    return jnp.where(lane.reciprocal, theta / u, theta * u)


def _residuals(plan: Plan, lane: Lane, z, slots: int):
    """The weighted residuals at the unknowns z = (x(t_0)/scale, u per slot, onset per slot
    in samples from the window's start)."""
    n = plan.model.n_states
    dt = jnp.asarray(plan.dt, plan.dtype)
    values = value_of(lane, _theta(plan, lane), z[n : n + slots])
    onsets = lane.start * dt + z[n + slots :] * dt
    return _weighted(plan, lane, values, onsets, z[:n] * lane.scale)


def columns(plan: Plan, lane: Lane, z, dirs, slots: int):
    """(residuals, their derivatives along each row of ``dirs``) at ``z``: forward mode, the
    primal once and every direction in the same pass (R, T)."""

    def push(d):
        return jax.jvp(lambda v: _residuals(plan, lane, v, slots), (z,), (d,))

    r, cols = jax.vmap(push, out_axes=(None, 0))(dirs)
    return r, cols.T


def profile(r0, x, cols):
    """Each candidate's cost after the linear least-squares step in the initial state
    (columns ``x``, R × n) and its own value column (``cols``, R × G) from the residuals
    ``r0``: ``(costs (G,), steps (G, n + 1))``. One n × n solve: each candidate's column
    enters through the Schur complement of the state's block."""
    xtx = x.T @ x
    xtx = xtx + 1e-12 * jnp.diag(jnp.diag(xtx)) + 1e-300 * jnp.eye(x.shape[1])
    xtr, xtc = x.T @ r0, x.T @ cols  # (n,), (n, G)
    sol = jnp.linalg.solve(xtx, jnp.concatenate([xtr[:, None], xtc], axis=1))
    a_r, a_c = sol[:, 0], sol[:, 1:]  # (XᵀX)⁻¹Xᵀr₀, (XᵀX)⁻¹Xᵀc
    schur = jnp.sum(cols * cols, axis=0) - jnp.sum(xtc * a_c, axis=0)
    num = cols.T @ r0 - xtc.T @ a_r  # cᵀ(I − P)r₀
    dv = -num / schur
    dx = -(a_r[:, None] + a_c * dv[None, :])  # (n, G)
    cost = r0 @ r0 - xtr @ a_r - num**2 / schur
    cost = jnp.where(jnp.isfinite(cost) & (schur > 0), cost, jnp.inf)
    return cost, jnp.concatenate([dx.T, dv[:, None]], axis=1)


def slots(n_states: int) -> int:
    """Fault slots of the pass (and its tangent directions): a fit needs the value, the onset
    and the state (n + 2), a profile level at least ``MIN_CANDIDATES`` onsets."""
    return max(n_states + 2, MIN_CANDIDATES)


class Schedule(eqx.Module):
    """The start's candidates (static), for a search over ``span`` samples before its end:
    ``first``, the first profile's onsets (samples before the end, less half a sample:
    ``slots − n`` of them, the pass's other directions being the state's), then the refining
    ``levels`` (offsets around the previous best, padded to the slots; the last one's at the
    midpoints of the sample intervals around it, ``snap``), ``coarse`` of them enough for a
    parameter the channels do not read (its onset is then the fit's: within a few samples is
    enough), all of them for one they read (its sample interval must be right)."""

    first: tuple = eqx.field(static=True)
    offsets: tuple = eqx.field(static=True)
    snap: tuple = eqx.field(static=True)
    coarse: int = eqx.field(static=True)

    @classmethod
    def of(cls, span: int, n_states: int) -> Schedule:
        t = slots(n_states)
        g = t - n_states
        first = tuple(np.linspace(span, 0.5, g).tolist())
        gap = (span - 0.5) / (g - 1)
        levels, coarse = [], None
        while gap > 2:
            levels.append(tuple(np.linspace(-gap / 2, gap / 2, t).tolist()))
            gap /= t - 1
            if coarse is None and gap <= max(COARSE, span / 10):
                coarse = len(levels)
        m = math.ceil(gap / 2)
        levels.append(tuple(float(k) for k in range(-m, m + 1)))
        coarse = len(levels) - 1 if coarse is None else coarse
        rows = tuple(o + (o[-1],) * (t - len(o)) for o in levels)
        snap = tuple(i == len(rows) - 1 for i in range(len(rows)))
        return cls(first, rows, snap, coarse)


class Result(eqx.Module):
    """Fits (leading lane axis): the unknowns ``y`` (u, onset in samples from the fit
    window's ``start``, state/scale), ``cost`` (Σ r²), their covariance ``cov``, the steps
    ``accepted``, and the ``value``, its ``sd`` and the ``onset`` (s)."""

    y: Float[Array, "lane p"]
    cost: Float[Array, " lane"]
    cov: Float[Array, "lane p p"]
    accepted: Int[Array, " lane"]
    start: Int[Array, " lane"]
    value: Float[Array, " lane"]
    sd: Float[Array, " lane"]
    onset: Float[Array, " lane"]


class _Loop(eqx.Module):
    """What the stage loop carries (lanes first): the current window's lanes, the start's
    residuals at the nominal value and their state columns, its best candidate (predicted
    cost, onset in absolute samples, linear step), the current level's candidates, the fit's
    unknowns, residuals, Jacobian, damping and onset bounds, the trial unknowns and the
    steps accepted."""

    lane: Lane
    r0: Array
    x: Array
    cost0: Array
    onset0: Array
    step0: Array
    cands: Array
    y: Array
    r: Array
    jac: Array
    lam: Array
    bounds: Array
    trial: Array
    accepted: Array


class _Stages:
    """The stages of :func:`identify` for one batch: each ``prepare`` gives the pass's
    unknowns z and directions, each ``after`` takes its residuals and columns."""

    def __init__(self, plan: Plan, lanes: Lane, end, schedule: Schedule, second):
        self.plan, self.second, self.schedule = plan, second, schedule
        n = self.n = plan.model.n_states
        nl = self.nl = end.shape[0]
        t = self.t = slots(n)
        self.g1, self.p = t - n, n + 2
        width = n + 2 * t
        dtype = self.dtype = plan.dtype
        eye = jnp.eye(width, dtype=dtype)
        self.top = plan.length - 1.0
        self.rows = jnp.arange(nl)
        self.ones = jnp.ones((nl, t), dtype)
        self.park = jnp.full((nl, t), self.top, dtype)  # unused slots: nominal, at the end
        self.x_unit = lanes.x_init / lanes.scale
        first = end[:, None] - jnp.asarray(schedule.first, dtype)[None, :]
        self.first = jnp.clip(first, 0.0, self.top)
        self.first_dirs = eye[:t]  # the state's, then the first g1 slots' values
        self.value_dirs = eye[n : n + t]
        fit = [eye[n : n + 1], eye[n + t : n + t + 1], eye[:n]]  # u, onset, state
        self.fit_dirs = jnp.concatenate(fit + [jnp.zeros((t - self.p, width), dtype)])
        self.offsets = jnp.asarray(schedule.offsets, dtype)
        self.snap = jnp.asarray(schedule.snap, bool)

    def z_fit(self, y):  # slot 0 the fault, the others parked
        ones, park = self.ones[:, 1:], self.park[:, 1:]
        return jnp.concatenate([y[:, 2:], y[:, :1], ones, y[:, 1:2], park], axis=1)

    def start(self, s, c: _Loop):
        rel = jnp.concatenate([self.first, self.park[:, self.g1 :]], axis=1)
        return c, jnp.concatenate([self.x_unit, self.ones, rel], axis=1), self.first_dirs

    def refine(self, s, c: _Loop):
        level = jnp.clip(s - 1, 0, self.offsets.shape[0] - 1)
        off = self.offsets[level][None, :]
        on = c.onset0[:, None]
        cands = jnp.where(self.snap[level], jnp.floor(on) + 0.5 + off, on + off)
        start = c.lane.start[:, None]
        cands = jnp.clip(cands, start, start + self.top)
        z = jnp.concatenate([self.x_unit, self.ones, cands - start], axis=1)
        return eqx.tree_at(lambda v: v.cands, c, cands), z, self.value_dirs

    def switch(self, s, c: _Loop):
        fit = self.second(c.onset0)
        rel = c.onset0 - fit.start
        k = jnp.floor(rel)
        kept = jnp.stack([k + 1e-6, k + 1.0], axis=1)
        free = jnp.broadcast_to(jnp.asarray([0.0, self.top], self.dtype), kept.shape)
        bounds = jnp.where(fit.direct[:, None], kept, free)
        u0 = jnp.maximum(1.0 + c.step0[:, self.n], V_MIN)
        y0 = jnp.concatenate([u0[:, None], rel[:, None], fit.x_init / fit.scale], axis=1)
        c = eqx.tree_at(lambda v: (v.lane, v.bounds, v.trial), c, (fit, bounds, y0))
        return c, self.z_fit(y0), self.fit_dirs

    def step(self, s, c: _Loop):
        y1 = c.y + lm.damped_step(c.jac, c.r, c.lam)
        u = jnp.maximum(y1[:, :1], V_MIN)
        tau = jnp.clip(y1[:, 1:2], c.bounds[:, :1], c.bounds[:, 1:])
        y1 = jnp.concatenate([u, tau, y1[:, 2:]], axis=1)
        return eqx.tree_at(lambda v: v.trial, c, y1), self.z_fit(y1), self.fit_dirs

    def _best(self, c: _Loop, costs, d, cands):
        rows = self.rows
        j = jnp.argmin(costs, axis=1)
        better = costs[rows, j] < c.cost0
        return eqx.tree_at(
            lambda v: (v.cost0, v.onset0, v.step0),
            c,
            (
                jnp.where(better, costs[rows, j], c.cost0),
                jnp.where(better, cands[rows, j], c.onset0),
                lm.where(better, d[rows, j], c.step0),
            ),
        )

    def after_start(self, c: _Loop, r, cols):
        x = cols[:, :, : self.n]
        c = eqx.tree_at(lambda v: (v.r0, v.x), c, (r, x))
        costs, d = jax.vmap(profile)(r, x, cols[:, :, self.n : self.n + self.g1])
        return self._best(c, costs, d, c.lane.start[:, None] + self.first)

    def after_refine(self, c: _Loop, r, cols):
        costs, d = jax.vmap(profile)(c.r0, c.x, cols)
        return self._best(c, costs, d, c.cands)

    def after_switch(self, c: _Loop, r, cols):
        return eqx.tree_at(lambda v: (v.y, v.r, v.jac), c, (c.trial, r, cols[:, :, : self.p]))

    def after_step(self, c: _Loop, r, cols):
        jac = cols[:, :, : self.p]
        ok = lm.accepted(c.r, r, jac)
        return eqx.tree_at(
            lambda v: (v.y, v.r, v.jac, v.lam, v.accepted),
            c,
            (
                lm.where(ok, c.trial, c.y),
                lm.where(ok, r, c.r),
                lm.where(ok, jac, c.jac),
                lm.damping(ok, c.lam),
                c.accepted + ok.astype(jnp.int32),
            ),
        )

    def initial(self, lanes: Lane) -> _Loop:
        nl, n, t, p = self.nl, self.n, self.t, self.p
        n_res = lanes.meas.shape[1] * lanes.meas.shape[2]
        zeros = partial(jnp.zeros, dtype=self.dtype)
        return _Loop(
            lanes,
            zeros((nl, n_res)),
            zeros((nl, n_res, n)),
            jnp.full((nl,), jnp.inf, self.dtype),
            zeros((nl,)),
            zeros((nl, n + 1)),
            zeros((nl, t)),
            zeros((nl, p)),
            zeros((nl, n_res)),
            zeros((nl, n_res, p)),
            jnp.full((nl,), lm.LAMBDA0, self.dtype),
            zeros((nl, 2)),
            zeros((nl, p)),
            jnp.zeros((nl,), jnp.int32),
        )


def _covariance(ata):
    """(JᵀJ)⁻¹ per lane; where JᵀJ is singular to working precision (a combination of unknowns
    the window does not inform: an onset at the window's first sample, where moving it is a
    change of the initial state), the pseudo-inverse of its correlation form, which holds
    that combination fixed: its eigen-directions below ``RCOND`` of the largest are dropped.
    The value's variance stays only where the value is estimable (its unit vector has less
    than ``ESTIMABLE`` of its square in the dropped directions), else NaN: not identified.
    Lanes whose JᵀJ is regular keep their inverse as it is."""
    inv = jnp.linalg.inv(ata)
    diag = jnp.diagonal(ata, axis1=1, axis2=2)
    d = jnp.where(diag > 0, 1 / jnp.sqrt(jnp.where(diag > 0, diag, 1.0)), 0.0)
    outer = d[:, :, None] * d[:, None, :]
    w, v = jnp.linalg.eigh(ata * outer)
    keep = w > RCOND * w[:, -1:]
    w_inv = jnp.where(keep, 1 / jnp.where(keep, w, 1.0), 0.0)
    pinv = jnp.einsum("lik,lk,ljk->lij", v, w_inv, v) * outer
    lost = jnp.sum(jnp.where(keep, 0.0, v[:, 0, :] ** 2), axis=1)
    value_var = jnp.where((lost < ESTIMABLE) & (diag[:, 0] > 0), pinv[:, 0, 0], jnp.nan)
    pinv = pinv.at[:, 0, 0].set(value_var)
    regular = (
        jnp.all(keep, axis=1)
        & jnp.all(jnp.isfinite(inv), axis=(1, 2))
        & jnp.all(jnp.diagonal(inv, axis1=1, axis2=2) > 0, axis=1)
    )
    return jnp.where(regular[:, None, None], inv, pinv)


def identify(plan: Plan, lanes: Lane, end, schedule: Schedule, n_levels, steps: int, second):
    """Identify a batch of lanes (leading lane axis; see the module).

    - ``lanes``: the start's windows; ``end``: (lane,) the end of the onset search (samples
      from the window's start): the first profile's onsets are ``end − schedule.first``.
    - ``n_levels``: how many of the schedule's levels run (may be traced).
    - ``steps``: Levenberg–Marquardt steps; ``second``: ``onset -> Lane``, the fit windows
      (the same length) around the start's onsets (lane,; absolute samples).

    Every stage (the first profile, each level, the fit's start and each step) is one
    forward pass along ``slots`` directions, all stages one loop around that pass: the
    program compiles one pass, whatever the levels and steps."""
    st = _Stages(plan, lanes, end, schedule, second)
    body = stage_loop(plan, st, n_levels)
    c = jax.lax.fori_loop(0, n_levels + 2 + steps, body, st.initial(lanes))
    return result(plan, c.lane, c.y, c.r, c.jac, c.accepted)


def stage_loop(plan: Plan, st: _Stages, n_levels):
    """The body of :func:`identify`'s loop: iteration 0 the first profile, 1 … ``n_levels``
    the levels, then the switch to the fit window, then the steps."""
    batch = jax.vmap(columns, in_axes=(None, 0, 0, None, None))
    prepare = (st.start, st.refine, st.switch, st.step)
    after = (st.after_start, st.after_refine, st.after_switch, st.after_step)

    def body(s, c: _Loop):
        kind = jnp.select([s == 0, s <= n_levels, s == n_levels + 1], [0, 1, 2], 3)
        c, z, dirs = jax.lax.switch(kind, prepare, s, c)
        r, cols = batch(plan, c.lane, z, dirs, st.t)
        return jax.lax.switch(kind, after, c, r, cols)

    return body


def result(plan: Plan, lane: Lane, y, r, jac, accepted) -> Result:
    """The fits' :class:`Result` from their final unknowns ``y``, weighted residuals ``r``
    and Jacobian ``jac`` (lanes first)."""
    p = y.shape[1]
    n_res = r.shape[1]
    cost = jnp.sum(r**2, axis=1)
    ata = jnp.einsum("lri,lrj->lij", jac, jac)
    cov = _covariance(ata) * jnp.maximum(1.0, cost / max(n_res - p, 1))[:, None, None]
    theta = jax.vmap(_theta, in_axes=(None, 0))(plan, lane)
    u = y[:, 0]
    sd_u = jnp.sqrt(jnp.where(cov[:, 0, 0] >= 0, cov[:, 0, 0], jnp.nan))
    sd = jnp.abs(theta) * sd_u * jnp.where(lane.reciprocal, 1.0 / u**2, 1.0)
    value = value_of(lane, theta, u)
    onset = (lane.start + y[:, 1]) * plan.dt
    return Result(y, cost, cov, accepted, lane.start, value, sd, onset)
