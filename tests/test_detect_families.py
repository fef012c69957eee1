"""Residual families as detectors (jfdi._detect.families) and their calibration rules
(jfdi._detect.calibration: healthy_spread, family_threshold, joint_thresholds).

References: the module docstrings written out in vectorised numpy, independently of the
loop's running sums: the stream is r (``max``) or Δr_k = r_k − r_{k−1} with r_{−1} = 0 and
r_{k−1} taken as 0 at every restart sample (k ≥ lag, k ≡ lag mod the period: lag 0 for the
state residuals, 1 for the ARRs, no restart for R_d), divided by each component's spread;
the moving mean by a sliding window view; the CUSUM by its recursion; the family's score the
largest component statistic, its alarm the earliest first crossing (k·dt), Σ stream² per
component. The joint thresholds on synthetic correlated healthy scores, checked by their
false-alarm rate on those runs and on fresh draws of the same distribution (Wilson 95 %).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jfdi._detect import calibration as C
from jfdi._detect.families import FamilySettings, family_detector
from jfdi._stats.metrics import rate

N, LANES, DT, RESTART, WINDOW, DRIFT = 64, 6, 0.01, 10, 0.05, 0.5
W = int(round(WINDOW / DT))
SIZES = {"energy": 1, "state": 3, "arr": 4}
LAG = {"energy": 0, "state": 0, "arr": 1}


@eqx.filter_jit
def _run(monitor, values):
    """The monitor over ``values`` (sample, component, lane) from k = 0, as the loop feeds
    it: (score, alarm, peaks, sumsq)."""
    state0 = monitor.init(values.shape[2:], values.dtype)
    ks = jnp.arange(values.shape[0], dtype=jnp.int32)

    def body(s, a):
        k, v = a
        return monitor.step(s, list(v), k), None

    s, _ = jax.lax.scan(body, state0, (ks, values))
    batch, dtype = values.shape[2:], values.dtype
    return (
        monitor.score(s, batch, dtype),
        monitor.alarm(s, batch, dtype),
        jnp.stack(monitor.peaks(s)),
        jnp.stack(s.sumsq),
    )


def fresh_samples(n: int, restart: int, lag: int) -> np.ndarray:
    """Which samples start a new integral (restart 0: none)."""
    k = np.arange(n)
    if not restart:
        return np.zeros(n, bool)
    return (k >= lag) & ((k - lag) % restart == 0)


def ref_stream(r, increments: bool, restart: int, lag: int):
    """r itself, or its increments from zero at each restart sample."""
    if not increments:
        return r
    d = np.diff(r, axis=0, prepend=np.zeros_like(r[:1]))
    fresh = fresh_samples(len(r), restart, lag)
    d[fresh] = r[fresh]
    return d


def ref_statistic(z, statistic: str):
    """The statistic at every sample (sample, component, lane) and the first sample where it
    is defined."""
    if statistic == "max":
        return np.abs(z), 0
    if statistic == "mean":
        win = np.lib.stride_tricks.sliding_window_view(z, W, axis=0)  # (N−W+1, comp, lane, W)
        m = np.zeros_like(z)
        m[W - 1 :] = np.abs(win.sum(axis=-1) / W)
        return m, W - 1
    up = np.zeros(z.shape[1:])
    down = np.zeros(z.shape[1:])
    g = np.zeros_like(z)
    for k in range(len(z)):
        up = np.maximum(0.0, up + z[k] - DRIFT)
        down = np.maximum(0.0, down - z[k] - DRIFT)
        g[k] = np.maximum(up, down)
    return g, 0


def first_crossing(stat, thr, start):
    """First k ≥ start with stat[k] > thr, as k·dt (NaN: none), per (component, lane)."""
    hit = stat > thr
    hit[:start] = False
    k = np.argmax(hit, axis=0).astype(float)
    return np.where(hit.any(axis=0), k * DT, np.nan)


def integral_streams(rng, n_comp: int, restart: int, lag: int):
    """Integral-form residuals: per component its own scale, per lane a bias (some lanes
    drift away, others stay healthy), integrated since the last restart."""
    scale = 10.0 ** rng.uniform(-3, 1, n_comp)
    bias = rng.uniform(-0.6, 0.6, LANES) * (rng.random(LANES) < 0.5)
    inc = (rng.normal(size=(N, n_comp, LANES)) + bias) * scale[:, None]
    r = np.cumsum(inc, axis=0)
    fresh = np.nonzero(fresh_samples(N, restart, lag))[0]
    for k0 in fresh:  # r_k = Σ of the increments since the last restart sample
        r[k0:] -= r[k0] - inc[k0]
    return r, scale


CASES = [
    ("energy", "max", RESTART),  # R_d never restarts and its max is in joules
    ("energy", "mean", RESTART),
    ("energy", "cusum", RESTART),
    *[(f, s, w) for f in ("state", "arr") for s in ("max", "mean", "cusum") for w in (0, RESTART)],
]


@pytest.mark.parametrize(
    ("case", "family", "statistic", "restart"), [(i, *c) for i, c in enumerate(CASES)]
)
def test_monitor_matches_reference(case, family, statistic, restart):
    rng = np.random.default_rng([case, 7])
    n_comp = SIZES[family]
    lag = LAG[family]
    eff_restart = 0 if family == "energy" else restart
    r, scale = integral_streams(rng, n_comp, eff_restart, lag)
    settings = FamilySettings(statistic, WINDOW if statistic == "mean" else None, DRIFT)
    s = scale if settings.normalised(family) else np.ones(n_comp)

    z_raw = ref_stream(r, settings.increments, eff_restart, lag)
    stat, start = ref_statistic(z_raw / s[:, None], statistic)
    peaks = stat.max(axis=0)  # (component, lane)
    # A threshold half-way between two adjacent lane scores: some lanes alarm, some do not,
    # and no statistic lies within rounding of it.
    values = np.unique(stat[start:])
    i = np.searchsorted(values, np.median(peaks.max(axis=0)))
    thr = 0.5 * (values[i - 1] + values[i])
    assert np.min(np.abs(stat - thr)) > 1e-9 * thr

    det = family_detector(family, settings, thr, scale, DT)
    if not settings.normalised(family):
        np.testing.assert_array_equal(det.scale, np.ones(n_comp))
    monitor = det.monitor(DT, jnp.float64, restart)
    assert (monitor.restart, monitor.lag) == (eff_restart, lag)
    score, alarm, got_peaks, sumsq = map(np.asarray, _run(monitor, jnp.asarray(r)))

    np.testing.assert_allclose(got_peaks, peaks, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(score, peaks.max(axis=0), rtol=1e-9, atol=1e-12)
    want_alarm = np.fmin.reduce(first_crossing(stat, thr, start), axis=0)
    np.testing.assert_allclose(alarm, want_alarm, rtol=0, atol=1e-12)
    assert np.isnan(alarm).any() and (~np.isnan(alarm)).any()
    np.testing.assert_allclose(sumsq, (z_raw**2).sum(axis=0), rtol=1e-10)


def test_increments_restart_from_zero():
    """A stream that restarts exactly where the monitor expects it has no jump there: its
    increments are the integrand, also at the restart samples (state: lag 0, ARR: lag 1)."""
    inc = np.linspace(1.0, 2.0, N)[:, None, None] * np.ones((1, 1, LANES))
    for family, lag in (("state", 0), ("arr", 1)):
        settings = FamilySettings("cusum", drift=0.0)
        r = np.cumsum(inc, axis=0)
        for k0 in np.nonzero(fresh_samples(N, RESTART, lag))[0]:
            r[k0:] -= r[k0] - inc[k0]
        monitor = family_detector(family, settings, np.inf, [1.0], DT).monitor(
            DT, jnp.float64, RESTART
        )
        _, _, peaks, sumsq = map(np.asarray, _run(monitor, jnp.asarray(r)))
        # With no drift the CUSUM of the increments is their sum; Σ of their squares.
        np.testing.assert_allclose(peaks[0], inc.sum(axis=0)[0], rtol=1e-12)
        np.testing.assert_allclose(sumsq[0], (inc**2).sum(axis=0)[0], rtol=1e-12)


# -- healthy spread ------------------------------------------------------------------------------


def test_healthy_spread_by_hand():
    sumsq = np.array([[4.0, 16.0, 10.0], [0.0, 0.0, 0.0], [3.0, 3.0, 3.0]])
    # s_i = √(mean over runs of Σr² / samples), samples = 5
    want = np.array([np.sqrt(10.0 / 5), C.SPREAD_FLOOR, np.sqrt(3.0 / 5)])
    np.testing.assert_allclose(C.healthy_spread(sumsq, 5), want, rtol=1e-15)
    floor = np.array([2.0, 1e-3, 1e-9])
    np.testing.assert_allclose(
        C.healthy_spread(sumsq, 5, floor), [2.0, 1e-3, np.sqrt(3.0 / 5)], rtol=1e-15
    )
    # A floor below SPREAD_FLOOR does not lower it; no runs: spreads of 1.
    assert C.healthy_spread(np.zeros((1, 2)), 5, [0.0])[0] == C.SPREAD_FLOOR
    np.testing.assert_array_equal(C.healthy_spread(np.zeros((2, 0)), 5), [1.0, 1.0])


def test_healthy_spread_of_monitor_sums_is_the_rms():
    """The monitor's Σ stream² per lane, through healthy_spread, is the RMS of the stream
    over every sample of every run."""
    rng = np.random.default_rng(3)
    r, _ = integral_streams(rng, 3, RESTART, 0)
    settings = FamilySettings("mean", WINDOW)
    monitor = family_detector("state", settings, np.inf, [1.0] * 3, DT).monitor(
        DT, jnp.float64, RESTART
    )
    _, alarm, _, sumsq = map(np.asarray, _run(monitor, jnp.asarray(r)))
    assert np.isnan(alarm).all()  # an infinite threshold never alarms (calibration runs)
    d = ref_stream(r, True, RESTART, 0)
    want = np.sqrt(np.mean(d**2, axis=(0, 2)))
    np.testing.assert_allclose(C.healthy_spread(sumsq, N), want, rtol=1e-10)


# -- family and joint thresholds -----------------------------------------------------------------

TARGET = 0.05
N_CAL, N_FRESH = 200_000, 20_000  # the calibration sample far larger: its own error small
FAMS = ("energy", "state", "arr")
SCALES = {"energy": 0.03, "state": 4.0, "arr": 0.1}


def healthy_scores(seed: int, n: int, families=FAMS) -> dict:
    """Correlated positive healthy scores: log-normal with correlation 0.6, each family in
    its own units."""
    rng = np.random.default_rng(seed)
    common = rng.standard_normal(n)
    z = [np.sqrt(0.6) * common + np.sqrt(0.4) * rng.standard_normal(n) for _ in families]
    return {f: SCALES[f] * np.exp(0.3 * z[i]) for i, f in enumerate(families)}


def far(scores, thresholds) -> np.ndarray:
    """Each run's alarm under the OR rule (any family above its threshold)."""
    return C.combined_score(scores, thresholds) > 1


