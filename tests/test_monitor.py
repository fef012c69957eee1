"""The per-scenario reductions (jfdi._detect.monitor) and the detector settings' validation.

Covers: score, alarm and grid crossings of a hand-made R_d sequence; maxima; finiteness; and
``Detector`` rejecting unknown strings, booleans as numbers and negative windows with one-line
``JfdiInputError``s that name the field and the allowed values.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import jfdi
from jfdi._detect.monitor import Monitor


def test_monitor_reduces_a_sequence():
    monitor = Monitor(jnp.asarray(1.0), jnp.asarray([0.5, 2.0, 10.0]))
    rd = [0.0, -0.7, 1.5, -3.0, 0.1]
    state = monitor.init([jnp.asarray(0.0)], (), jnp.float64)
    for k, v in enumerate(rd):
        x = [jnp.asarray(float(k))]
        state = monitor.check_plant(state, x)
        state = monitor.step(state, jnp.asarray(0.1 * k), jnp.asarray(v), [jnp.asarray(-v)], x)
    assert float(state.score) == 3.0
    assert float(state.alarm) == pytest.approx(0.2)
    np.testing.assert_allclose(np.asarray(state.crossings), [0.1, 0.3, np.nan])
    assert float(state.next_threshold) == 10.0
    assert float(state.r_max[0]) == 3.0 and float(state.x_max[0]) == 4.0
    assert bool(state.finite)
    state = monitor.check_plant(state, [jnp.asarray(np.nan)])
    assert not bool(state.finite)


def detector(**kw):
    return jfdi.Detector(jnp.asarray(1.0), jnp.zeros(0), **kw)


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(form="measurd"), ["form", "measurd", "measured, parallel"]),
        (dict(quadrature="simpson"), ["quadrature", "auto, corrected, trapezoid"]),
        (dict(window=-1), ["window", ">= 0"]),
        (dict(window=True), ["window"]),
        (dict(window=2.5), ["window"]),
        (dict(bias_correction=1), ["bias_correction"]),
    ],
)
def test_detector_rejects_bad_settings(kw, words):
    with pytest.raises(jfdi.JfdiInputError) as info:
        detector(**kw)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_detector_rejects_boolean_threshold():
    with pytest.raises(jfdi.JfdiInputError, match="threshold"):
        jfdi.Detector(True, jnp.zeros(0))


def test_detector_accepts_good_settings():
    for form in ("measured", "parallel"):
        for q in ("auto", "corrected", "trapezoid"):
            assert detector(form=form, quadrature=q, window=10).form == form
