"""Online residual statistics (jfdi._detect.statistics): max |r|, the moving mean over a window
and the two-sided CUSUM, each with its score and first threshold crossing, and the settings
check of a ``[detector.FAMILY]`` table (jfdi._validate.statistic_settings).

Reference: straightforward numpy loops over the whole stream, the definitions of the module
docstring written out (window sums by slicing, not by a running sum).
"""

from __future__ import annotations

import equinox as eqx
import numpy as np
import pytest
from hypothesis import example, given, strategies as st
from hypothesis.extra.numpy import arrays

from jfdi import _validate as V
from jfdi._detect.statistics import make_statistic, run_statistic
from jfdi._errors import JfdiInputError

N, LANES, DT = 96, 5, 0.01
_run = eqx.filter_jit(run_statistic)


def _first(stat: np.ndarray, thr: float, start: int = 0) -> np.ndarray:
    """First k ≥ start with stat[k] > thr, as k·DT (NaN: none), per lane."""
    out = np.full(stat.shape[1], np.nan)
    for lane in range(stat.shape[1]):
        hits = np.nonzero(stat[start:, lane] > thr)[0]
        if hits.size:
            out[lane] = (hits[0] + start) * DT
    return out


def _alarms(stat, thr, start=0):
    """The alarm window: the first crossings of thr ∓ rounding (a statistic within rounding
    of the threshold may cross it either way: sums in another order)."""
    tol = 1e-12 * max(1.0, thr)
    return _first(stat, thr - tol, start), _first(stat, thr + tol, start)


def ref_max(r, thr):
    a = np.abs(r)
    return a.max(axis=0), *_alarms(a, thr)


def ref_mean(r, thr, w):
    m = np.zeros_like(r)
    for k in range(w - 1, len(r)):
        m[k] = r[k - w + 1 : k + 1].sum(axis=0) / w
    a = np.abs(m)
    return a[w - 1 :].max(axis=0), *_alarms(a, thr, w - 1)


def ref_cusum(r, thr, s, drift):
    up = down = np.zeros(r.shape[1])
    g = np.zeros_like(r)
    for k in range(len(r)):
        up = np.maximum(0.0, up + r[k] / s - drift)
        down = np.maximum(0.0, down - r[k] / s - drift)
        g[k] = np.maximum(up, down)
    return g.max(axis=0), *_alarms(g, thr)


def _check(stat, r, want):
    score, alarm = map(np.asarray, _run(stat, r))
    np.testing.assert_allclose(score, want[0], rtol=1e-12, atol=1e-12)
    early, late = want[1], want[2]
    assert np.all(np.isnan(alarm) <= np.isnan(late))  # a clear crossing is an alarm
    assert np.all(np.isnan(early) <= np.isnan(alarm))  # no crossing, no alarm
    ok = np.isnan(alarm) | ((alarm >= early - 1e-12) & ~(alarm > late + 1e-12))
    assert np.all(ok), (alarm, early, late)
    np.testing.assert_allclose(alarm / DT, np.round(alarm / DT), atol=1e-9)  # a sample time


streams = arrays(np.float64, (N, LANES), elements=st.floats(-10, 10, width=64))


@given(r=streams, thr=st.floats(0.01, 12))
def test_max_matches_reference(r, thr):
    _check(make_statistic("max", thr, DT), r, ref_max(r, thr))


@pytest.mark.parametrize("w", [1, 2, 7, 32, N])
@given(r=streams, thr=st.floats(0.01, 8))
@example(r=np.full((N, LANES), 5.920664463019859), thr=5.920664463019859)  # a tie (found)
def test_moving_mean_matches_reference(w, r, thr):
    _check(make_statistic("mean", thr, DT, window=w * DT), r, ref_mean(r, thr, w))


@given(
    r=streams,
    thr=st.floats(0.1, 30),
    s=arrays(np.float64, (LANES,), elements=st.floats(0.1, 5)),
    drift=st.floats(0, 2),
)
def test_cusum_matches_reference(r, thr, s, drift):
    stat = make_statistic("cusum", thr, DT, scale=s, drift=drift)
    _check(stat, r, ref_cusum(r, thr, s, drift))


