"""Thresholds at small false-alarm rates: which rule sets a threshold, and the
peaks-over-threshold tail fit that reaches rates the calibration runs alone cannot.

**The rule** (``[detector] threshold_method``): ``"empirical"`` takes the smallest healthy
score whose rate on the calibration runs is at most the target (an order statistic); it
can only deliver the target where at least ``EMPIRICAL_ABOVE`` = 2 calibration runs lie
above the threshold, i.e. calibration × target ≥ 2. ``"tail"`` fits a generalised Pareto
distribution (GPD) to the largest healthy scores. ``"auto"`` is empirical where it can
deliver the target, else tail.

**The fit.** With n healthy scores sorted, the level t is the (k+1)-th largest, k =
``TOP_FRACTION`` × n (the top 10 %); the N_t scores above t give excesses y = score − t,
fitted by maximum likelihood (``scipy.stats.genpareto``, location 0, polished on the full
likelihood below); the threshold uses the exponential tail (γ = 0) unless a
likelihood-ratio test rejects γ = 0 at 5 % (``_fit_model`` says why). The exceedance
probability ζ = N_t/n is binomial; together they give P(score > z) =
ζ·(1 + γ(z − t)/σ)^(−1/γ), and the threshold for rate q is z_q = t + (σ/γ)[(q/ζ)^(−γ) − 1]
(γ → 0: t − σ·ln(q/ζ)).

**Intervals** are profile likelihood (χ²₁, 95 %, γ free) on the full likelihood
N_t·ln ζ + (n − N_t)·ln(1 − ζ) + Σ ln gpd(y; γ, σ): for the threshold z_q, and for the
rate the fit predicts at a given threshold.

**A bad fit is refused** (:class:`BadFit`, one line), never a NaN: fewer than
``MIN_EXCEEDANCES`` excesses (n < 300 at the top 10 %), a shape outside ``SHAPE_RANGE``
(|γ| ≤ 0.5: beyond, the likelihood is irregular or the tail is heavier than any residual's
maximum should be), a Kolmogorov–Smirnov p-value of the excesses against the fitted GPD
below ``GOF_P_MIN`` (with fitted parameters the p-value is optimistic: a screen, not a
proof), or an unstable level: the fit on the top ``STABILITY_FRACTION`` (5 %) must put its
threshold inside the top-10 % fit's 95 % interval.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

METHODS = ("auto", "empirical", "tail")
MIN_TARGET = 1e-6  # the smallest target_false_alarm a study may ask for
EMPIRICAL_ABOVE = 2  # calibration runs above an empirical threshold, at least
TOP_FRACTION = 0.10
STABILITY_FRACTION = 0.05
MIN_EXCEEDANCES = 30
SHAPE_RANGE = (-0.5, 0.5)
GOF_P_MIN = 0.01
CHI2_95 = 3.841458820694124  # χ²₁ 95 % quantile
SCORES_KEPT = 1000  # the largest healthy scores a fit keeps (for the figure)


class BadFit(ValueError):
    """A tail fit that cannot be trusted; the message is one line saying why."""


def runs_needed(target: float) -> int:
    """The calibration runs the empirical rule needs for ``target``: calibration × target ≥ 2."""
    return int(math.ceil(EMPIRICAL_ABOVE / target * (1 - 1e-12)))


def tail_runs_needed() -> int:
    """The calibration runs a tail fit needs: ``MIN_EXCEEDANCES`` above the top-10 % level."""
    return int(math.ceil(MIN_EXCEEDANCES / TOP_FRACTION - 1e-9))


def resolve_method(method: str, runs: int, target: float) -> str:
    """``"empirical"`` or ``"tail"``: ``method`` itself, or for ``"auto"`` empirical where
    ``runs`` × ``target`` ≥ 2 (at least two calibration runs above the threshold), else tail."""
    if method != "auto":
        return method
    return "empirical" if runs >= runs_needed(target) else "tail"


def _gpd_loglik(y: np.ndarray, shape: float, scale: float) -> float:
    if not scale > 0:
        return -math.inf
    if abs(shape) < 1e-9:
        return -y.size * math.log(scale) - float(y.sum()) / scale
    w = 1 + shape * y / scale
    if np.any(w <= 0):
        return -math.inf
    return -y.size * math.log(scale) - (1 + 1 / shape) * float(np.log(w).sum())


def _loglik(y, n, shape, scale, zeta) -> float:
    """The full likelihood: N_t of n above the level (binomial ζ) and their GPD excesses."""
    if not 0 < zeta < 1:
        return -math.inf
    k = y.size
    return k * math.log(zeta) + (n - k) * math.log1p(-zeta) + _gpd_loglik(y, shape, scale)


def _survival(x, shape, scale) -> float:
    """P(excess > x) under the GPD (0 beyond a bounded tail's end)."""
    if abs(shape) < 1e-9:
        return math.exp(-x / scale)
    w = 1 + shape * x / scale
    return 0.0 if w <= 0 else w ** (-1 / shape)


def exceedance(z, fit: dict) -> np.ndarray:
    """The fitted P(score > z) at scores ``z`` at or above the level, from a fit's record
    (:meth:`TailFit.to_dict`)."""
    zeta = fit["exceedances"] / fit["runs"]
    x = np.maximum(np.asarray(z, float) - fit["level"], 0.0)
    return np.array([zeta * _survival(v, fit["shape"], fit["scale"]) for v in x.ravel()])


def _quantile(q_over_zeta, shape, scale) -> float:
    """The excess whose GPD survival is ``q_over_zeta``."""
    if abs(shape) < 1e-9:
        return -scale * math.log(q_over_zeta)
    return scale / shape * (q_over_zeta ** (-shape) - 1)


def _maximise(f, x0) -> tuple[float, np.ndarray]:
    from scipy import optimize  # here: a study file's checks import this module

    def cost(x):
        try:
            v = f(x)
        except (OverflowError, ZeroDivisionError, ValueError):  # far outside: no likelihood
            return math.inf
        return -v if math.isfinite(v) else math.inf

    with np.errstate(all="ignore"):  # -inf outside the support: Nelder-Mead steps back
        r = optimize.minimize(
            cost, x0, method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-9}
        )
    return -float(r.fun), r.x


