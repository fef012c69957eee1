"""How fast can any detector see the friction rig's fault? Matched-filter and oracle bounds.

The friction rig (studies/friction_rig.toml): friction 1 → 10 at 10 s. In the accelerometer's
ARR g = τ − J·a − b·ω the fault adds Δb·ω(t) to white noise of σ_r = √((J·σ_a)² + (b·σ_ω)²)
per sample. Two parts:

**Analytic matched filter** (noise-free ω, no process noise). A detector that knew the
fault's exact signature s_k = Δb·ω_k would test Σ s_k·g_k / (σ_r·√Σ s_k²) ~ N(d(t), 1), with
d(t) = √Σ_{k ≤ t} s_k² / σ_r, and detect half the faults when d(t) reaches its threshold z:
knowing the onset, one look, z = Φ⁻¹(1 − α) (a lower bound for every detector); not knowing
it, α held over a run's N samples by Bonferroni, z = Φ⁻¹(1 − α/N) (conservative).

**Monte Carlo** (the rig with its process noise, ``--runs`` healthy and faulty runs, each
detector's threshold the (1 − α) quantile of its score on the healthy runs, its false-alarm
rate measured on a fresh healthy set). The rig is linear, so it is simulated exactly (zero-
order hold of the square-wave torque, whose edges fall on samples; the process noise's
increments integrated with the same kernel), independently of jfdi's plant. Three detectors
of the accelerometer ARR, from the one a study can run to the best one possible:

- ``cusum``: the two-sided CUSUM of g/σ_r with ``--drift`` (what ``[detector.arr]
  statistic = "cusum"`` computes; it knows nothing of the fault);
- ``glr``: the generalised likelihood ratio for g = θ·ω_k + noise with unknown size θ and
  unknown onset within the last second, max_m (Σ_{j ≥ m} ω_j·g_j)² / (σ_r²·Σ_{j ≥ m} ω_j²),
  given the *true* speed ω as its regressor (an oracle: the sensors give ω only with
  σ_ω = 0.01 against |ω| ≤ 0.03);
- ``lorden``: the CUSUM of the log-likelihood ratio of the exact fault (size Δb and the true
  ω), max(0, S + (s_k·g_k − s_k²/2)/σ_r²), s_k = Δb·ω_k: the optimal detector of a known
  change at an unknown time (Lorden, Moustakides) — a bound for every detector;
- ``directed``: the same CUSUM built from the sensors only, for a fault designed in advance
  (this study's Δb) and ω estimated by fusing the encoder with the accelerometer (the steady-
  state Kalman filter of ω_k = ω_{k−1} + a_k·dt read through w, a complementary filter of
  time constant ≈ dt/K ≈ 1 s). Realisable, but a detector of one fault of one size: a
  residual family's statistic knows neither.

``python benchmarks/friction_bound.py [--alpha 0.01 0.02] [--runs 2000] [--drift 0.5]``
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.stats import norm

import jfdi


def analytic(omega, tau, sigma_r, delta_b, alphas, n):
    """The matched filter's median delays (noise-free ω after the onset)."""
    d = np.sqrt(np.cumsum((delta_b * omega) ** 2)) / sigma_r
    for alpha in alphas:
        for label, z in (
            ("onset known, one look", norm.isf(alpha)),
            (f"onset unknown, {n} looks (Bonferroni)", norm.isf(alpha / n)),
        ):
            k = int(np.argmax(d >= z))
            print(f"  α = {alpha:g}, {label}: z = {z:.2f}, median delay ≥ {tau[k]:.2f} s")


def simulate(rng, runs, torque, rig, faulty):
    """The true speed ω, the ARR g = τ − J·a − b·w and ω fused from the readings w and a
    (:func:`fused`), each (samples, runs)."""
    J, b, b_fault, onset_k, dt, sigma, process = rig
    n = torque.shape[0]
    p = np.zeros(runs)
    omega, g, ws, acc = (np.empty((n, runs)) for _ in range(4))
    for k in range(n):
        bk = b_fault if faulty and k >= onset_k else b
        om = p / J
        w = om + sigma * rng.standard_normal(runs)
        a = (torque[k] - bk * om) / J + sigma * rng.standard_normal(runs)
        omega[k], g[k], ws[k], acc[k] = om, torque[k] - J * a - b * w, w, a
        # dp = (τ − b·p/J) dt + process dW, exactly over one step (τ constant over it).
        decay = np.exp(-bk * dt / J)
        mean = decay * p + (J / bk) * (1.0 - decay) * torque[k]
        spread = process * np.sqrt(J * (1.0 - decay**2) / (2.0 * bk))
        p = mean + spread * rng.standard_normal(runs)
    return omega, g, fused(ws, acc, dt, sigma, sigma)


def cusum(g, sigma_r, drift, **_):
    up = down = np.zeros(g.shape[1])
    out = np.empty_like(g)
    for k, z in enumerate(g / sigma_r):
        up, down = np.maximum(0.0, up + z - drift), np.maximum(0.0, down - z - drift)
        out[k] = np.maximum(up, down)
    return out


