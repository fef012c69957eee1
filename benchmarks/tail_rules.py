"""Tail-model rules compared offline on the pools `benchmarks/tail.py --scores FILE` saves:
for each rule, the point threshold of each of the 20 calibration sets (1 000 runs each) at
10⁻³, 10⁻⁴ and 10⁻⁵, and the false-alarm rate it delivers on the pool's fresh runs, as a
ratio to the target (set 1, the geometric and arithmetic means over the sets, and how many
sets land within 2×). The rules differ only in the shape of the generalised Pareto tail:

- ``kept``: the library's (exponential unless a likelihood-ratio test rejects shape 0 at 5 %);
- ``LR 20 %``: the same test at 20 %;
- ``free``: the maximum-likelihood shape;
- ``exponential``: shape 0 always;
- ``halved``: the maximum-likelihood shape shrunk halfway to 0 (scale refitted);
- ``Weibull 1|2``: not a GPD: an exponential tail of score^k above level^k, k = 1 (the
  exponential tail) or k = 2 (a Gaussian-type tail), whichever has the larger likelihood.

It also prints, per pool, the log-likelihood of k = 2 over k = 1 on each set's excesses:
how well 1 000 runs tell the two tail types apart.

    python benchmarks/tail.py --study bench_dc_motor --fresh 1000000 --scores motor.npy
    python benchmarks/tail_rules.py motor.npy rig.npy
"""

from __future__ import annotations

import math
import sys

import numpy as np
from scipy import optimize

from jfdi._stats import tail as T

RULES = ("kept", "LR 20 %", "free", "exponential", "halved", "Weibull 1|2")
TARGETS = (1e-3, 1e-4, 1e-5)
CHI2_80 = 1.642  # the 80 % quantile of χ²(1)


def _weibull_loglik(x: np.ndarray, level: float, k: float) -> float:
    """Log-likelihood of scores x > level whose x^k − level^k are exponential (scale fitted)."""
    t = x**k - level**k
    tau = t.mean()
    return float(np.sum(-np.log(tau) - t / tau + np.log(k) + (k - 1) * np.log(x)))


def weibull_gain(cal: np.ndarray) -> float:
    """The log-likelihood of the k = 2 tail over the k = 1 tail on a set's excesses."""
    s = np.sort(cal)[::-1]
    level, y = T._level(s, T.TOP_FRACTION, T.MIN_EXCEEDANCES)
    return _weibull_loglik(y + level, level, 2.0) - _weibull_loglik(y + level, level, 1.0)


def threshold(cal: np.ndarray, q: float, rule: str) -> float:
    s = np.sort(cal)[::-1]
    level, y = T._level(s, T.TOP_FRACTION, T.MIN_EXCEEDANCES)
    zeta = y.size / s.size
    if rule == "Weibull 1|2":
        k = 2.0 if weibull_gain(cal) > 0 else 1.0
        tau = float(((y + level) ** k - level**k).mean())
        return (level**k - tau * math.log(q / zeta)) ** (1 / k)
    mle, mle_scale = T._fit_excesses(y)
    scale0 = float(y.mean())
    lr = max(2 * (T._gpd_loglik(y, mle, mle_scale) - T._gpd_loglik(y, 0.0, scale0)), 0.0)
    if rule == "kept":
        shape, scale = (0.0, scale0) if lr < T.CHI2_95 else (mle, mle_scale)
    elif rule == "LR 20 %":
        shape, scale = (0.0, scale0) if lr < CHI2_80 else (mle, mle_scale)
    elif rule == "free":
        shape, scale = mle, mle_scale
    elif rule == "exponential":
        shape, scale = 0.0, scale0
    else:  # halved
        shape = mle / 2
        res = optimize.minimize_scalar(
            lambda ls: -T._gpd_loglik(y, shape, math.exp(ls)),
            bounds=(math.log(scale0) - 5, math.log(scale0) + 5),
            method="bounded",
        )
        scale = math.exp(res.x)
    return level + T._quantile(q / zeta, shape, scale)


def main(paths, sets: int = 20, cal: int = 1000):
    for path in paths:
        pool = np.load(path, allow_pickle=False)[:-1]  # the last entry is the pool's seconds
        fresh = pool[sets * cal :]
        print(f"\n**{path}**: {fresh.size:,} fresh runs; ratio of the delivered rate to the target")
        gain = [weibull_gain(pool[j * cal : (j + 1) * cal]) for j in range(sets)]
        print(f"log-likelihood of k = 2 over k = 1: {np.round(np.sort(gain), 2).tolist()}")
        print("\n| rule | target | set 1 | geometric mean | mean | within 2× |")
        print("|---|---|---:|---:|---:|---:|")
        for rule in RULES:
            for q in TARGETS:
                r = np.array(
                    [
                        (fresh > threshold(pool[j * cal : (j + 1) * cal], q, rule)).mean()
                        for j in range(sets)
                    ]
                )
                geo = math.exp(np.mean(np.log(np.maximum(r, 0.5 / fresh.size)))) / q
                within = int(((r >= q / 2) & (r <= 2 * q)).sum())
                cells = [rule, f"{q:g}", f"{r[0] / q:.2f}", f"{geo:.2f}", f"{r.mean() / q:.2f}"]
                print("| " + " | ".join(cells) + f" | {within}/{sets} |")


if __name__ == "__main__":
    main(sys.argv[1:])