def _interval(profile, best: float, v_hat: float, lo_edge: float, log: bool) -> tuple:
    """The values v where 2(ℓ̂ − ℓ_p(v)) = χ²₁(95 %) either side of ``v_hat`` (on a log
    scale where ``log``; ``lo_edge``, the smallest possible, where the profile never falls
    far enough below it; ``inf`` above)."""
    from scipy import optimize

    def g(u):
        v = math.exp(u) if log else u
        return 2 * (best - profile(v)) - CHI2_95

    # The profile at its own estimate is the maximum (up to the optimiser's tolerance).
    best = max(best, profile(v_hat))
    u_hat = math.log(v_hat) if log else v_hat
    out = []
    for side in (-1, 1):
        step = 0.25 if log else 0.25 * (v_hat - lo_edge)
        u_in, found = u_hat, None
        for _ in range(40):
            u = u_hat + side * step
            if side < 0 and not log and u <= lo_edge:
                u = lo_edge + (u_in - lo_edge) / 2
            if g(u) > 0:
                found = u
                break
            u_in, step = u, step * 2
        if found is None:
            out.append(lo_edge if side < 0 else math.inf)
            continue
        u = optimize.brentq(g, min(u_in, found), max(u_in, found), xtol=1e-10, rtol=1e-6)
        out.append(math.exp(u) if log else u)
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class TailFit:
    """A GPD fit to the healthy scores above ``level``: ``shape`` γ, ``scale`` σ,
    ``exceedances`` N_t of ``runs`` n, the ``threshold`` at ``target`` with its profile
    interval ``threshold_ci95``, ``goodness_of_fit`` and the largest scores (``scores``)."""

    shape: float
    scale: float
    level: float
    exceedances: int
    runs: int
    target: float
    threshold: float
    threshold_ci95: tuple[float, float]
    goodness_of_fit: dict
    scores: tuple[float, ...]
    loglik: float

    @property
    def zeta(self) -> float:
        return self.exceedances / self.runs

    def rate(self, z: float) -> float:
        """The false-alarm rate the fit predicts at threshold ``z`` (at or above the level)."""
        return self.zeta * _survival(max(z - self.level, 0.0), self.shape, self.scale)

    def rate_ci95(self, z: float) -> tuple[float, float]:
        """The profile-likelihood 95 % interval of the rate at threshold ``z``."""
        y, n, x = self._excesses(), self.runs, max(z - self.level, 0.0)

        def profile(p):
            def f(v):
                scale = math.exp(v[1])
                s = _survival(x, v[0], scale)
                return -math.inf if s <= 0 else _loglik(y, n, v[0], scale, p / s)

            return _maximise(f, np.array([self.shape, math.log(self.scale)]))[0]

        p_hat = self.rate(z)
        if not p_hat > 0:
            return (0.0, 0.0)
        return _interval(profile, self.loglik, p_hat, 0.0, log=True)

    def _excesses(self) -> np.ndarray:
        s = np.asarray(self.scores)
        return s[: self.exceedances] - self.level

    def to_dict(self) -> dict:
        """The summary's ``tail`` entry of a family."""
        return {
            "shape": self.shape,
            "scale": self.scale,
            "level": self.level,
            "exceedances": self.exceedances,
            "runs": self.runs,
            "goodness_of_fit": self.goodness_of_fit,
        }


