"""What users would write instead, on the benchmark workload (the same scenarios as
``floor.py``): (a) a scipy ``solve_ivp`` loop over scenarios with numpy residuals, and (b) a
numpy batch RK4 integrator (states × batch) with numpy noise and residuals.

``python benchmarks/baselines.py scipy|numpy N [--no-noise]`` prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from floor import DT, NOMINAL, T_END, VA, VE, workload

N_STEPS = int(round(T_END / DT))


def theta(t, idx, target, t0, t1, kind):
    """Plant parameters (7, B) at time t."""
    th = np.repeat(NOMINAL[:, None], idx.size, axis=1)
    ramp = np.clip((t - t0) / np.maximum(t1 - t0, 1e-12), 0, 1)
    s = np.where(kind == 0, (t >= t0).astype(float), ramp)
    rows = np.maximum(idx, 0)
    hit = idx >= 0
    cols = np.nonzero(hit)[0]
    th[rows[hit], cols] += s[hit] * (target[hit] - th[rows[hit], cols])
    return th


def rhs(x, th):
    a, p, e = x
    Ra, La, k, J, b, Re, Le = th
    ia, w, ie = a / La, p / J, e / Le
    g = k * e
    return np.array([VA - Ra * ia - g * w, g * ia - b * w, VE - Re * ie])


def residual_scores(xs, ys, rng, noise):
    """xs: (T+1, 3, B) plant states, ys: (T+1, 2, B) outputs → max |R_d| per scenario."""
    if noise:
        xs = xs + 1e-3 * rng.standard_normal(xs.shape)
        ys = ys + 1e-3 * rng.standard_normal(ys.shape)
    Ra, La, k, J, b, Re, Le = NOMINAL
    a, p, e = xs[:, 0], xs[:, 1], xs[:, 2]
    g = VA * ys[:, 0] + VE * ys[:, 1] - (Ra * (a / La) ** 2 + b * (p / J) ** 2 + Re * (e / Le) ** 2)
    E = np.concatenate([np.zeros((1, g.shape[1])), np.cumsum(DT / 2 * (g[1:] + g[:-1]), axis=0)])
    H = 0.5 * (a * a / La + p * p / J + e * e / Le)
    return np.max(np.abs(E - (H - H[0])), axis=0)


def run_scipy(n, noise):
    from scipy.integrate import solve_ivp

    idx, target, t0, t1, kind = workload(n)
    rng = np.random.default_rng(0)
    ts = np.arange(N_STEPS + 1) * DT
    scores = []
    for i in range(n):
        sl = [np.array([v[i]]) for v in (idx, target, t0, t1, kind)]
        j, tgt, a0, a1, kd = int(idx[i]), target[i], t0[i], t1[i], kind[i]

        def f(t, x, j=j, tgt=tgt, a0=a0, a1=a1, kd=kd):
            th = list(NOMINAL)
            if j >= 0:
                s = float(t >= a0) if kd == 0 else min(max((t - a0) / (a1 - a0), 0.0), 1.0)
                th[j] += s * (tgt - th[j])
            Ra, La, k, J, b, Re, Le = th
            ia, w, ie = x[0] / La, x[1] / J, x[2] / Le
            g = k * x[2]
            return [VA - Ra * ia - g * w, g * ia - b * w, VE - Re * ie]

        # Integrate piecewise between the fault instants (the right-hand side jumps there).
        cuts = sorted({0.0, T_END, *(v for v in (a0, a1 if kd else a0) if 0 < v < T_END)})
        xs, x = [], np.zeros(3)
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            te = ts[(ts >= a) & (ts < b)]
            sol = solve_ivp(f, (a, b), x, t_eval=np.r_[te, b], rtol=1e-8, atol=1e-10)
            xs.append(sol.y[:, :-1])
            x = sol.y[:, -1]
        xs = np.concatenate(xs + [x[:, None]], axis=1)
        th = theta(ts, *[np.repeat(v, ts.size) for v in sl])
        ys = np.stack([xs[0] / th[1], xs[2] / th[6]])
        scores.append(residual_scores(xs.T[:, :, None], ys.T[:, :, None], rng, noise)[0])
    return np.asarray(scores)


def run_numpy(n, noise, chunk=2048):
    idx, target, t0, t1, kind = workload(n)
    rng = np.random.default_rng(0)
    out = []
    for lo in range(0, n, chunk):
        sl = [v[lo : lo + chunk] for v in (idx, target, t0, t1, kind)]
        B = sl[0].size
        x = np.zeros((3, B))
        Ra, La, k, J, b, Re, Le = NOMINAL
        E = np.zeros(B)
        mx = np.zeros(B)

        def meas(x, th):
            y = np.stack([x[0] / th[1], x[2] / th[6]])
            if noise:
                return x + 1e-3 * rng.standard_normal(x.shape), y + 1e-3 * rng.standard_normal(
                    y.shape
                )
            return x, y

        def g_h(xm, ym):
            a, p, e = xm
            g = (
                VA * ym[0]
                + VE * ym[1]
                - (Ra * (a / La) ** 2 + b * (p / J) ** 2 + Re * (e / Le) ** 2)
            )
            return g, 0.5 * (a * a / La + p * p / J + e * e / Le)

        xm, ym = meas(x, theta(0.0, *sl))
        g0, h0 = g_h(xm, ym)
        for step in range(1, N_STEPS + 1):
            t = (step - 1) * DT
            th, thm, the = (theta(t, *sl), theta(t + DT / 2, *sl), theta(t + DT, *sl))
            k1 = rhs(x, th)
            k2 = rhs(x + DT / 2 * k1, thm)
            k3 = rhs(x + DT / 2 * k2, thm)
            k4 = rhs(x + DT * k3, the)
            x = x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            xm, ym = meas(x, the)
            g, h = g_h(xm, ym)
            E += DT / 2 * (g0 + g)
            g0 = g
            mx = np.maximum(mx, np.abs(E - (h - h0)))
        out.append(mx)
    return np.concatenate(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("which", choices=["scipy", "numpy"])
    ap.add_argument("n", type=int)
    ap.add_argument("--no-noise", action="store_true")
    a = ap.parse_args()
    t = time.perf_counter()
    s = (run_scipy if a.which == "scipy" else run_numpy)(a.n, not a.no_noise)
    print(
        json.dumps(
            {"scenarios": a.n, "seconds": time.perf_counter() - t, "mean_score": float(np.mean(s))}
        )
    )


if __name__ == "__main__":
    main()
