"""One fault scenario end to end — faulty plant, measurements, energy residual R_d, isolation
residuals — as one pure JAX function of arrays.

Every array may carry trailing batch axes (states-major layout ``(state, *batch)``), so the
same function runs one scenario, a ``vmap`` of scenarios, or a whole chunk of scenarios as one
elementwise program (what the study engine does). Per-sample quantities are reduced inside
the time loop; trajectories are kept only when asked for (``save=True``).

Quadrature. Samples are taken every dt. The supplied and dissipated energies are integrated
over those samples with the trapezoid rule plus its Euler–Maclaurin end correction
(−dt²/12·[g'(t) − g'(0)], derivatives from second-order differences of the same samples), as
are the isolation residuals, and the stored energy is evaluated on the samples themselves.
The plain trapezoid error (dt²/12)·[g'(t) − g'(0)] is bounded, not growing with the horizon
(unlike a rectangle rule, which drifts by O(dt) per unit time); the correction removes it,
leaving O(dt⁴). By default the correction is applied in float64 only (see ``Detector``).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._model.ph import AbstractPortHamiltonian
from .._scenario.faults import DRIFT, Scenario
from .._scenario.noise import packed_normals, unpack_normals
from .config import Detector, SimConfig
from .status import Status


class Summary(eqx.Module):
    """Per-scenario reductions (each field has the scenario's batch axes)."""

    status: Int[Array, " *batch"]
    score: Float[Array, " *batch"]  # max_t |R_d(t)|
    alarm: Float[Array, " *batch"]  # first t with |R_d| > threshold (NaN: none)
    crossings: Float[Array, " grid *batch"]  # the same for each grid threshold
    r_max: Float[Array, " state *batch"]  # max_t |r_i(t)|
    x_max: Float[Array, " state *batch"]  # max_t |x_meas,i(t)|
    energy_in: Float[Array, " *batch"]  # ∫ |yᵀu| dt
    rd_final: Float[Array, " *batch"]


def _bcast(u, like):
    """Right-pad ``u``'s shape with ones to ``like``'s rank (leading axes line up)."""
    return u.reshape(u.shape + (1,) * (like.ndim - u.ndim))


def _event_steps(events, dt, config: SimConfig):
    """Which sample intervals (k − 1)·dt … k·dt, k = 1..N, hold an instant of some lane,
    marked once before the loop (and the neighbour where an instant is within rounding of a
    sample): the loop then branches on one flag instead of reducing over the lanes every
    step. The exact per-lane test stays inside the branch; a flag too many costs time, never
    accuracy."""
    flags = jnp.zeros(config.n_steps, bool)
    if events is None:
        return flags
    e = events.reshape(-1)
    i = jnp.floor(e / dt).astype(jnp.int32)
    fuzz = 8 * jnp.finfo(e.dtype).eps * max(config.t_end, 1.0)
    ok = (e > 0) & (e < config.t_end)
    below = ok & (e - i * dt < fuzz)
    above = ok & ((i + 1) * dt - e < fuzz)
    for j, mark in ((i, ok), (i - 1, below), (i + 1, above)):
        flags = flags.at[jnp.where(mark & (j >= 0), j, config.n_steps)].set(True, mode="drop")
    return flags


def _sorted_lanes(vs: list) -> list:
    """Elementwise sort of a few same-shape arrays (odd–even transposition network of
    minimum/maximum). Not ``jnp.sort``: a sort (or a reduction over a leading axis) inside
    the time loop keeps XLA:CPU from compiling the loop as one function."""
    vs = list(vs)
    for p in range(len(vs)):
        for i in range(p % 2, len(vs) - 1, 2):
            vs[i], vs[i + 1] = jnp.minimum(vs[i], vs[i + 1]), jnp.maximum(vs[i], vs[i + 1])
    return vs


def noise_bias_weights(model: AbstractPortHamiltonian, params=None) -> Float[Array, " state"]:
    """w with E[P_diss(x + n)] − P_diss(x) = Σ_i w_i σ_i² for noise n ~ N(0, diag σ²) on the
    states: w = diag(H_xx R H_xx), exact for quadratic H and state-independent R."""
    p = model.params if params is None else params
    x0 = model.x0
    hxx = jax.hessian(lambda x: model.hamiltonian(x, p))(x0)
    _, R, _ = model.structure(x0, p)
    return jnp.diag(hxx @ R @ hxx)


def simulate(
    model: AbstractPortHamiltonian,
    scenario: Scenario,
    config: SimConfig,
    detector: Detector,
    save: bool = False,
):
    """Run one scenario (or a batch, trailing axes) through plant, sensors and detector.

    **Arguments:** ``model`` (nominal: the detector's parameters are ``model.params``),
    ``scenario`` (plant parameters, faults, noise σ and key), ``config``, ``detector``,
    ``save`` (static: keep per-sample trajectories).

    **Returns:** ``(summary, trajectory)``: a :class:`Summary` and, with ``save``, a dict of
    arrays with a leading time axis: ``t``, ``x`` (plant), ``x_meas``, ``u``, ``y_meas``,
    ``R_d``, ``r`` (isolation residuals), ``x_H`` (nominal computed states); else ``None``.
    """
    dtype = jnp.dtype(config.dtype)
    names = model.parameter_names
    nominal = {k: v.astype(dtype) for k, v in model.params.items()}
    plant = {k: jnp.asarray(v, dtype) for k, v in scenario.plant_params.items()}
    faults = scenario.faults
    faults = eqx.tree_at(
        lambda f: (f.value, f.t0, f.t1),
        faults,
        (faults.value.astype(dtype), faults.t0.astype(dtype), faults.t1.astype(dtype)),
    )
    n, m = model.n_states, model.n_inputs
    dt = jnp.asarray(config.dt, dtype)
    batch = jnp.broadcast_shapes(
        scenario.sigma.shape[1:], faults.param.shape[1:], *(v.shape for v in plant.values())
    )
    # Lane form: one array of batch shape per state / channel, so the compiled loop is the
    # few elementwise terms of the model, with no stacking or slicing per step.
    x0 = [jnp.broadcast_to(v, batch) for v in model.x0.astype(dtype)]
    sigma = jnp.broadcast_to(scenario.sigma.astype(dtype), (n + m, *batch))
    sig_x, sig_y = list(sigma[:n]), list(sigma[n:])
    key = jnp.broadcast_to(scenario.key, (2, *batch))

    # Instants where the plant's right-hand side jumps or kinks (inactive faults: never).
    ev = [jnp.where(faults.active[i], faults.t0[i], -1.0) for i in range(faults.n)]
    ev += [
        jnp.where(faults.active[i] & (faults.kind[i] == DRIFT), faults.t1[i], -1.0)
        for i in range(faults.n)
    ]
    ev += list(model.input_jump_times())
    events_list = [jnp.broadcast_to(jnp.asarray(e, dtype), batch) for e in ev]
    events = jnp.stack(events_list) if ev else None

    def inputs(t, side=None):
        u = model.inputs(t, side).astype(dtype)
        return [u[k] for k in range(m)]

    profile = faults.profile(plant, names)

    def plant_env(t, side):
        return profile.at(t, side), inputs(t, side)

    def f_env(x, env):
        theta, u = env
        return model.evaluate_lanes(x, u, theta)[0]

    def axpy(a, xs, ys):
        return [y + a * x for x, y in zip(xs, ys, strict=True)]

    def rk4(env_at, x, a, b):
        h = b - a
        side = a + h / 2
        # Parameters and inputs once per stage time (k2 and k3 share theirs).
        e0, em, e1 = env_at(a, side), env_at(a + h / 2, side), env_at(b, side)
        k1 = f_env(x, e0)
        k2 = f_env(axpy(h / 2, k1, x), em)
        k3 = f_env(axpy(h / 2, k2, x), em)
        k4 = f_env(axpy(h, k3, x), e1)
        return [
            xi + h / 6 * (p1 + 2 * p2 + 2 * p3 + p4)
            for xi, p1, p2, p3, p4 in zip(x, k1, k2, k3, k4, strict=True)
        ]

    def substepped(x, a, b):
        # RK4 steps of (b − a)/substeps; a loop, not unrolled, to keep the program small.
        if config.substeps == 1:
            return rk4(plant_env, x, a, b)
        h = (b - a) / config.substeps

        def step(s, x):
            return rk4(plant_env, x, a + s * h, a + (s + 1) * h)

        return jax.lax.fori_loop(0, config.substeps, step, x)

    def interval(x, t, flagged):
        def plain(x):
            return substepped(x, t, t + dt)

        if events is None:
            return plain(x)

        def split(x):
            # Lanes with an instant inside the interval step onto it; the others keep exactly
            # the plain step, so a scenario's result never depends on its batch-mates. (The
            # per-lane test lives in the branch: unflagged steps never evaluate it.)
            lane_inside = functools.reduce(
                jnp.logical_or, [(e > t) & (e < t + dt) for e in events_list]
            )
            pts = _sorted_lanes([jnp.clip(e, t, t + dt) for e in events_list])
            a = jnp.broadcast_to(t, batch)
            xs = x
            for j in range(len(pts)):
                xs = substepped(xs, a, pts[j])
                a = pts[j]
            xs = substepped(xs, a, t + dt)
            xp = plain(x)
            return [jnp.where(lane_inside, u, v) for u, v in zip(xs, xp, strict=True)]

        return jax.lax.cond(flagged, split, plain, x)

    def noise_at(k):
        return packed_normals(key, k, n + m, dtype) if config.noise else []

    def measure(x, k, z):
        t = k * dt
        theta = profile.at(t)
        y = model.evaluate_lanes(x, None, theta)[1]
        if config.noise:
            z = unpack_normals(z, n + m, dtype)
            x = [xi + si * zi for xi, si, zi in zip(x, sig_x, z[:n], strict=True)]
            y = [yi + si * zi for yi, si, zi in zip(y, sig_y, z[n:], strict=True)]
        return x, y, inputs(t)

    if detector.bias_correction:
        bias_w = noise_bias_weights(model).astype(dtype)
        c_bias = sum(bias_w[i] * sig_x[i] ** 2 for i in range(n))
    else:
        c_bias = None
    thr = jnp.asarray(detector.threshold, dtype)
    grid = jnp.asarray(detector.grid, dtype).reshape(-1)

    def evaluate_nominal(xm, u):
        xdot, _, pd = model.evaluate_lanes(xm, u, nominal)
        p = sum(pd.values()) if pd else jnp.zeros_like(xm[0])
        return xdot, p

    def parallel_step(xh, t):
        return rk4(lambda tt, side: (nominal, inputs(tt, side)), xh, t, t + dt)

    def supplied(y, u):
        return sum(yi * ui for yi, ui in zip(y, u, strict=True)) if m else jnp.zeros(batch, dtype)

    # -- sample 0 ------------------------------------------------------------------------
    k0 = jnp.asarray(0, jnp.int32)
    xm0, ym0, u0 = measure(x0, k0, noise_at(k0))
    f0, p0 = evaluate_nominal(xm0, u0)
    s0 = supplied(ym0, u0)
    h0 = model.hamiltonian_lanes(xm0, nominal)
    nan = jnp.full(batch, jnp.nan, dtype)
    zeros = jnp.zeros(batch, dtype)
    zl = [zeros] * n
    det0 = dict(
        e=zeros,
        ein=zeros,
        g=s0 - p0,
        g2=s0 - p0,
        dg0=zeros,
        pin=jnp.abs(s0),
        f=f0,
        f2=f0,
        dfw=zl,
        rt=zl,
        xm=xm0,
        r=zl,
        xh=xm0,
        score=zeros,
        alarm=nan,
        cross=jnp.full((grid.shape[0], *batch), jnp.nan, dtype),
        next_thr=jnp.broadcast_to(jnp.min(grid), batch) if grid.shape[0] else zeros,
        rmax=zl,
        xmax=[jnp.abs(v) for v in xm0],
        finite=jnp.ones(batch, bool),
        rd=zeros,
        # Sample k's normals are drawn in step k − 1 and carried (packed, see
        # packed_normals): as loop state they are computed once; drawn in place, XLA fuses
        # (recomputes) the integer hash into each of their consumers.
        z=noise_at(jnp.asarray(1, jnp.int32)),
    )
    if detector.quadrature not in ("auto", "corrected", "trapezoid"):
        raise ValueError(f"unknown quadrature {detector.quadrature!r} (auto, corrected, trapezoid)")
    corrected = detector.quadrature == "corrected" or (
        detector.quadrature == "auto" and dtype != jnp.float32
    )

    def deriv(v, v1, v2):
        # Backward difference at sample k from samples k, k − 1, k − 2. At k = 1 there is
        # no sample −1 (v2 holds sample 0): the value is off, but unused — the start
        # derivative is set to it, so the correction there is zero.
        return (3 * v - 4 * v1 + v2) / (2 * dt)

    def deriv_start(v, v1, v2):
        # Forward difference at sample k - 2 from samples k - 2, k - 1, k.
        return (-3 * v2 + 4 * v1 - v) / (2 * dt)

    def blend(w, a, b):
        # w ? a : b for a scalar 0/1 weight, as arithmetic: a select on a scalar predicate
        # keeps XLA's CPU loops from vectorising (≈ 20 % of the kernel here).
        return w * a + (1 - w) * b

    def reduce_sample(c, t):
        # The per-scenario reductions of the sample the loop state holds (time t): score,
        # alarm, grid crossings and maxima. Done one iteration later than the sample, from
        # the carried R_d and residuals: XLA:CPU fuses one output per loop, so reductions
        # of values computed in the same iteration each recompute them (R_d's whole chain
        # once per reduction). On the carried values they only read.
        a = jnp.abs(c["rd"])
        alarm = jnp.where(jnp.isnan(c["alarm"]) & (a > thr), t, c["alarm"])
        cross, next_thr = c["cross"], c["next_thr"]
        if grid.shape[0]:
            # The (grid, lane) table changes only when some lane passes its lowest threshold
            # not yet crossed: rare after the start, so that update sits behind a branch.
            def update(cn):
                cr, _ = cn
                cr = jnp.where(jnp.isnan(cr) & (a > _bcast(grid, a[None])), t, cr)
                left = jnp.where(jnp.isnan(cr), _bcast(grid, cr), jnp.inf)
                # Row by row, not jnp.min(axis=0): see _sorted_lanes.
                return cr, functools.reduce(jnp.minimum, list(left))

            cross, next_thr = jax.lax.cond(
                jnp.any(a > next_thr), update, lambda cn: cn, (cross, next_thr)
            )
        return dict(
            c,
            score=jnp.maximum(c["score"], a),
            alarm=alarm,
            cross=cross,
            next_thr=next_thr,
            rmax=[jnp.maximum(u_, jnp.abs(v)) for u_, v in zip(c["rmax"], c["r"], strict=True)],
            xmax=[jnp.maximum(u_, jnp.abs(v)) for u_, v in zip(c["xmax"], c["xm"], strict=True)],
        )

    def detector_update(c, xm, ym, u, k, t):
        c = reduce_sample(c, (k - 1) * dt)  # sample k − 1 (k = 1: sample 0, a no-op)
        at1 = (k == 1).astype(dtype)
        at2 = (k == 2).astype(dtype)
        f, p = evaluate_nominal(xm, u)
        s = supplied(ym, u)
        g = s - p
        e = c["e"] + dt / 2 * (c["g"] + g)
        ein = c["ein"] + dt / 2 * (c["pin"] + jnp.abs(s))
        rd = e - (model.hamiltonian_lanes(xm, nominal) - h0)
        if c_bias is not None:
            rd = rd + c_bias * t
        dg0 = c["dg0"]
        if corrected:
            # Euler–Maclaurin: ∫ = trapezoid − dt²/12·(g'(t) − g'(0)) + O(dt⁴).
            dg = deriv(g, c["g"], c["g2"])
            dg0 = blend(at2, deriv_start(g, c["g"], c["g2"]), blend(at1, dg, dg0))
            rd = rd - dt**2 / 12 * (dg - dg0)
        rt, dfw = c["rt"], c["dfw"]
        if detector.form == "measured":
            if detector.window:
                restart = (k % detector.window == 0).astype(dtype)
                first2 = at2 * (k < detector.window).astype(dtype)
            else:
                restart, first2 = None, at2
            rt_new, dfw_new, r = [], [], []
            for i in range(n):
                ri = rt[i] + (xm[i] - c["xm"][i]) - dt / 2 * (c["f"][i] + f[i])
                if restart is not None:
                    ri = ri * (1 - restart)
                rt_new.append(ri)
                if corrected:
                    df = deriv(f[i], c["f"][i], c["f2"][i])
                    w = blend(
                        first2, deriv_start(f[i], c["f"][i], c["f2"][i]), blend(at1, df, dfw[i])
                    )
                    if restart is not None:
                        w = blend(restart, df, w)
                    dfw_new.append(w)
                    ri = ri + dt**2 / 12 * (df - w)
                else:
                    dfw_new.append(dfw[i])
                r.append(ri)
            rt, dfw = rt_new, dfw_new
            xh = [a - b for a, b in zip(xm, r, strict=True)]
        else:
            xh = parallel_step(c["xh"], t - dt)
            r = [a - b for a, b in zip(xm, xh, strict=True)]
        return dict(
            c,
            e=e,
            ein=ein,
            g=g,
            g2=c["g"],
            dg0=dg0,
            pin=jnp.abs(s),
            f=f,
            f2=c["f"],
            dfw=dfw,
            rt=rt,
            xm=xm,
            r=r,
            xh=xh,
            rd=rd,
        )

    def stack(v):
        return jnp.stack(v) if v else jnp.zeros((0, *batch), dtype)

    def record(x, xm, u, ym, c, t):
        return dict(
            t=jnp.broadcast_to(t, batch),
            x=stack(x),
            x_meas=stack(xm),
            u=stack([jnp.broadcast_to(v, batch) for v in u]),
            y_meas=stack(ym),
            R_d=c["rd"],
            r=stack(c["r"]),
            x_H=stack(c["xh"]),
        )

    def after_plant(x, c, k):
        t = k * dt
        ok = c["finite"]
        for xi in x:
            ok = ok & jnp.isfinite(xi)
        c = dict(c, finite=ok)
        xm, ym, u = measure(x, k, c["z"])
        z_next = noise_at(k + 1)
        c = detector_update(c, xm, ym, u, k, t)
        c["z"] = z_next
        return c, (record(x, xm, u, ym, c, t) if save else None)

    ks = jnp.arange(1, config.n_steps + 1, dtype=jnp.int32)
    if config.plant == "rk4":

        def body(carry, k):
            x, c = carry
            k, flagged = k
            x = interval(x, (k - 1) * dt, flagged)
            c, rec = after_plant(x, c, k)
            return (x, c), rec

        (_, det), recs = jax.lax.scan(body, (x0, det0), (ks, _event_steps(events, dt, config)))
    elif config.plant == "diffrax":

        def f_plant(x, t, side):
            return f_env(x, plant_env(t, side))

        xs, solver_ok = _diffrax_plant(f_plant, x0, events, config, dtype)

        def body(c, inp):
            k, x = inp
            return after_plant(list(x), c, k)

        det, recs = jax.lax.scan(body, det0, (ks, xs))
    else:
        raise ValueError(f"unknown plant integrator {config.plant!r} (rk4 or diffrax)")

    det = reduce_sample(det, jnp.asarray(config.n_steps, jnp.int32) * dt)  # the last sample
    bad = ~det["finite"]
    status = jnp.where(bad, Status.NONFINITE, Status.OK).astype(jnp.int32)
    if config.plant == "diffrax":  # max steps or another solver failure: say so
        status = jnp.where(solver_ok, status, Status.SOLVER).astype(jnp.int32)

    def mask(v):
        return jnp.where(bad, jnp.nan, v)

    summary = Summary(
        status=status,
        score=mask(det["score"]),
        alarm=mask(det["alarm"]),
        crossings=mask(det["cross"]),
        r_max=mask(stack(det["rmax"])),
        x_max=mask(stack(det["xmax"])),
        energy_in=mask(det["ein"]),
        rd_final=mask(det["rd"]),
    )
    if not save:
        return summary, None
    first = record(x0, xm0, u0, ym0, det0, jnp.asarray(0.0, dtype))
    traj = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, recs)
    return summary, traj


def _diffrax_plant(f_plant, x0, events, config, dtype):
    """Plant states at the samples 1..N (a tuple of per-state arrays with a leading time
    axis) from an adaptive diffrax solve that steps onto every fault/jump instant (one
    scenario; vmap for more)."""
    import diffrax

    if x0[0].ndim != 0:
        raise ValueError("the diffrax plant integrator takes one scenario; vmap it for batches")
    ts = jnp.arange(1, config.n_steps + 1, dtype=dtype) * config.dt
    term = diffrax.ODETerm(lambda t, x, args: tuple(f_plant(list(x), t, t)))
    pid = diffrax.PIDController(rtol=config.rtol, atol=config.atol)
    controller = pid if events is None else diffrax.ClipStepSizeController(pid, jump_ts=events)
    sol = diffrax.diffeqsolve(
        term,
        diffrax.Tsit5(),
        0.0,
        config.t_end,
        config.dt / 4,
        tuple(x0),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller,
        max_steps=16 * config.n_steps + 4096,
        throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    return tuple(jnp.where(ok, y, jnp.nan) for y in sol.ys), ok