def _fit_excesses(y: np.ndarray) -> tuple[float, float]:
    """The GPD's (shape, scale) maximum-likelihood estimates for excesses ``y`` (scipy's,
    polished by Nelder–Mead on the same likelihood: scipy's optimiser stops early on some
    samples)."""
    from scipy import stats

    try:
        with np.errstate(all="ignore"):
            shape, _, scale = stats.genpareto.fit(y, floc=0)
    except (ValueError, RuntimeError, stats.FitError) as e:
        raise BadFit(f"the maximum-likelihood fit failed ({e})") from None
    if not (math.isfinite(shape) and math.isfinite(scale) and scale > 0):
        raise BadFit(f"the maximum-likelihood fit gave shape {shape}, scale {scale}")
    best, x = _maximise(lambda v: _gpd_loglik(y, v[0], math.exp(v[1])), [shape, math.log(scale)])
    if best >= _gpd_loglik(y, shape, scale):
        shape, scale = float(x[0]), math.exp(x[1])
    return float(shape), float(scale)


def _fit_model(y: np.ndarray) -> tuple[float, float, float, float, float]:
    """The tail model of excesses ``y``: (shape, scale) of the exponential (shape 0) unless a
    likelihood-ratio test against the unrestricted GPD rejects shape 0 at 5 %, then the
    GPD's; with the unrestricted (shape, scale) and the test statistic. The maxima of
    Gaussian noise lie in the Gumbel domain (shape 0); from ~100 excesses the unrestricted
    shape's spread (±0.1) and small-sample bias (about −0.03) put far thresholds too low
    (benchmarks/README.md, "Tail thresholds")."""
    mle, mle_scale = _fit_excesses(y)
    scale0 = float(y.mean())
    lr = max(2 * (_gpd_loglik(y, mle, mle_scale) - _gpd_loglik(y, 0.0, scale0)), 0.0)
    if lr < CHI2_95:
        return 0.0, scale0, mle, mle_scale, lr
    return mle, mle_scale, mle, mle_scale, lr


