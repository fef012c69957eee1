"""The per-scenario reductions (jfdi._detect.monitor): score, alarm and threshold-grid
crossings, maxima of the residuals and states, and the finiteness flag.

Reference: a hand-made R_d sequence whose reductions are worked out by hand.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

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