def test_moving_mean_long_stream_and_shift():
    # 20 000 samples (the running sum is resynchronised every window, so rounding does not
    # build up) and a mean shift: the moving mean finds it where max |r| is blind.
    rng = np.random.default_rng(3)
    w, n = 200, 20_000
    r = rng.normal(0, 1, (n, 3)) + 1e3 * (np.arange(n) < 50)[:, None]  # a large start
    r[12_000:, 1] += 0.5  # a shift of half the noise level in lane 1
    thr = 0.4
    score, _ = _run(make_statistic("mean", thr, DT, window=w * DT), r)
    m = np.array([r[k - w + 1 : k + 1].sum(axis=0) / w for k in range(w - 1, n)])
    np.testing.assert_allclose(np.asarray(score), np.abs(m).max(axis=0), rtol=1e-10)
    late, alarm = map(np.asarray, _run(make_statistic("mean", thr, DT, window=w * DT), r[1000:]))
    assert late[1] > thr > max(late[0], late[2])  # only the shifted lane
    assert 11_000 * DT < alarm[1] < 11_000 * DT + w * DT and np.isnan(alarm[[0, 2]]).all()
    mx, _ = _run(make_statistic("max", 1.0, DT), r[1000:])
    assert not mx[1] > 1.2 * max(mx[0], mx[2])  # max |r| hardly sees it


def test_cusum_alarm_follows_a_shift():
    rng = np.random.default_rng(4)
    r = rng.normal(0, 1, (4000, 200))
    r[2000:] += 1.0
    score, alarm = _run(make_statistic("cusum", 15.0, DT, scale=1.0, drift=0.5), r)
    alarm = np.asarray(alarm)
    t0 = 2000 * DT
    assert np.all(alarm > t0) and np.all(alarm < t0 + 120 * DT)  # ≈ 30 samples after
    np.testing.assert_allclose(score, ref_cusum(r, 15.0, 1.0, 0.5)[0], rtol=1e-10)


# -- settings ----------------------------------------------------------------------------------


def _settings(table, dt=0.001, t_end=10.0):
    return V.statistic_settings(V.Where("s.toml", "[detector.energy]"), table, dt, t_end)


NO_DESIGN = {"parameter": None, "magnitude": None}


def test_settings_defaults_and_values():
    want = {"statistic": "max", "window": None, "drift": V.DEFAULT_DRIFT, **NO_DESIGN}
    assert _settings({}) == want
    got = _settings({"statistic": "cusum", "drift": 0, "window": 1})
    assert got == {"statistic": "cusum", "window": 1.0, "drift": 0.0, **NO_DESIGN}
    assert _settings({"statistic": "mean", "window": 0.001})["window"] == 0.001
    where = V.Where("s.toml", "[detector.arr]")
    table = {"statistic": "directed", "parameter": "b", "magnitude": -0.5}
    got = V.statistic_settings(where, table, 0.001, 10.0, "arr")
    assert (got["parameter"], got["magnitude"]) == ("b", -0.5)


@pytest.mark.parametrize(
    "family, table, message",
    [
        ("state", {"statistic": "directed"}, 'statistic: "directed" is for the arr family only'),
        ("arr", {"statistic": "directed", "parameter": "b"}, "missing 'magnitude'"),
        ("arr", {"statistic": "directed", "magnitude": 1.0}, "missing 'parameter'"),
        (
            "arr",
            {"statistic": "cusum", "magnitude": 1.0},
            'magnitude: is only for statistic = "directed"',
        ),
        (
            "arr",
            {"statistic": "directed", "parameter": "b", "magnitude": 0},
            "must be > -1 and not 0",
        ),
        (
            "arr",
            {"statistic": "directed", "parameter": "b", "magnitude": -1},
            "must be > -1 and not 0",
        ),
        (
            "arr",
            {"statistic": "directed", "parameter": "b", "magnitude": True},
            "magnitude: must be a finite number (got True)",
        ),
        ("arr", {"statistic": "directed", "parameter": "1b", "magnitude": 1.0}, "parameter: "),
    ],
)
def test_directed_settings_errors(family, table, message):
    with pytest.raises(JfdiInputError) as e:
        V.statistic_settings(V.Where("s.toml", f"[detector.{family}]"), table, 0.001, 10.0, family)
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"s.toml: [detector.{family}] ")
    assert message in text


@pytest.mark.parametrize(
    "table, message",
    [
        (
            {"statistic": "median"},
            "statistic: must be one of max, mean, cusum, directed (got 'median')",
        ),
        ({"statistic": "mean"}, "missing 'window'"),
        ({"statistic": "mean", "window": 0}, "window: must be positive (got 0)"),
        ({"window": 0.0005}, "window: must be at least one sample, dt = 0.001 (got 0.0005)"),
        ({"window": 11.0}, "window: must be at most t_end = 10.0 (got 11.0)"),
        ({"window": True}, "window: must be a finite number (got True)"),
        ({"drift": -0.1}, "drift: must be >= 0 (got -0.1)"),
        ({"drift": float("nan")}, "drift: must be a finite number"),
    ],
)
def test_settings_errors_name_section_and_field(table, message):
    with pytest.raises(JfdiInputError) as e:
        _settings(table)
    text = str(e.value)
    assert "\n" not in text and text.startswith("s.toml: [detector.energy] ")
    assert message in text
