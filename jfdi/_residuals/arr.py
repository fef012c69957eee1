"""The ARR residuals: the model's analytical redundancy relations (``jfdi._bondgraph.arrs``)
evaluated on the detectors' readings, in integral form over a restart window:

r(t) = ∫_{t_s}^t g dτ + Φ(t) − Φ(t_s),

g the relation's integrand (trapezoid with its end correction, the one quadrature of every
family) and Φ the exactly integrated derivative terms (c·dq/dt = dC(q)/dt), restarted every
``window`` samples like the state residuals. Variables an ARR integrates (an unmeasured state
from its own relation) run over the whole horizon from the nominal model's initial value, by
Heun's rule on the samples (second order, the readings linear between samples). A derivative
that does not integrate away is the reading's smoothed derivative (y − y_f)/τ_d, y_f the
reading through a first-order filter of time constant τ (discretised exactly) and τ_d its lag
on a ramp (τ − dt/2 to first order): exact on ramps, delayed by about τ.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._bondgraph import symbols as S
from .protocol import AbstractResidual, PartContext, Sample
from .quadrature import Quadrature, schedule


class ArrState(eqx.Module):
    """The ARR family's loop state (lists: one lane per ARR unless said otherwise)."""

    total: list  # ∫ g since the last restart (trapezoid)
    field: tuple  # a Quadrature of each g
    start: list  # Φ at the last restart
    variables: list  # per ARR: its integrated variables' lanes
    rates: list  # per ARR: their rates at the state's sample
    drift: tuple  # per ARR: a Quadrature of each variable's rate (its end correction)
    filtered: dict  # per smoothed reading: the filter's output
    residual: list  # r at the state's sample (with the end correction)
    peak: list  # max |r| over the samples so far


class ArrResidual(AbstractResidual):
    """The ARR family (see the module docstring).

    - ``arrs``: the compiled ARRs (static); ``detectors``/``inputs``: channel names in the
      order of ``sample.readings`` / ``sample.u``.
    - ``nominal``: the nominal parameters; ``initial``: per ARR, its integrated variables'
      initial values; ``tau``: the smoothing time constant (s).
    """

    arrs: tuple = eqx.field(static=True)
    detectors: tuple[str, ...] = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    nominal: dict
    initial: list
    dt: Float[Array, ""]
    tau: Float[Array, ""]
    batch: tuple = eqx.field(static=True)
    window: int | Int[Array, ""]  # restart period in samples (0: never): an int, or data
    corrected: bool = eqx.field(static=True)

    def _env(self, sample: Sample, filtered: dict) -> dict:
        """The compiled ARRs' environment: every signal and parameter under its symbol's
        kind-qualified name (``jfdi._bondgraph.symbols``), so no two kinds collide."""
        env = {S.key(S.PARAMETER, p): v for p, v in self.nominal.items()}
        readings = dict(zip(self.detectors, sample.readings, strict=True))
        env |= {S.key(S.READING, n): y for n, y in readings.items()}
        for n, u, du in zip(self.inputs, sample.u, sample.u_dot, strict=True):
            env[S.key(S.INPUT, n)] = u
            env[S.key(S.DERIVATIVE, S.key(S.INPUT, n))] = du
        # The discrete filter's lag: y − y_f = c·τ_d exactly on a ramp of slope c.
        a = jnp.exp(-self.dt / self.tau)
        lag = self.dt * a / (1 - a)
        for n, y in filtered.items():
            env[S.key(S.SMOOTHED, S.key(S.READING, n))] = (readings[n] - y) / lag
        return env

    def _lane(self, v):
        return jnp.broadcast_to(jnp.asarray(v, self.dt.dtype), self.batch)

    def _with(self, a, env, values) -> dict:
        """``env`` with ARR ``a``'s integrated variables s = w + Ψ from its carried w."""
        return env | {
            n: w + self._lane(shift(env))
            for n, w, shift in zip(a.variables, values, a.shifts, strict=True)
        }

    def _rates(self, a, env, values):
        env = self._with(a, env, values)
        return [self._lane(h(env)) for h in a.rates]

    def init(self, sample0: Sample) -> ArrState:
        smooth = sorted({n for a in self.arrs for n in a.smoothed})
        filtered = {n: sample0.readings[self.detectors.index(n)] for n in smooth}
        env = self._env(sample0, filtered)
        zl = [jnp.zeros(self.batch, self.dt.dtype)] * len(self.arrs)
        values = [
            [
                self._lane(v) - self._lane(shift(env))
                for v, shift in zip(init, a.shifts, strict=True)
            ]
            for a, init in zip(self.arrs, self.initial, strict=True)
        ]
        rates = [self._rates(a, env, v) for a, v in zip(self.arrs, values, strict=True)]
        g = [
            self._lane(a.integrand(self._with(a, env, v)))
            for a, v in zip(self.arrs, values, strict=True)
        ]
        field = tuple(Quadrature.start(gi, self.corrected) for gi in g)
        drift = tuple(tuple(Quadrature.start(h, self.corrected) for h in r) for r in rates)
        start = [self._lane(a.potential(env)) for a in self.arrs]
        return ArrState(zl, field, start, values, rates, drift, filtered, zl, zl)

    def step(self, state: ArrState, sample: Sample, k) -> ArrState:
        dt = self.dt
        a_f = jnp.exp(-dt / self.tau)
        filtered = {
            n: a_f * y + (1 - a_f) * sample.readings[self.detectors.index(n)]
            for n, y in state.filtered.items()
        }
        env = self._env(sample, filtered)
        at1, at2, first2, restart = schedule(k, self.window, dt.dtype)
        total, field, start, variables, rates, drift, r = [], [], [], [], [], [], []
        for i, a in enumerate(self.arrs):
            # Heun: predict with the last rate, correct with the rate at the prediction.
            v0, h0 = state.variables[i], state.rates[i]
            pred = [v + dt * h for v, h in zip(v0, h0, strict=True)]
            h1 = self._rates(a, env, pred)
            v1 = [v + dt / 2 * (p + q) for v, p, q in zip(v0, h0, h1, strict=True)]
            variables.append(v1)
            rates.append(self._rates(a, env, v1))
            # A variable runs over the whole horizon, unrestarted: Heun's trapezoid error
            # dt²/12·(h'(t) − h'(0)) is a lasting offset (a charge integrated from a
            # current that starts with a slope), which the residual integrates into a
            # drift. The end correction removes it; Heun carries its own values.
            fixed, dq = list(v1), []
            for j, (qv, h) in enumerate(zip(state.drift[i], rates[-1], strict=True)):
                qv, correction = qv.advance(h, dt, at1, at2)
                dq.append(qv)
                if correction is not None:
                    fixed[j] = fixed[j] - correction
            drift.append(tuple(dq))
            g = self._lane(a.integrand(self._with(a, env, fixed)))
            phi = self._lane(a.potential(env))
            q = state.field[i]
            ti = state.total[i] + q.increment(g, dt)
            ri = ti + phi - state.start[i]
            q, correction = q.advance(g, dt, at1, first2, restart)
            if correction is not None:
                ri = ri - correction
            if restart is not None:
                ti = ti * (1 - restart)
                start.append(restart * phi + (1 - restart) * state.start[i])
            else:
                start.append(state.start[i])
            total.append(ti)
            field.append(q)
            r.append(ri)
        peak = [jnp.maximum(p, jnp.abs(ri)) for p, ri in zip(state.peak, r, strict=True)]
        return ArrState(
            total, tuple(field), start, variables, rates, tuple(drift), filtered, r, peak
        )

    def value(self, state: ArrState) -> list:
        return state.residual

    def record(self, state: ArrState, sample: Sample) -> dict:
        return {"arr": state.residual}

    def checks(self, state: ArrState) -> dict:
        return {"residual": state.peak}  # a running maximum: finite iff every sample was

    def reductions(self, state: ArrState) -> dict:
        return {"arr_max": state.peak}


