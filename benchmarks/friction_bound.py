"""How fast can any detector see the friction rig's fault? A matched-filter bound.

The friction rig (studies/friction_rig.toml): friction 1 → 10 at 10 s. In the accelerometer's
ARR τ − J·a − b·ω the fault adds Δb·ω(t) to white noise of σ_r = √((J·σ_a)² + (b·σ_ω)²) per
sample. A detector that knew the fault's exact signature s_k = Δb·ω_k (the noise-free ω after
the onset) would test the matched statistic Σ s_k·r_k / (σ_r·√Σ s_k²) ~ N(d(t), 1), with
d(t) = √Σ_{k ≤ t} s_k² / σ_r. It detects half the faults by the time d(t) reaches its
threshold z:

- knowing the onset too, one look: z = Φ⁻¹(1 − α). A lower bound on the median delay of
  any detector on this rig at false-alarm rate α;
- not knowing the onset, holding α over the N samples of a run: z = Φ⁻¹(1 − α/N)
  (Bonferroni: conservative, the looks are correlated). The oracle's delay at that
  threshold; its exact one lies between the two.

A real detector knows neither the onset nor the signature (here ω's sign and size after the
onset, which changes sign every half period).

``python benchmarks/friction_bound.py [--alpha 0.02]``
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.stats import norm

import jfdi


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--alpha", type=float, default=0.02, help="false-alarm rate per run")
    args = ap.parse_args()
    study = jfdi.load_study("friction_rig")
    model = jfdi.load_model(study.model)
    onset, dt, sigma = study.onset[0], study.dt, study.noise[0]
    magnitude = study.magnitude[0]
    nominal = {k: float(v) for k, v in model.params.items()}
    fault = jfdi.FaultSpec("friction", nominal["friction"] * (1 + magnitude), t0=onset)
    run = jfdi.run_single(
        model, [fault], t_end=study.t_end, dt=dt, threshold=1e9, iso_thresholds=[1e9]
    )
    t, p = run.trajectory["t"], run.trajectory["x"][:, 0]
    omega = p / nominal["J"]
    after = t >= onset
    signature = nominal["friction"] * magnitude * omega[after]  # Δb·ω (N·m)
    factors = dict(zip(model.detector_names, np.asarray(model.detector_noise), strict=True))
    sigma_r = np.hypot(
        nominal["J"] * sigma * factors["a"], nominal["friction"] * sigma * factors["w"]
    )
    d = np.sqrt(np.cumsum(signature**2)) / sigma_r
    tau = t[after] - onset
    n = len(t)
    print(f"friction rig: ω at the onset {omega[after][0]:+.4f} rad/s, σ_r = {sigma_r:.4f} N·m")
    for label, z in (
        ("onset known, one look", norm.isf(args.alpha)),
        (f"onset unknown, {n} looks (Bonferroni)", norm.isf(args.alpha / n)),
    ):
        k = int(np.argmax(d >= z))
        print(f"  {label}: z = {z:.2f}, median delay ≥ {tau[k]:.2f} s")


if __name__ == "__main__":
    main()