def own_thresholds(scores) -> dict:
    return {f: C.family_threshold(s, TARGET) for f, s in scores.items()}


def test_family_threshold_meets_target():
    s = healthy_scores(1, 1000, ("state",))["state"]
    thr = C.family_threshold(s, TARGET)
    assert np.mean(s > thr) <= TARGET < np.mean(s >= thr)  # the smallest such threshold
    assert C.family_threshold(np.zeros(10), TARGET) == C.THRESHOLD_FLOOR
    assert C.family_threshold(s, TARGET, floor=1e3) == 1e3
    with pytest.raises(ValueError):
        C.family_threshold([], TARGET)


def test_combined_score_is_max_ratio():
    scores = {"a": np.array([1.0, 4.0]), "b": np.array([3.0, 1.0])}
    np.testing.assert_allclose(C.combined_score(scores, {"a": 2.0, "b": 1.0}), [3.0, 2.0])


@pytest.mark.parametrize("families", [FAMS[:2], FAMS])
def test_joint_thresholds_meet_target(families):
    seed = 10 + len(families)
    scores = healthy_scores(seed, N_CAL, families)
    own = own_thresholds(scores)
    joint = C.joint_thresholds(scores, own, TARGET)
    c = {f: joint[f] / own[f] for f in families}
    factor = c[families[0]]
    assert all(np.isclose(v, factor, rtol=1e-12) for v in c.values())  # one common factor
    assert factor > 1  # OR-ing correlated, not identical families raises the rate
    assert far(scores, joint).mean() <= TARGET
    # The smallest such factor: a slightly smaller one exceeds the target.
    assert far(scores, {f: t * (1 - 1e-9) for f, t in joint.items()}).mean() > TARGET
    # Each family alone at its own threshold meets the target; OR-ed they would not.
    assert far(scores, own).mean() > TARGET
    fresh = rate(far(healthy_scores(1000 + seed, N_FRESH, families), joint))
    lo, hi = fresh["ci95"]
    assert lo <= TARGET <= hi, fresh