def _level(s: np.ndarray, fraction: float, minimum: int) -> tuple[float, np.ndarray]:
    """The level (the (k+1)-th largest of the descending ``s``, k = fraction·n) and the
    excesses above it; :class:`BadFit` with fewer than ``minimum``."""
    n = s.size
    k = int(round(fraction * n))
    level = float(s[k]) if k < n else float(s[-1])
    y = s[s > level] - level
    if y.size < minimum:
        need = int(math.ceil(minimum / fraction))
        raise BadFit(
            f"{y.size} healthy scores above the level (the top {fraction:.0%} of {n}); "
            f"the tail fit needs at least {minimum} (about {need} calibration runs)"
        )
    return level, y


def fit_tail(scores, target: float) -> TailFit:
    """The tail fit of healthy ``scores`` and its threshold at false-alarm rate ``target``
    (see the module); :class:`BadFit` where it cannot be trusted."""
    from scipy import stats

    s = np.sort(np.asarray(scores, float))[::-1]
    if not np.isfinite(s).all():
        raise BadFit("non-finite healthy scores")
    n = s.size
    level, y = _level(s, TOP_FRACTION, MIN_EXCEEDANCES)
    zeta = y.size / n
    if not target < zeta:
        raise BadFit(f"the target {target:g} is not below the level's rate {zeta:g}")
    shape, scale, mle, mle_scale, lr = _fit_model(y)
    lo, hi = SHAPE_RANGE
    if not lo <= shape <= hi:
        raise BadFit(f"the fitted shape {shape:.3g} lies outside [{lo}, {hi}]")
    ks = stats.kstest(y, stats.genpareto(shape, 0, scale).cdf)
    gof = {"test": "Kolmogorov-Smirnov", "statistic": float(ks.statistic)}
    gof |= {"p_value": float(ks.pvalue), "shape_mle": mle, "likelihood_ratio_shape_0": lr}
    if ks.pvalue < GOF_P_MIN:
        raise BadFit(
            f"the excesses fail the goodness-of-fit test (Kolmogorov-Smirnov p = "
            f"{ks.pvalue:.2g} < {GOF_P_MIN})"
        )
    z = level + _quantile(target / zeta, shape, scale)
    best = _loglik(y, n, mle, mle_scale, zeta)  # the unrestricted maximum: the intervals'
    ci = _threshold_ci(y, n, level, target, shape, zeta, best, z)
    _check_stable(s, target, ci)
    if not (math.isfinite(z) and z > level):
        raise BadFit(f"the fitted threshold {z} is not a finite number above the level")
    kept = tuple(float(v) for v in s[: max(SCORES_KEPT, y.size)])
    return TailFit(shape, scale, level, y.size, n, target, float(z), ci, gof, kept, best)


def _threshold_ci(y, n, level, target, shape, zeta, best, z) -> tuple[float, float]:
    """The profile-likelihood 95 % interval of the threshold z_q."""

    def profile(v):
        def f(w):
            g, zt = w[0], 1 / (1 + math.exp(-w[1]))
            if not zt > target:
                return -math.inf
            if abs(g) < 1e-9:
                scale = (v - level) / math.log(zt / target)
            else:
                scale = (v - level) * g / ((target / zt) ** (-g) - 1)
            return _loglik(y, n, g, scale, zt)

        return _maximise(f, np.array([shape, math.log(zeta / (1 - zeta))]))[0]

    return _interval(profile, best, z, level, log=False)


def _check_stable(s: np.ndarray, target: float, ci: tuple[float, float]) -> None:
    """The level is stable where the top-5 % fit's threshold lies in the top-10 % fit's
    95 % interval."""
    level, y = _level(s, STABILITY_FRACTION, MIN_EXCEEDANCES // 2)
    zeta = y.size / s.size
    if not target < zeta:
        return
    shape, scale = _fit_model(y)[:2]
    z = level + _quantile(target / zeta, shape, scale)
    if not ci[0] <= z <= ci[1]:
        raise BadFit(
            f"the level is unstable: the top-{STABILITY_FRACTION:.0%} fit's threshold "
            f"{z:.4g} lies outside the top-{TOP_FRACTION:.0%} fit's 95 % interval "
            f"[{ci[0]:.4g}, {ci[1]:.4g}]"
        )
