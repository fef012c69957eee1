"""The same-output floor of the study kernel on the sensed DC motor (``dc_motor_sensed``, the
bench workload of ``studies/bench_dc_motor.toml``: 10 s at 1 ms, float32, σ = 10⁻³), with every
family as ``benchmarks/ab_families.py``'s ``families, mean/cusum`` case: energy max, state
CUSUM, ARR moving mean (50 ms). A hand-fused single ``lax.scan`` written for this one model
(``benchmarks/floor.py``'s style: states-major lanes, RK4 at dt, faults as per-lane
coefficients, the engine's noise generator), computing per scenario what the engine's
``Summary`` holds:

- the plant: RK4 at dt, split exactly at the lane's fault instants (onset, drift end) as the
  engine's plant does, the abrupt switch taken at each step's midpoint side;
- the readings i_a, i_e, ω of the plant's true L_a, L_e, J plus σ·n (the engine's draws: the
  same keys, counters and Box–Muller), the states rebuilt with the nominal values
  (φ = L·i, p = J·ω) and the nominal model's port outputs there;
- R_d (trapezoid, float32's quadrature), its max, alarm and the first crossing of each of the
  25 grid thresholds, ∫|yᵀu| and R_d's last value; the energy family (max |R_d|, Σ R_d²);
- the measured-form state residuals (restarted every 1 s), max |r_i|, max |x_meas,i|, and
  their two-sided CUSUM of Δr/s (drift 0.5, restarts read from zero): per state the score and
  Σ Δr², the family's score and alarm;
- the 5 ARRs of the sensed motor (``jfdi table dc_motor_sensed``; integral form, restarted
  every 1 s, φ_e of the ``ia+ie+w`` relation integrated by Heun's rule), max |ARR|, and the
  moving mean of ΔARR/s over 50 samples (ring buffer, exact block sums, as the engine):
  per ARR the score and Σ Δr², the family's score and alarm;
- the status code (finiteness of the plant, measurements, residuals) and NaN masking.

Left out, because this study has none of it: the plant's parameter multipliers (no model
uncertainty: the plant is the nominal model), process noise, sensor and actuator faults,
further fault slots, the Kalman family and the directed statistic. Nothing of the engine's
per-scenario outputs for this case is left out; the floor only computes some once: the
energy family is the monitor's max |R_d| at the same threshold (its score and alarm are
reported for both), and a family's alarm is kept as one running first crossing of any
component (the engine keeps one per component and takes their earliest: the same time).

Then, in one process, the engine's kernel (built as ``ab_families.py`` builds that case, via
``prepare``, ``generate_scenarios`` and ``make_runner``) and the floor on the same scenarios
and noise keys, noisy and noise-free (σ = 0: the same table, the noise-free study's
runner), compile excluded, cases interleaved, the minimum of ``--runs`` warm runs, as a
markdown table; for the attribution the same without any family statistics
(``ab_families.py``'s ``energy only``) and, with ``--per-family``, with the state CUSUM or
the ARR mean alone. Then the largest difference of every per-scenario output, floor against
engine, once as timed (spreads 1, family thresholds "auto": no family alarm) and once with
finite spreads and thresholds (the CUSUM and the alarms then do something; array data, no
recompile). The floor mirrors the engine's arithmetic term by term, so most outputs agree
bit for bit; XLA:CPU contracts multiply-adds into FMAs where its fusions allow, so R_d and
what is summed from it can differ in the last bit of H (a few 10⁻⁶ J).

    python benchmarks/floor_sensed.py [--lanes 2048] [--runs 3] [--pass-lanes 64]
        [--no-attribution] [--per-family]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import time

import jfdi

# The engine's XLA:CPU settings (one host device per core, the time loop as one function).
jfdi.use_cpu_flags()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jfdi._detect.families import FamilySettings  # noqa: E402
from jfdi._scenario.noise import scenario_keys  # noqa: E402
from jfdi._study import kernel  # noqa: E402
from jfdi._study.generate import generate_scenarios  # noqa: E402
from jfdi._study.run import prepare  # noqa: E402

# x64 on, as in the engine (every array has an explicit dtype): the packed normals need uint64.
jax.config.update("jax_enable_x64", True)

# The model's parameter order (the fault index refers to it) and its sources.
PARAMS = ("Ra", "La", "k", "J", "b", "Re", "Le")
RA, LA, K, J, B, RE, LE = range(7)
VA, VE = 12.0, 10.0
N_ARR = 5  # ia, ie, w, ia+w, ia+ie+w
# Status codes (jfdi._simulate.status): the most upstream failure is reported.
OK, NONFINITE, NONFINITE_MEASUREMENT, NONFINITE_ENERGY, NONFINITE_RESIDUAL = 0, 1, 3, 4, 5


@dataclasses.dataclass(frozen=True)
class Layout:
    """The static part: steps, dt, noise on or off, dtype, restart window and moving-mean
    window (samples), grid size, the families whose statistics run, lanes per pass."""

    n_steps: int
    dt: float
    noise: bool
    dtype: object
    window: int
    mean_window: int
    grid: int
    families: tuple[str, ...] = ("energy", "state", "arr")
    pass_lanes: int = 64


# -- the model, by hand ---------------------------------------------------------------------


def fault_coefficients(th, lane, dtype):
    """Per lane, once before the loop: the onset, 1/duration, abrupt/drift weights, each
    parameter's change and the two instants the plant splits on (the engine's
    ``Faults.relative`` and ``profile``)."""
    on = lane["param"] >= 0
    idx = jnp.maximum(lane["param"], 0)
    kind = jnp.maximum(lane["kind"], 0)
    value = jnp.take(th, idx) * (1 + lane["magnitude"])
    t0, t1 = jnp.nan_to_num(lane["onset"]), jnp.nan_to_num(lane["t1"])
    inv = 1 / jnp.where(t1 > t0, t1 - t0, 1.0)
    wa = (on & (kind == 0)).astype(dtype)
    wd = (on & (kind != 0)).astype(dtype)
    delta = [jnp.where(on & (idx == i), value - th[i], 0.0) for i in range(7)]
    events = [jnp.where(on, t0, -1.0), jnp.where(on & (kind == 1), t1, -1.0)]
    return (t0, inv, wa, wd, delta), [e.astype(dtype) for e in events]


def params_at(th, coef, t, side):
    """θ(t) of the plant; an abrupt fault switches at ``side`` (the step's midpoint), a drift
    ramps with t. Returns the 7 values and the co-energy factors 1/(2θ) of L_a, J, L_e."""
    t0, inv, wa, wd, delta = coef
    s = wa * (side >= t0).astype(inv.dtype) + wd * jnp.clip((t - t0) * inv, 0.0, 1.0)
    p = [th[i] + s * delta[i] for i in range(7)]
    return p, (1 / (2 * p[LA]), 1 / (2 * p[J]), 1 / (2 * p[LE]))


def field(x, env):
    """ẋ of the motor (the causal program's terms in its order: φ̇_a = V_a − R_a·i_a − k·φ_e·ω,
    ṗ = k·φ_e·i_a − b·ω, φ̇_e = V_e − R_e·i_e), co-energies as ∂H/∂x = (1/(2θ))·(2x)."""
    (xa, xp, xe), (p, (ra, rj, re)) = x, env
    za, zp, ze = ra * (2 * xa), rj * (2 * xp), re * (2 * xe)
    kx = p[K] * xe
    return [VA - za * p[RA] - zp * kx, za * kx - zp * p[B], VE - ze * p[RE]]


def rk4(th, coef, x, a, b):
    """One RK4 step from a to b (the engine's ``rk4_step``: the stage times' parameters once,
    k2 and k3 sharing theirs)."""
    h = b - a
    side = a + h / 2
    e0, em, e1 = (params_at(th, coef, s, side) for s in (a, a + h / 2, b))
    k1 = field(x, e0)
    k2 = field([xi + h / 2 * ki for xi, ki in zip(x, k1, strict=True)], em)
    k3 = field([xi + h / 2 * ki for xi, ki in zip(x, k2, strict=True)], em)
    k4 = field([xi + h * ki for xi, ki in zip(x, k3, strict=True)], e1)
    return [
        xi + h / 6 * (p1 + 2 * p2 + 2 * p3 + p4)
        for xi, p1, p2, p3, p4 in zip(x, k1, k2, k3, k4, strict=True)
    ]


def interval(th, coef, events, x, t, dt, flagged):
    """The plant over [t, t + dt]: one step, or (an interval some lane of the pass has an
    instant in, flagged before the loop) the lanes with an instant inside stepped onto it,
    the others the plain step: a lane's result never depends on its pass-mates."""

    def plain(x):
        return rk4(th, coef, x, t, t + dt)

    def split(x):
        inside = functools.reduce(jnp.logical_or, [(e > t) & (e < t + dt) for e in events])
        c = [jnp.clip(e, t, t + dt) for e in events]
        pts = [jnp.minimum(c[0], c[1]), jnp.maximum(c[0], c[1])]
        xs, a = x, jnp.broadcast_to(t, events[0].shape)
        for p in pts:
            xs, a = rk4(th, coef, xs, a, p), p
        xs = rk4(th, coef, xs, a, t + dt)
        xp = plain(x)
        return [jnp.where(inside, u, v) for u, v in zip(xs, xp, strict=True)]

    return jax.lax.cond(flagged, split, plain, x)


def event_flags(events, dt, n_steps, t_end):
    """Per interval, whether some lane has an instant in it (and its neighbour where the
    instant is within rounding of a sample: the engine's rule)."""
    e = jnp.stack(events).reshape(-1)
    i = jnp.floor(e / dt).astype(jnp.int32)
    fuzz = 8 * jnp.finfo(e.dtype).eps * max(t_end, 1.0)
    ok = (e > 0) & (e < t_end)
    below = ok & (e - i * dt < fuzz)
    above = ok & ((i + 1) * dt - e < fuzz)
    flags = jnp.zeros(n_steps, bool)
    for j, mark in ((i, ok), (i - 1, below), (i + 1, above)):
        flags = flags.at[jnp.where(mark & (j >= 0), j, n_steps)].set(True, mode="drop")
    return flags


def observe(th, coef, nom, x, t, z, sigma, noise, dtype):
    """Sample at t: the readings (i_a, i_e, ω of the plant's θ(t)) with noise, the states
    rebuilt with the nominal values, and the nominal model there: (readings, x_meas,
    ẋ_nominal, yᵀu, P_diss, H)."""
    p, (ra, rj, re) = params_at(th, coef, t, t)
    r = [ra * (2 * x[0]), re * (2 * x[2]), rj * (2 * x[1])]  # ia, ie, w
    if noise:
        n = jfdi.unpack_normals(z, 3, dtype)
        r = [ri + sigma * ni for ri, ni in zip(r, n, strict=True)]
    xm = [nom["th"][LA] * r[0], nom["th"][J] * r[2], nom["th"][LE] * r[1]]
    ra, rj, re = nom["rz"]
    za, zp, ze = ra * (2 * xm[0]), rj * (2 * xm[1]), re * (2 * xm[2])
    th_n = nom["th"]
    kx = th_n[K] * xm[2]
    pa, pb, pe = za * th_n[RA], zp * th_n[B], ze * th_n[RE]
    f = [VA - pa - zp * kx, za * kx - pb, VE - pe]
    supplied = za * VA + ze * VE  # y = (i_a, i_e) of the nominal model at x_meas
    p_diss = pa * za + pb * zp + pe * ze
    h = xm[0] ** 2 / nom["two"][0] + xm[1] ** 2 / nom["two"][1] + xm[2] ** 2 / nom["two"][2]
    return r, xm, f, supplied, p_diss, h


def arr_terms(nom, r, phi_e):
    """The 5 ARRs' integrands g and potentials Φ (r = ∫g + ΔΦ) on the readings, as ``jfdi
    table dc_motor_sensed`` derives them, each written in the order of its generated code:

    - ia: g = −L_e·k·i_e·ω − R_a·i_a + V_a, Φ = −L_a·i_a
    - ie: g = −R_e·i_e + V_e, Φ = −L_e·i_e
    - w: g = L_e·k·i_a·i_e − b·ω, Φ = −J·ω
    - ia+w: g = −R_a·i_a² − b·ω² + V_a·i_a, Φ = −J·ω²/2 − L_a·i_a²/2
    - ia+ie+w: g = −R_a·i_a − k·φ_e·ω + V_a, Φ = −L_a·i_a (φ_e integrated, below)
    """
    th = nom["th"]
    ia, ie, w = r
    g = [
        -th[LE] * th[K] * ie * w - th[RA] * ia + VA,
        -th[RE] * ie + VE,
        th[LE] * th[K] * ia * ie - th[B] * w,
        -th[RA] * ia**2 - th[B] * w**2 + VA * ia,
        -th[RA] * ia - th[K] * phi_e * w + VA,
    ]
    phi_ia = -th[LA] * ia
    phi = [phi_ia, -th[LE] * ie, -th[J] * w, -1 / 2 * th[J] * w**2 - 1 / 2 * th[LA] * ia**2, phi_ia]
    return g, phi


def phi_e_rate(nom, r):
    """φ̇_e = V_e − R_e·i_e from the field reading (the ``ia+ie+w`` ARR's integrated state)."""
    return -nom["th"][RE] * r[1] + VE


def residuals_step(res, obs, k, nom, lay):
    """The residuals at sample k from those at k − 1 (``res``) and the sample's observation:
    R_d and ∫|yᵀu| (trapezoid), the state residuals (measured form) and the ARRs, both
    restarted every ``lay.window`` samples."""
    dt = jnp.asarray(lay.dt, lay.dtype)
    r, xm, f, s, p_diss, h = obs
    restart = (k % lay.window == 0).astype(lay.dtype)
    g = s - p_diss
    energy = res["energy"] + dt / 2 * (res["g"] + g)
    energy_in = res["energy_in"] + dt / 2 * (res["s_abs"] + jnp.abs(s))
    rd = energy - (h - res["h0"])
    state = [
        (res["r"][i] + (xm[i] - res["xm"][i]) - dt / 2 * (res["f"][i] + f[i])) * (1 - restart)
        for i in range(3)
    ]
    # Heun for φ_e (its rate reads the current sample only: the corrector is the rate itself).
    rate = phi_e_rate(nom, r)
    phi_e = res["phi_e"] + dt / 2 * (res["rate"] + rate)
    ga, phi = arr_terms(nom, r, phi_e)
    total = [res["total"][i] + dt / 2 * (res["ga"][i] + ga[i]) for i in range(N_ARR)]
    arr = [total[i] + phi[i] - res["start"][i] for i in range(N_ARR)]
    return {
        "energy": energy,
        "energy_in": energy_in,
        "g": g,
        "s_abs": jnp.abs(s),
        "h0": res["h0"],
        "rd": rd,
        "r": state,
        "f": f,
        "xm": xm,
        "phi_e": phi_e,
        "rate": rate,
        "ga": ga,
        "total": [v * (1 - restart) for v in total],
        "start": [restart * phi[i] + (1 - restart) * res["start"][i] for i in range(N_ARR)],
        "arr": arr,
        "peak": [jnp.maximum(p, jnp.abs(a)) for p, a in zip(res["peak"], arr, strict=True)],
    }


def residuals_init(obs, nom):
    """The residuals at sample 0."""
    r, xm, f, s, p_diss, h = obs
    z = jnp.zeros_like(s)
    ga, phi = arr_terms(nom, r, z)
    return {
        "energy": z,
        "energy_in": z,
        "g": s - p_diss,
        "s_abs": jnp.abs(s),
        "h0": h,
        "rd": z,
        "r": [z] * 3,
        "f": f,
        "xm": xm,
        "phi_e": z,
        "rate": phi_e_rate(nom, r),
        "ga": ga,
        "total": [z] * N_ARR,
        "start": phi,
        "arr": [z] * N_ARR,
        "peak": [z] * N_ARR,
    }


def _first(alarm, hit, t):
    return jnp.where(jnp.isnan(alarm) & hit, t, alarm)


def _any(rows):
    return functools.reduce(jnp.logical_or, rows)


def monitor_step(mon, rd, res, t, det, energy: bool):
    """The monitor with one sample reduced: max |R_d|, its alarm and the grid's first
    crossings (the (grid, lane) table only updated when some lane of the pass passes its
    lowest threshold not yet crossed: rare, behind a branch, as in the engine), max |r_i|,
    max |x_meas,i|."""
    a = jnp.abs(rd)
    grid = det["grid"][:, None]

    def update(cn):
        cr, _ = cn
        cr = jnp.where(jnp.isnan(cr) & (a[None] > grid), t, cr)
        left = jnp.where(jnp.isnan(cr), grid, jnp.inf)
        # Row by row, not a min over the leading axis (it keeps XLA:CPU from compiling the
        # loop as one function).
        return cr, functools.reduce(jnp.minimum, list(left))

    cross, nxt = jax.lax.cond(
        jnp.any(a > mon["next"]), update, lambda cn: cn, (mon["cross"], mon["next"])
    )
    return {
        "score": jnp.maximum(mon["score"], a),
        "alarm": _first(mon["alarm"], a > det["threshold"], t),
        "cross": cross,
        "next": nxt,
        "r_max": [jnp.maximum(u, jnp.abs(v)) for u, v in zip(mon["r_max"], res["r"], strict=True)],
        "x_max": [jnp.maximum(u, jnp.abs(v)) for u, v in zip(mon["x_max"], res["xm"], strict=True)],
        **({"sumsq": mon["sumsq"] + rd * rd} if energy else {}),  # the energy family's Σ R_d²
    }


def state_family_step(fam, r, j, t, det, lay):
    """The state family's CUSUM of Δr_i/s_i with sample j: increments from zero at a
    restart sample, g± = max(0, g± ± z − drift), per state the score, Σ Δr², and the
    family's alarm (the first sample any state's statistic exceeds the threshold)."""
    fresh = j % lay.window == 0
    d = [v - jnp.where(fresh, 0.0, p) for v, p in zip(r, fam["prev"], strict=True)]
    z = [di / det["state_scale"][i] for i, di in enumerate(d)]
    up = [jnp.maximum(0.0, u + zi - det["drift"]) for u, zi in zip(fam["up"], z, strict=True)]
    down = [jnp.maximum(0.0, u - zi - det["drift"]) for u, zi in zip(fam["down"], z, strict=True)]
    stat = [jnp.maximum(u, v) for u, v in zip(up, down, strict=True)]
    return {
        "prev": list(r),
        "up": up,
        "down": down,
        "peak": [jnp.maximum(p, s) for p, s in zip(fam["peak"], stat, strict=True)],
        "alarm": _first(fam["alarm"], _any([s > det["state_threshold"] for s in stat]), t),
        "sumsq": [q + di * di for q, di in zip(fam["sumsq"], d, strict=True)],
    }


def arr_family_step(fam, arr, j, t, det, lay):
    """The ARR family's moving mean of ΔARR_i/s_i over the last w samples with sample j:
    increments from zero on the sample after a restart; the window's sum kept in a ring
    buffer (w, arr, lane) and replaced by the exact sum of its block every w samples; the
    statistic |Σ|/w from the first full window."""
    w = lay.mean_window
    fresh = ((j - 1) % lay.window == 0) & (j >= 1)
    prev = jnp.where(fresh, 0.0, fam["prev"])
    a = jnp.stack(arr)
    d = a - prev
    y = d / det["arr_scale"][:, None]
    slot = j % w
    # Write, then read the row due next (a read before the write copies the whole buffer).
    ring = jax.lax.dynamic_update_index_in_dim(fam["ring"], y, slot, 0)
    due = jax.lax.dynamic_index_in_dim(ring, (j + 1) % w, keepdims=False)
    block = jnp.where(slot == 0, y, fam["block"] + y)
    total = jnp.where(slot == w - 1, block, fam["total"] + (y - fam["due"]))
    stat = jnp.where(j >= w - 1, jnp.abs(total) / w, 0.0)
    hit = _any(list(stat > det["arr_threshold"]))
    return {
        "prev": a,
        "ring": ring,
        "due": due,
        "block": block,
        "total": total,
        "peak": jnp.maximum(fam["peak"], stat),
        "alarm": _first(fam["alarm"], hit, t),
        "sumsq": fam["sumsq"] + d * d,
    }


def reduce_sample(red, res, j, det, lay):
    """Every statistic with sample j (``res``: the residuals at sample j)."""
    t = j * jnp.asarray(lay.dt, lay.dtype)
    out = {"mon": monitor_step(red["mon"], res["rd"], res, t, det, "energy" in lay.families)}
    if "state" in lay.families:
        out["state"] = state_family_step(red["state"], res["r"], j, t, det, lay)
    if "arr" in lay.families:
        out["arr"] = arr_family_step(red["arr"], res["arr"], j, t, det, lay)
    return out


def reductions_init(xm, det, lay):
    """The statistics before sample 0 is reduced."""
    z = jnp.zeros_like(xm[0])
    nan = jnp.full_like(z, jnp.nan)
    grid = det["grid"]
    mon = {
        "score": z,
        "alarm": nan,
        "cross": jnp.full((lay.grid, *z.shape), jnp.nan, z.dtype),
        "next": jnp.broadcast_to(jnp.min(grid), z.shape),
        "r_max": [z] * 3,
        "x_max": [jnp.abs(v) for v in xm],
        **({"sumsq": z} if "energy" in lay.families else {}),
    }
    out = {"mon": mon}
    if "state" in lay.families:
        out["state"] = {
            "prev": [z] * 3,
            "up": [z] * 3,
            "down": [z] * 3,
            "peak": [z] * 3,
            "alarm": nan,
            "sumsq": [z] * 3,
        }
    if "arr" in lay.families:
        za = jnp.zeros((N_ARR, *z.shape), z.dtype)
        out["arr"] = {
            "prev": za,
            "ring": jnp.zeros((lay.mean_window, N_ARR, *z.shape), z.dtype),
            "due": za,
            "block": za,
            "total": za,
            "peak": za,
            "alarm": nan,
            "sumsq": za,
        }
    return out


def run_pass(th, det, lane, lay):
    """One pass of lanes: the time loop over samples 0 … n_steps, every statistic reduced
    from the values carried (sample k − 1 at iteration k, the last one after the loop: as
    in the engine, no reduction recomputes the sample's chain)."""
    dtype, noise = lay.dtype, lay.noise
    dt = jnp.asarray(lay.dt, dtype)
    coef, events = fault_coefficients(th, lane, dtype)
    flags = event_flags(events, dt, lay.n_steps, lay.n_steps * lay.dt)
    nom = {"th": th, "rz": tuple(1 / (2 * th[i]) for i in (LA, J, LE))}
    nom["two"] = tuple(2 * th[i] for i in (LA, J, LE))
    key, sigma = (lane["key"][0], lane["key"][1]), lane["sigma"]

    def draw(step):  # the engine's normals of a sample: 3 channels, packed
        return jfdi.packed_normals(key, step, 3, dtype) if noise else []

    def body(c, item):
        k, flagged = item
        x, zc, res, red, finite = c
        x = interval(th, coef, events, x, (k - 1) * dt, dt, flagged)
        finite = finite & _all([jnp.isfinite(v) for v in x])
        red = reduce_sample(red, res, k - 1, det, lay)
        obs = observe(th, coef, nom, x, k * dt, zc, sigma, noise, dtype)
        res = residuals_step(res, obs, k, nom, lay)
        return (x, draw((k + 1).astype(jnp.uint32)), res, red, finite), None

    x0 = [jnp.zeros(sigma.shape, dtype)] * 3
    t0 = jnp.zeros((), dtype)
    obs0 = observe(th, coef, nom, x0, t0, draw(jnp.uint32(0)), sigma, noise, dtype)
    res0 = residuals_init(obs0, nom)
    finite0 = jnp.ones(sigma.shape, bool)
    c0 = (x0, draw(jnp.uint32(1)), res0, reductions_init(obs0[1], det, lay), finite0)
    ks = jnp.arange(1, lay.n_steps + 1, dtype=jnp.int32)
    (_, _, res, red, finite), _ = jax.lax.scan(body, c0, (ks, flags))
    red = reduce_sample(red, res, jnp.int32(lay.n_steps), det, lay)
    return finish(res, red, finite, lay)


def _all(rows):
    return functools.reduce(jnp.logical_and, rows)


def finish(res, red, finite, lay):
    """The per-scenario outputs (the engine's ``Summary``): the status code of the most
    upstream failure, and NaN throughout a failed scenario."""
    mon = red["mon"]
    checks = [
        (NONFINITE_RESIDUAL, _all([jnp.isfinite(v) for v in (*mon["r_max"], *res["peak"])])),
        (
            NONFINITE_ENERGY,
            jnp.isfinite(mon["score"]) & jnp.isfinite(res["rd"]) & jnp.isfinite(res["energy_in"]),
        ),
        (NONFINITE_MEASUREMENT, _all([jnp.isfinite(v) for v in mon["x_max"]])),
        (NONFINITE, finite),
    ]
    status = jnp.full(finite.shape, OK, jnp.int32)
    ok = jnp.ones(finite.shape, bool)
    for code, good in checks:
        status = jnp.where(good, status, code).astype(jnp.int32)
        ok = ok & good

    def mask(v):
        return jnp.where(ok, v, jnp.nan)

    out = {
        "status": status,
        "score": mask(mon["score"]),
        "alarm": mask(mon["alarm"]),
        "crossings": mask(mon["cross"]),
        "r_max": mask(jnp.stack(mon["r_max"])),
        "x_max": mask(jnp.stack(mon["x_max"])),
        "energy_in": mask(res["energy_in"]),
        "rd_final": mask(res["rd"]),
        "arr_max": mask(jnp.stack(res["peak"])),
    }
    if "energy" in lay.families:
        out["energy"] = (out["score"], out["alarm"], out["score"][None], mask(mon["sumsq"])[None])
    if "state" in lay.families:
        st = red["state"]
        out["state"] = (
            mask(functools.reduce(jnp.maximum, st["peak"])),
            mask(st["alarm"]),
            mask(jnp.stack(st["peak"])),
            mask(jnp.stack(st["sumsq"])),
        )
    if "arr" in lay.families:
        ar = red["arr"]
        out["arr"] = (
            mask(functools.reduce(jnp.maximum, list(ar["peak"]))),
            mask(ar["alarm"]),
            mask(ar["peak"]),
            mask(ar["sumsq"]),
        )
    return out


@functools.cache
def make_floor(lay: Layout):
    """The floor as one jitted function of (nominal θ (7,), detector settings, lane arrays),
    the lanes split over the local devices and, on each, run in passes of ``pass_lanes``."""

    def local(th, det, lanes):
        n = lanes["sigma"].shape[-1]
        L = lay.pass_lanes
        if n <= L or n % L:
            return run_pass(th, det, lanes, lay)
        # (..., passes · L) → (passes, ..., L) and back, as the engine's passes.
        split = jax.tree.map(
            lambda a: jnp.moveaxis(a.reshape(*a.shape[:-1], n // L, L), -2, 0), lanes
        )
        out = jax.lax.map(lambda a: run_pass(th, det, a, lay), split)
        return jax.tree.map(lambda a: jnp.moveaxis(a, 0, -2).reshape(*a.shape[1:-1], n), out)

    P = jax.sharding.PartitionSpec
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("lanes",))

    def spec(a):
        return P(*([None] * (a.ndim - 1)), "lanes")

    def run(th, det, lanes):
        shapes = jax.eval_shape(local, th, det, lanes)
        f = jax.shard_map(
            local,
            mesh=mesh,
            in_specs=(P(), jax.tree.map(lambda _: P(), det), jax.tree.map(spec, lanes)),
            out_specs=jax.tree.map(spec, shapes),
            check_vma=False,
        )
        return f(th, det, lanes)

    return jax.jit(run)


# -- side by side with the engine --------------------------------------------------------------


def engine_runners(lanes: int, spreads=None, per_family: bool = False) -> dict:
    """The engine's runners, built as ``ab_families.py`` builds its ``families, mean/cusum``
    case on ``dc_motor_sensed``: {case: (study, model, runner)} for noisy, noise-free (σ = 0)
    and, for the attribution, noisy without family statistics (``ab_families.py``'s
    ``energy only``) and (``per_family``) with the state CUSUM or the ARR mean alone.
    ``spreads``: (state spreads, state threshold, ARR spreads, ARR threshold) instead of the
    uncalibrated ones (spreads 1, thresholds "auto": no alarm)."""
    study, model = prepare("studies/bench_dc_motor.toml")
    study, model = prepare(study.replace(model="dc_motor_sensed"))
    state, arr = FamilySettings("cusum", spread=None), FamilySettings("mean", window=0.05)
    if spreads is not None:
        s_sp, s_thr, a_sp, a_thr = spreads
        state = FamilySettings("cusum", spread=tuple(s_sp), threshold=s_thr)
        arr = FamilySettings("mean", window=0.05, spread=tuple(a_sp), threshold=a_thr)
    cusum = study.replace(state=state, arr=arr)
    quiet = cusum.replace(noise=(0.0,))
    noisy = kernel.make_runner(cusum, model, 1.0, lanes)

    def only(*names):
        fams = tuple(f for f in noisy.detector.families if f.name in names)
        return (
            cusum,
            model,
            dataclasses.replace(noisy, detector=dataclasses.replace(noisy.detector, families=fams)),
        )

    out = {
        "noisy": (cusum, model, noisy),
        "noise-free": (quiet, model, kernel.make_runner(quiet, model, 1.0, lanes)),
        "noisy, no family statistics": only(),
    }
    if per_family:
        out["noisy, state CUSUM only"] = only("state")
        out["noisy, ARR mean only"] = only("arr")
    return out


def _check_families(runner) -> dict:
    """{family: its FamilyDetector}, checked to be what the floor computes: energy max at
    the monitor's threshold, unnormalised (the floor reports the monitor's score and alarm
    for it), state CUSUM, ARR moving mean."""
    det = runner.detector
    by = {f.name: f for f in det.families}
    assert set(by) <= {"energy", "state", "arr"}, tuple(by)
    if "energy" in by:
        e = by["energy"]
        assert e.statistic == "max" and float(e.threshold) == float(det.threshold)
        assert np.all(np.asarray(e.scale) == 1)
    assert "state" not in by or by["state"].statistic == "cusum"
    assert "arr" not in by or by["arr"].statistic == "mean"
    return by


def floor_inputs(study, model, runner, table, lanes: int):
    """The floor's layout and arguments for the engine runner's study, detector and
    scenarios: the same fault arrays, σ and noise keys (``scenario_keys`` of the study's
    seed and the scenario indices, as the engine's runner makes them), thresholds, grid,
    spreads and drift (data: one compile for any of them)."""
    dtype = jnp.dtype(study.dtype)
    det = runner.detector
    by = _check_families(runner)
    st, ar = by.get("state"), by.get("arr")
    lay = Layout(
        n_steps=runner.config.n_steps,
        dt=runner.config.dt,
        noise=runner.config.noise,
        dtype=dtype,
        window=det.window,
        mean_window=ar.window if ar is not None else 0,
        grid=det.grid.shape[0],
        families=tuple(by),
    )

    def of(f, field, default):
        return jnp.asarray(getattr(f, field) if f is not None else default, dtype)

    dets = {
        "threshold": jnp.asarray(det.threshold, dtype),
        "grid": jnp.asarray(det.grid, dtype),
        "state_threshold": of(st, "threshold", np.inf),
        "arr_threshold": of(ar, "threshold", np.inf),
        "state_scale": of(st, "scale", np.ones(3)),
        "arr_scale": of(ar, "scale", np.ones(N_ARR)),
        "drift": of(st, "drift", 0.0),
    }
    f = table.fault(0)
    lane = {
        "param": jnp.asarray(f["param"][:lanes], jnp.int32),
        "kind": jnp.asarray(f["kind"][:lanes], jnp.int32),
        "magnitude": jnp.asarray(f["magnitude"][:lanes], dtype),
        "onset": jnp.asarray(f["onset"][:lanes], dtype),
        "t1": jnp.asarray(f["t1"][:lanes], dtype),
        "sigma": jnp.asarray(table.noise[:lanes], dtype),
        "key": scenario_keys(runner.seed, np.arange(lanes, dtype=np.int64)),
    }
    assert tuple(model.parameter_names) == PARAMS
    th = jnp.asarray([float(model.params[p]) for p in PARAMS], dtype)
    return lay, (th, dets, lane)


SUMMARY = ("status", "score", "alarm", "crossings", "r_max", "x_max", "energy_in", "rd_final")


def engine_outputs(summary, families: tuple) -> dict:
    """The engine's per-scenario outputs (its ``Summary``) under the floor's names."""
    out = {k: np.asarray(getattr(summary, k)) for k in (*SUMMARY, "arr_max")}
    for name, fs in zip(families, summary.families, strict=True):
        out[name] = tuple(np.asarray(v) for v in (fs.score, fs.alarm, fs.peaks, fs.sumsq))
    return out


def flat(out: dict) -> dict:
    """{name: array} with the family tuples spelled out."""
    res = {}
    for k, v in out.items():
        if isinstance(v, tuple):
            for part, a in zip(("score", "alarm", "peaks", "sumsq"), v, strict=True):
                res[f"{k}.{part}"] = np.asarray(a)
        else:
            res[k] = np.asarray(v)
    return res


def differences(engine: dict, floor: dict) -> dict:
    """Per output: (max relative difference, max absolute difference, lanes whose NaN-ness
    differs, fraction of entries bit for bit equal)."""
    e, f = flat(engine), flat(floor)
    out = {}
    for k in e:
        a, b = e[k].astype(np.float64), f[k].astype(np.float64)
        nan = np.isnan(a) != np.isnan(b)
        both = ~np.isnan(a) & ~np.isnan(b)
        d = np.abs(a - b)[both]
        scale = np.maximum(np.abs(a), np.abs(b))[both]
        rel = np.where(d > 0, d / np.where(scale > 0, scale, 1.0), 0.0)
        same = np.mean((e[k] == f[k]) | (np.isnan(a) & np.isnan(b)))
        out[k] = (
            float(rel.max(initial=0.0)),
            float(d.max(initial=0.0)),
            int(nan.sum()),
            float(same),
        )
    return out


def _fetch(out):
    return jax.tree.map(np.asarray, out)


def cases(lanes: int, pass_lanes: int, spreads=None, attribute=True, per_family=False):
    """{case: (engine callable, floor callable)} on one table of scenarios (the noise-free
    case: the same table with σ = 0), both compiled; each callable returns its outputs."""
    runners = engine_runners(lanes, spreads, per_family)
    study, model, _ = runners["noisy"]
    table = generate_scenarios(study, model, lanes)
    quiet = dataclasses.replace(table, noise=np.zeros_like(table.noise))
    out = {}
    for name, (st, md, runner) in runners.items():
        if name not in ("noisy", "noise-free") and not attribute:
            continue
        tab = quiet if name == "noise-free" else table
        lay, args = floor_inputs(st, md, runner, tab, lanes)
        floor = make_floor(dataclasses.replace(lay, pass_lanes=pass_lanes))

        def eng(runner=runner, tab=tab, fams=lay.families):
            return engine_outputs(runner.run(tab, 0, lanes), fams)

        def flo(floor=floor, args=args):
            return _fetch(floor(*args))

        t0 = time.perf_counter()
        eng()
        t1 = time.perf_counter()
        flo()
        t2 = time.perf_counter()
        print(f"first run (compile) {name}: engine {t1 - t0:.1f} s, floor {t2 - t1:.1f} s")
        out[name] = (eng, flo)
    return out


def timings(cs: dict, runs: int) -> dict:
    """{case: (engine s, floor s)}: the minimum of ``runs`` warm runs, interleaved."""
    best = {k: [np.inf, np.inf] for k in cs}
    for _ in range(runs):
        for name, fns in cs.items():
            for i, fn in enumerate(fns):
                t0 = time.perf_counter()
                fn()
                best[name][i] = min(best[name][i], time.perf_counter() - t0)
    return best


def print_differences(title: str, cs: dict) -> None:
    print(f"\n{title}\n")
    print("| output | case | max rel. diff | max abs. diff | NaN mismatches | bit-equal |")
    print("|---|---|---:|---:|---:|---:|")
    for name, (eng, flo) in cs.items():
        for k, (rel, ab, nan, same) in differences(eng(), flo()).items():
            print(f"| {k} | {name} | {rel:.2e} | {ab:.2e} | {nan} | {same:.4f} |")


def calibrated_spreads(eng_out: dict, n_steps: int):
    """Spreads and thresholds that make the CUSUM and the moving mean do something: each
    component's healthy RMS increment (``sumsq`` of the lanes without an R_d alarm), a
    CUSUM threshold of 5 spreads, and the median of the ARRs' normalised moving-mean scores
    (half the lanes alarm)."""
    healthy = np.isnan(eng_out["alarm"])
    spread = {}
    for name in ("state", "arr"):
        sumsq = eng_out[name][3][:, healthy]
        spread[name] = np.sqrt(np.mean(sumsq, axis=1) / (n_steps + 1))
    arr_thr = np.median((eng_out["arr"][2] / spread["arr"][:, None]).max(axis=0))
    state, arr = (tuple(map(float, spread[k])) for k in ("state", "arr"))
    return state, 5.0, arr, float(arr_thr)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lanes", type=int, default=2048)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--pass-lanes", type=int, default=64)
    ap.add_argument("--no-attribution", action="store_true")
    ap.add_argument("--per-family", action="store_true", help="attribute by family too")
    a = ap.parse_args()
    print(f"{jax.device_count()} devices; {a.lanes} lanes; floor passes of {a.pass_lanes}")
    cs = cases(a.lanes, a.pass_lanes, attribute=not a.no_attribution, per_family=a.per_family)
    best = timings(cs, a.runs)
    print(f"\ndc_motor_sensed, families mean/cusum, {a.lanes} lanes, min of {a.runs} warm runs\n")
    print("| case | engine s | floor s | engine/floor throughput |")
    print("|---|---:|---:|---:|")
    for name, (te, tf) in best.items():
        print(f"| {name} | {te:.3f} | {tf:.3f} | {tf / te:.2f}× |")
    print_differences("Floor against engine, uncalibrated (spreads 1, family thresholds ∞)", cs)
    # The same kernels with finite spreads and thresholds (array data: no recompile).
    spreads = calibrated_spreads(cs["noisy"][0](), 10000)
    print(f"\nspreads (state), threshold, spreads (ARR), threshold: {spreads}")
    cal = cases(a.lanes, a.pass_lanes, spreads=spreads, attribute=False)
    for name, (eng, _) in cal.items():
        out = eng()
        alarms = {f: int(np.sum(~np.isnan(out[f][1]))) for f in ("energy", "state", "arr")}
        print(f"{name}: lanes alarmed per family {alarms}")
    print_differences("Floor against engine, finite spreads and thresholds", cal)


if __name__ == "__main__":
    main()