def test_joint_thresholds_keep_fixed():
    scores = healthy_scores(21, N_CAL)
    own = own_thresholds(scores)
    # The user's energy threshold alone alarms on ~2 % of the runs: the free families get
    # the rest of the 5 %.
    given = float(np.quantile(scores["energy"], 0.98))
    thresholds = own | {"energy": given}
    joint = C.joint_thresholds(scores, thresholds, TARGET, fixed=("energy",))
    assert joint["energy"] == given
    assert np.isclose(joint["state"] / own["state"], joint["arr"] / own["arr"], rtol=1e-12)
    assert far(scores, joint).mean() <= TARGET
    assert far(scores, {"energy": given} | {f: joint[f] * (1 - 1e-9) for f in FAMS[1:]}).mean() > (
        TARGET
    )
    fresh = rate(far(healthy_scores(1021, N_FRESH), joint))
    lo, hi = fresh["ci95"]
    assert lo <= TARGET <= hi, fresh
    # Every family fixed: all kept.
    assert C.joint_thresholds(scores, thresholds, TARGET, fixed=FAMS) == thresholds


def test_joint_thresholds_fixed_over_target_silence_the_others():
    scores = healthy_scores(22, 4000)
    own = own_thresholds(scores)
    given = float(np.quantile(scores["energy"], 0.9))  # 10 % alone: over the target
    joint = C.joint_thresholds(scores, own | {"energy": given}, TARGET, fixed=("energy",))
    assert joint["energy"] == given
    fixed_alarm = scores["energy"] > given
    for f in FAMS[1:]:
        assert not np.any((scores[f] > joint[f]) & ~fixed_alarm)
    np.testing.assert_array_equal(far(scores, joint), fixed_alarm)