SMOOTHING_SAMPLES = 10  # τ of a smoothed derivative, in samples (its delay)


def arr_part(ctx: PartContext) -> ArrResidual | None:
    """The ARR family's loop part (``jfdi._registry``; ``None``: no ARR is realisable)."""
    return arr_family(ctx.model, ctx.nominal, ctx.dt, ctx.batch, ctx.detector.window, ctx.corrected)


def arr_family(model, nominal: dict, dt, batch: tuple, window: int, corrected: bool):
    """The ARR family of a sensed bond graph ``model`` (``None`` without ARRs).

    - ``nominal``: the nominal parameters (arrays of the loop's dtype); ``dt``: the sample
      period (array); ``batch``: the lanes' shape.
    - ``window``: restart period in samples (0: never); ``corrected``: the trapezoid's end
      correction.
    """
    from .._bondgraph.arrs import compiled_arrs

    graph = getattr(model, "graph", None)
    if not model.detector_names or graph is None:
        return None
    arrs = compiled_arrs(graph)
    if not arrs:
        return None
    dtype = dt.dtype
    x0 = [jnp.asarray(v, dtype) for v in model.x0]
    u0 = [jnp.asarray(v, dtype) for v in model.inputs(jnp.asarray(0.0, dtype))]
    env = model.program.evaluate(
        x0, [x / nominal[p] for x, p in zip(x0, model.energy_params, strict=True)], u0, nominal
    )

    rate0 = model.vector_field(jnp.stack(x0), jnp.stack(u0), nominal) if x0 else []

    def initial(meaning):
        if meaning[0] == "x":
            return x0[model.state_names.index(meaning[1])]
        if meaning[0] in ("e", "f"):
            return env[2 * meaning[1] + (meaning[0] == "f")]
        if meaning[0] == "dx":  # a storage's rate (a flow integrated from its rate's reading)
            return rate0[model.state_names.index(meaning[1])]
        raise ValueError(f"no initial value for an integrated {meaning!r}")

    return ArrResidual(
        arrs,
        tuple(model.detector_names),
        tuple(model.input_names),
        nominal,
        [[initial(m) for m in a.init] for a in arrs],
        dt,
        SMOOTHING_SAMPLES * dt,
        batch,
        window,
        corrected,
    )
