"""The decision logic shared by single runs and studies: one isolation decision (vectorised,
by class index) and one calibration rule."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import jfdi
from jfdi._detect import calibration
from jfdi._detect.calibration import calibrate_thresholds
from jfdi._detect.isolation import HEALTHY, UNKNOWN, Isolator, class_label
from jfdi._simulate import single


@pytest.fixture(scope="module")
def table(model):
    return jfdi.isolation_table(model)


@pytest.fixture(scope="module")
def isolator(model, table):
    return Isolator.of(table, model.parameter_names)


# -- isolation ----------------------------------------------------------------------------------


def test_classify_matches_the_table_for_every_pattern(model, table, isolator):
    states = model.state_names
    patterns = list(itertools.product([False, True], repeat=len(states)))
    r_max = np.array(patterns, float).T * 2.0  # (state, scenario): 2 where set, 0 elsewhere
    cls = isolator.classify(r_max, np.ones(len(states)))
    for p, c in zip(patterns, cls, strict=True):
        want = table.class_of({s for s, on in zip(states, p, strict=True) if on})
        assert isolator.class_set(int(c)) == want, p
        assert (c == UNKNOWN) == (want is None)


def test_thresholds_are_strict_and_per_state(isolator):
    r_max = np.array([[1.0, 1.0], [2.0, 2.0 + 1e-12], [0.0, 0.0]])
    hits = isolator.patterns(r_max, [1.0, 2.0, 1.0])
    np.testing.assert_array_equal(hits, [[False, False, False], [False, True, False]])


def test_labels(isolator, table):
    k = len(table.classes)
    cls = np.array([0, k - 1, UNKNOWN, HEALTHY])
    lab = isolator.label(cls)
    assert list(lab) == [class_label(table.classes[0]), class_label(table.classes[-1])] + [
        "unknown",
        "none",
    ]
    detected = np.array([True, False, True, True])
    assert list(isolator.label(cls, detected)) == [lab[0], "", "unknown", "none"]
    assert class_label({"k", "J", "La"}) == "J|La|k"


def test_true_class_by_index(model, table, isolator):
    names = model.parameter_names
    param = np.array([-1, *range(len(names))])
    true = isolator.true_class(param)
    assert true[0] == HEALTHY
    for i, p in enumerate(names):
        assert table.classes[true[i + 1]] == table.class_of_parameter(p)


def test_store_judges_isolation_by_class_index(model, table, isolator):
    """``isolation_correct`` compares class indices: a scenario isolated to its parameter's
    class is correct, another class or ``unknown`` is not, and healthy or undetected
    scenarios never are."""
    from jfdi._study.generate import ScenarioTable
    from jfdi._study.store import chunk_frame

    names = model.parameter_names
    b, ra = names.index("b"), names.index("Ra")
    sig = isolator.signatures.astype(float) * 2.0  # r_max reaching exactly each class's row
    c_b = int(isolator.parameter_class[b])
    c_ra = int(isolator.parameter_class[ra])
    cases = [  # (param, r_max pattern, alarm)
        (b, sig[c_b], 1.0),  # right class
        (b, sig[c_ra], 1.0),  # wrong class
        (b, np.zeros(model.n_states), 1.0),  # unknown (empty pattern)
        (b, sig[c_b], np.nan),  # no alarm
        (-1, sig[c_b], 1.0),  # false alarm in a healthy run
    ]
    n = len(cases)
    p = np.array([c[0] for c in cases])
    table_s = ScenarioTable(
        p,
        np.where(p >= 0, 0, -1),
        np.where(p >= 0, 0.5, 0.0),
        np.where(p >= 0, 0.5, np.nan),
        np.where(p >= 0, 0.5, np.nan),
        np.zeros(n),
        np.ones((len(names), n)),
    )

    class S:
        status = np.zeros(n, int)
        alarm = np.array([c[2] for c in cases])
        score = np.ones(n)
        r_max = np.stack([c[1] for c in cases], axis=1)
        x_max = np.ones((model.n_states, n))
        energy_in = np.ones(n)
        rd_final = np.zeros(n)
        crossings = np.zeros((0, n))

    df = chunk_frame(model, isolator, table_s, 0, n, S, np.ones(model.n_states))
    assert list(df["isolation_correct"]) == [True, False, False, False, False]
    assert list(df["isolation_exact"]) == list(df["isolation_correct"])
    lab_b, lab_ra = class_label(table.classes[c_b]), class_label(table.classes[c_ra])
    assert list(df["isolated"]) == [lab_b, lab_ra, "unknown", "", lab_b]
    assert list(df["true_class"]) == [lab_b] * 4 + ["none"]


# -- calibration --------------------------------------------------------------------------------


def test_calibration_rule():
    rng = np.random.default_rng(0)
    score = rng.uniform(1.0, 2.0, 300)
    r_max = rng.uniform(0.0, 1.0, (3, 300))
    x_max = rng.uniform(5.0, 6.0, (3, 300))
    e_in = rng.uniform(10.0, 20.0, 300)
    got = calibrate_thresholds(score, r_max, x_max, e_in)
    assert got.detection == jfdi.threshold_for_far(score, 0.01)
    want = 1.5 * np.quantile(r_max, 0.99, axis=1) + 1e-4 * np.median(x_max, axis=1)
    assert got.isolation == tuple(want.tolist())
    # False alarms on the healthy runs at most the target.
    assert np.mean(score > got.detection) <= 0.01
    other = calibrate_thresholds(
        score, r_max, x_max, e_in, target_false_alarm=0.1, isolation_quantile=0.5
    )
    assert other.detection == jfdi.threshold_for_far(score, 0.1) < got.detection
    assert all(a < b for a, b in zip(other.isolation, got.isolation, strict=True))


def test_calibration_floors():
    """Noise-free healthy runs sit at the numerical floor: the detection threshold is then
    1e-6 × their median supplied energy (or 1e-12), the isolation ones 1e-4 × max|x|."""
    zeros = np.zeros((2, 4))
    got = calibrate_thresholds(np.full(4, 1e-9), zeros, np.ones((2, 4)), np.full(4, 50.0))
    assert got.detection == 1e-6 * 50.0
    assert got.isolation == (1e-4, 1e-4)
    tiny = calibrate_thresholds(np.zeros(4), zeros, zeros, np.zeros(4))
    assert tiny.detection == calibration.THRESHOLD_FLOOR
    assert tiny.isolation == (calibration.ISOLATION_FLOOR,) * 2
    with pytest.raises(ValueError):
        calibrate_thresholds(np.zeros(0), np.zeros((2, 0)), np.zeros((2, 0)), np.zeros(0))


def test_single_run_uses_the_rule_and_the_kernels_alarm(model, monkeypatch):
    calls = []

    def spy(*args, **kw):
        out = calibrate_thresholds(*args, **kw)
        calls.append((args, kw, out))
        return out

    monkeypatch.setattr(calibration, "calibrate_thresholds", spy)  # calibrate_healthy's
    fault = jfdi.FaultSpec("b", 1.0, 0.5)
    run = jfdi.run_single(
        model, [fault], t_end=1.0, dt=0.01, noise=1e-3, replicates=8, target_false_alarm=0.2
    )
    ((args, kw, out),) = calls
    assert args[0].shape == (8,) and args[1].shape == (model.n_states, 8)
    assert kw["target_false_alarm"] == 0.2
    assert run.threshold == out.detection
    np.testing.assert_array_equal(run.iso_thresholds, out.isolation)
    # The alarm is the kernel's first crossing: the first saved sample above the threshold.
    tr = run.trajectory
    above = np.nonzero(np.abs(tr["R_d"]) > run.threshold)[0]
    assert run.detected and run.alarm == pytest.approx(tr["t"][above[0]], abs=1e-12)
    assert run.isolated == run.table.class_of_parameter("b")


def test_single_run_with_given_thresholds_does_not_calibrate(model, monkeypatch):
    monkeypatch.setattr(single, "calibrate_healthy", None)  # would fail if called
    run = jfdi.run_single(
        model,
        [jfdi.FaultSpec("b", 1.0, 0.5)],
        t_end=1.0,
        dt=0.01,
        threshold=1e-3,
        iso_thresholds=1e-3,
    )
    assert run.threshold == 1e-3 and run.detected