def glr(g, sigma_r, omega, window, **_):
    zero = np.zeros((1, g.shape[1]))
    sxy = np.vstack([zero, np.cumsum(omega * g, 0)])
    sxx = np.vstack([zero, np.cumsum(omega * omega, 0)])
    out = np.empty_like(g)
    for k in range(g.shape[0]):
        lo = max(0, k + 1 - window)
        num, den = sxy[k + 1] - sxy[lo : k + 1], sxx[k + 1] - sxx[lo : k + 1]
        out[k] = (num**2 / np.maximum(den, 1e-300)).max(0) / sigma_r**2
    return out


def fused(w, a, dt, sigma_w, sigma_a):
    """ω from the readings of ω and dω/dt: the steady-state Kalman filter of the random walk
    ω_k = ω_{k−1} + a_k·dt (variance q = (σ_a·dt)² per step) observed through w (σ_w²)."""
    q, r = (sigma_a * dt) ** 2, sigma_w**2
    prior = (q + np.sqrt(q * q + 4 * q * r)) / 2
    gain = prior / (prior + r)
    out, est = np.empty_like(w), w[0]
    for k in range(w.shape[0]):
        est = w[0] if k == 0 else est + a[k] * dt + gain * (w[k] - est - a[k] * dt)
        out[k] = est
    return out


def lorden(g, sigma_r, omega, delta_b, **_):
    s = np.zeros(g.shape[1])
    out = np.empty_like(g)
    for k in range(g.shape[0]):
        sig = delta_b * omega[k]
        s = np.maximum(0.0, s + (sig * g[k] - 0.5 * sig * sig) / sigma_r**2)
        out[k] = s
    return out


def monte_carlo(args, torque, rig, sigma_r, delta_b):
    rng = np.random.default_rng(args.seed)
    dt, onset_k = rig[4], rig[3]
    sets = {
        name: simulate(rng, args.runs, torque, rig, faulty)
        for name, faulty in (("calibration", False), ("healthy", False), ("faulty", True))
    }
    options = dict(sigma_r=sigma_r, drift=args.drift, window=int(round(1.0 / dt)), delta_b=delta_b)
    print(f"\nMonte Carlo, {args.runs} runs per set (calibration, healthy, faulty):")
    print("| detector | α | false-alarm rate | detection rate | median / p90 delay (s) |")
    print("|---|---:|---:|---:|---:|")
    detectors = (
        ("cusum", cusum, 0),
        ("glr", glr, 0),
        ("lorden", lorden, 0),
        ("directed", lorden, 2),
    )
    for name, stat, speed in detectors:
        streams = {key: stat(s[1], omega=s[speed], **options) for key, s in sets.items()}
        for alpha in args.alpha:
            thr = np.quantile(streams["calibration"].max(0), 1.0 - alpha)
            far = float((streams["healthy"].max(0) > thr).mean())
            hit = streams["faulty"] > thr
            first = np.where(hit.any(0), hit.argmax(0), -1)
            det = first >= onset_k
            delay = (first[det] - onset_k) * dt
            med, p90 = (np.median(delay), np.quantile(delay, 0.9)) if det.any() else (np.nan,) * 2
            print(f"| {name} | {alpha:g} | {far:.2%} | {det.mean():.2%} | {med:.2f} / {p90:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--alpha", type=float, nargs="+", default=[0.01, 0.02], help="FAR per run")
    ap.add_argument("--runs", type=int, default=2000, help="Monte Carlo runs per set")
    ap.add_argument("--drift", type=float, default=0.5, help="the CUSUM's drift")
    ap.add_argument("--seed", type=int, default=14)
    args = ap.parse_args()
    study = jfdi.load_study("friction_rig")
    model = jfdi.load_model(study.model)
    onset, dt, sigma = study.onset[0], study.dt, study.noise[0]
    magnitude = study.magnitude[0]
    nominal = {k: float(v) for k, v in model.params.items()}
    J, b = nominal["J"], nominal["friction"]
    fault = jfdi.FaultSpec("friction", b * (1 + magnitude), t0=onset)
    run = jfdi.run_single(
        model, [fault], t_end=study.t_end, dt=dt, threshold=1e9, iso_thresholds=[1e9]
    )
    t, p = np.asarray(run.trajectory["t"]), np.asarray(run.trajectory["x"][:, 0])
    torque = np.asarray(run.trajectory["u"][:, 0])
    factors = dict(zip(model.detector_names, np.asarray(model.detector_noise), strict=True))
    if set(factors.values()) != {1.0}:
        raise SystemExit("friction_bound assumes unit noise factors on w and a")
    sigma_r = np.hypot(J * sigma, b * sigma)
    after = t >= onset
    omega = p / J
    print(f"friction rig: ω at the onset {omega[after][0]:+.4f} rad/s, σ_r = {sigma_r:.4f} N·m")
    print("Analytic matched filter (noise-free ω after the onset):")
    analytic(omega[after], t[after] - onset, sigma_r, b * magnitude, args.alpha, len(t))
    rig = (J, b, b * (1 + magnitude), int(round(onset / dt)), dt, sigma, study.process[0])
    monte_carlo(args, torque, rig, sigma_r, b * magnitude)


if __name__ == "__main__":
    main()
