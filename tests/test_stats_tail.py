"""Threshold methods (issue 23): the generalised Pareto tail fit against scipy on samples
whose quantiles are known, the method rule, the refusal of the empirical rule with too few
runs, the fallback of a bad fit, and the keys summary.json and study.toml gain."""

from __future__ import annotations

import dataclasses
import json
import tomllib

import numpy as np
import pytest
from helpers import run_cli
from scipy import stats

import jfdi
from jfdi._errors import JfdiInputError
from jfdi._stats import tail as T


@pytest.mark.parametrize("shape", [-0.3, 0.0, 0.3])
def test_the_fit_matches_scipy_and_the_known_quantile(shape):
    """GPD samples: the unrestricted shape and scale are scipy's maximum-likelihood
    estimates on the same excesses; the model is the exponential (shape 0) unless the
    likelihood ratio rejects it; the 95 % interval of the threshold holds the true quantile."""
    rng = np.random.default_rng(3)
    x = stats.genpareto(shape, 0, 1).rvs(size=3000, random_state=rng)
    for q in (1e-4, 1e-5):
        fit = T.fit_tail(x, q)
        y = np.sort(x)[::-1][: fit.exceedances] - fit.level
        c, _, scale = stats.genpareto.fit(y, floc=0)
        gof = fit.goodness_of_fit
        assert gof["shape_mle"] == pytest.approx(c, abs=0.02)
        if gof["likelihood_ratio_shape_0"] < T.CHI2_95:
            assert fit.shape == 0.0 and fit.scale == pytest.approx(y.mean(), rel=1e-12)
        else:
            assert fit.shape == gof["shape_mle"] and fit.scale == pytest.approx(scale, rel=0.02)
        assert (fit.shape == 0.0) == (shape == 0.0)  # 300 excesses tell ±0.3 from 0
        # The level is an order statistic: above it the GPD holds with the same shape, and
        # the sample's rate over it times the excesses' survival is the population's.
        true = stats.genpareto(shape, 0, 1).isf(q)
        lo, hi = fit.threshold_ci95
        assert lo < true < hi
        assert lo < fit.threshold < hi
        assert fit.rate(fit.threshold) == pytest.approx(q, rel=1e-9)
        rlo, rhi = fit.rate_ci95(fit.threshold)
        assert rlo < q < rhi


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gaussian_maxima_give_the_known_quantile(seed):
    """The maximum of 200 standard normals (a residual's max over a horizon): 1 000 runs
    give thresholds for 10⁻³…10⁻⁵ whose intervals hold the exact quantiles, and the Gumbel
    domain's shape 0 unless the data reject it. At finite m the tail is slightly lighter
    than the exponential (a penultimate shape near −0.1): the threshold errs high, its rate
    low (the safe side)."""
    rng = np.random.default_rng(seed)
    m = 200
    x = rng.standard_normal((1000, m)).max(axis=1)
    for q in (1e-3, 1e-4, 1e-5):
        fit = T.fit_tail(x, q)
        true = stats.norm.isf(1 - (1 - q) ** (1 / m))
        lo, hi = fit.threshold_ci95
        assert lo < true < hi, (q, fit.threshold_ci95, true)
        assert lo < fit.threshold < hi
        assert abs(fit.threshold - true) < 0.2 * true
        assert -0.5 < fit.shape <= 0.0


def test_the_method_rule():
    assert T.runs_needed(0.01) == 200 and T.runs_needed(1e-4) == 20_000
    assert T.resolve_method("auto", 256, 0.01) == "empirical"
    assert T.resolve_method("auto", 200, 0.01) == "empirical"
    assert T.resolve_method("auto", 199, 0.01) == "tail"
    assert T.resolve_method("auto", 1000, 1e-4) == "tail"
    assert T.resolve_method("empirical", 10, 0.5) == "empirical"
    assert T.resolve_method("tail", 10**6, 0.5) == "tail"


def _rounded_tail():
    """Exponential excesses rounded to steps of 0.5: a staircase the GPD cannot follow."""
    e = stats.expon.ppf((np.arange(100) + 0.5) / 100)
    y = np.ceil(e / 0.5) * 0.5 - 0.45 + 1e-4 * np.arange(100)
    return np.r_[np.random.default_rng(0).uniform(0, 1, 900), 1 + y]


def _kinked_tail():
    """An exponential whose top 5 % is stretched 2.5-fold: the level is not yet in the tail."""
    x = stats.expon.ppf((np.arange(2000) + 0.5) / 2000)
    t = np.sort(x)[-101]
    return np.where(x > t, t + (x - t) * 2.5, x)


@pytest.mark.parametrize(
    "scores, why",
    [
        (np.random.default_rng(1).standard_normal(200), "needs at least 30"),
        (np.r_[np.linspace(0, 1, 900), 5 + np.zeros(50), 9 + np.linspace(0, 1e-3, 50)], "shape"),
        (stats.genpareto(1.5).rvs(size=2000, random_state=2), "shape"),
        (_rounded_tail(), "goodness-of-fit"),
        (_kinked_tail(), "unstable"),
    ],
)
def test_a_bad_fit_is_refused_in_one_line(scores, why):
    with pytest.raises(T.BadFit) as e:
        T.fit_tail(scores, 1e-4)
    assert why in str(e.value) and "\n" not in str(e.value)


def test_target_false_alarm_reaches_1e_6():
    s = jfdi.load_study("friction_rig")
    assert s.replace(target_false_alarm=1e-6, calibration=1000).target_false_alarm == 1e-6
    with pytest.raises(JfdiInputError, match=r"\[detector\] target_false_alarm"):
        s.replace(target_false_alarm=1e-7)
    with pytest.raises(JfdiInputError, match=r"\[detector\] threshold_method"):
        s.replace(threshold_method="pareto")


def test_the_empirical_rule_with_too_few_runs_is_refused(tmp_path):
    """One line naming the runs needed and the tail method; a study whose rule's thresholds
    are all given (a resolved study.toml) calibrates none of them and runs."""
    s = jfdi.load_study("friction_rig")
    with pytest.raises(JfdiInputError) as e:
        s.replace(threshold_method="empirical", target_false_alarm=1e-4, calibration=1000)
    msg = str(e.value)
    assert "[detector] threshold_method" in msg and "20000" in msg and "'tail'" in msg
    assert "\n" not in msg
    arr = dataclasses.replace(s.arr, threshold=3.0)
    s.replace(threshold_method="empirical", target_false_alarm=1e-4, arr=arr)
    study = tmp_path / "s.toml"
    study.write_text(
        'name = "x"\nmodel = "friction_rig"\nt_end = 2.0\ndt = 0.01\n'
        '[detector]\nthreshold_method = "empirical"\ntarget_false_alarm = 1e-4\n'
    )
    p = run_cli("run", study, "--out", tmp_path / "out", timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "20000" in p.stderr


# -- studies: a tail study's outputs, the fallback ----------------------------------------------

# The keys summary.json gains (pinned in the contract check's style).
SUMMARY_KEYS = [
    "threshold_method",
    "threshold_ci95",
    "tail",
    "false_alarm_rate",
    "false_alarm_ci95",
    "false_alarm_rate_predicted",
    "false_alarm_predicted_ci95",
    "threshold_warnings",
]
TAIL_KEYS = ["shape", "scale", "level", "exceedances", "goodness_of_fit"]


def _small(**kw):
    s = jfdi.load_study("friction_rig")
    return s.replace(scenarios=8, t_end=4.0, onset=(2.0, 2.0), examples=(), **kw)


def _run(study, out, log=lambda *a: None):
    jfdi.run_study(study, out, progress=False, log=log)
    return json.loads((out / "summary.json").read_text())


def test_a_tail_study_records_its_method_and_fits(tmp_path):
    """400 healthy runs at 10⁻⁴ (auto: tail) with a joint rule: each family's fit and the
    common factor's, the rule's interval and predicted rate, study.toml's method and
    thresholds, figures/tail.png."""
    out = tmp_path / "tail"
    s = _run(_small(calibration=400, target_false_alarm=1e-4, detect=("energy", "arr")), out)
    miss = [k for k in SUMMARY_KEYS if k not in s]
    assert not miss, f"summary.json lacks keys {miss}"
    assert s["threshold_method"] == "tail" and s["threshold_warnings"] == []
    assert set(s["tail"]) == {"energy", "arr", "joint"}
    for fit in s["tail"].values():
        assert not [k for k in TAIL_KEYS if k not in fit]
        assert fit["exceedances"] == 40 and fit["runs"] == 400
        assert -0.5 <= fit["shape"] <= 0.5 and fit["goodness_of_fit"]["p_value"] >= 0.01
    lo, hi = s["threshold_ci95"]
    assert lo < s["threshold"] == 1.0 < hi
    p_lo, p_hi = s["false_alarm_predicted_ci95"]
    assert p_lo < s["false_alarm_rate_predicted"] < p_hi
    assert s["false_alarm_rate_predicted"] == pytest.approx(1e-4, rel=1e-6)
    det = tomllib.loads((out / "study.toml").read_text())["detector"]
    assert det["threshold_method"] == "tail"
    assert det["threshold"] == s["families"]["energy"]["threshold"]
    assert det["arr"]["threshold"] == s["families"]["arr"]["threshold"]
    assert (out / "figures" / "tail.png").stat().st_size > 0
    # The resolved study runs again: its thresholds are given, nothing is fitted.
    again = _run(jfdi.load_study(out / "study.toml").replace(chunk=0), tmp_path / "again")
    assert again["threshold_method"] == "given" and again["tail"] == {}


def test_a_bad_fit_falls_back_to_the_empirical_rule_with_a_warning(tmp_path):
    """auto at 10⁻³ on 100 runs: tail, whose fit has too few excesses; the empirical
    threshold (the largest healthy score) and a warning in summary.json. Asked for by name
    (``"tail"``), the same fit is a one-line error."""
    lines = []
    s = _run(_small(calibration=100, target_false_alarm=1e-3), tmp_path / "auto", lines.append)
    assert s["threshold_method"] == "empirical" and s["tail"] == {}
    assert s["threshold_ci95"] is None and s["false_alarm_rate_predicted"] is None
    (w,) = s["threshold_warnings"]
    assert w.startswith("arr: the tail fit is refused") and "empirical" in w
    assert f"warning: {w}" in lines  # and said while the study runs
    assert not (tmp_path / "auto" / "figures" / "tail.png").exists()
    with pytest.raises(JfdiInputError) as e:  # refused before any run: too few for a fit
        _small(calibration=100, threshold_method="tail")
    msg = str(e.value)
    assert "[detector] threshold_method: 'tail' needs calibration >= 300" in msg
    assert "\n" not in msg
    # With enough runs, a fit that is refused all the same (here: ties at the top, as a
    # noise-free statistic gives) is a one-line error naming the family.
    from jfdi._study import calibrate as cal_module

    study = _small(calibration=300, threshold_method="tail")
    tied = {"arr": np.r_[np.zeros(250), np.ones(50)]}
    rule = cal_module._Rule(study, 300)
    with pytest.raises(JfdiInputError) as e:
        cal_module._family_thresholds(study, tied | {"energy": np.ones(300)}, 1.0, rule, 0.0)
    msg = str(e.value)
    assert "threshold_method = 'tail': the arr tail fit is refused" in msg and "\n" not in msg
