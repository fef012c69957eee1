"""The shared quadrature accumulator of the residual families (jfdi._residuals.quadrature):
trapezoid O(dt²), with the Euler–Maclaurin end correction O(dt⁴), a restart, and the restart
schedule with its period a constant of the program or data.

Reference: ∫₀¹ eᵗ sin 3t dt in closed form (the observed convergence order), a restart
making the correction vanish, and the schedule's rule written out in Python.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st

from jfdi._residuals.quadrature import Quadrature, restarting, schedule


def integrate(v, dt, corrected):
    """∫₀^{N·dt} of the samples ``v`` by the accumulator, as a residual uses it."""
    q = Quadrature.start(jnp.asarray(v[0]), corrected)
    total = jnp.asarray(0.0)
    out = 0.0
    for k in range(1, len(v)):
        total = total + q.increment(v[k], dt)
        q, correction = q.advance(v[k], dt, float(k == 1), float(k == 2))
        out = total if correction is None else total - correction
    return float(out)


@pytest.mark.parametrize("corrected, order", [(False, 2), (True, 4)])
def test_quadrature_order_against_closed_form(corrected, order):
    # ∫₀¹ e^t sin 3t dt in closed form; the error shrinks as dt^order.
    def g(t):
        return np.exp(t) * np.sin(3 * t)

    exact = (np.exp(1.0) * (np.sin(3.0) - 3 * np.cos(3.0)) + 3) / 10
    errors = []
    for n in (50, 100, 200):
        t = np.linspace(0.0, 1.0, n + 1)
        errors.append(abs(integrate(g(t), 1.0 / n, corrected) - exact))
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(rates > order - 0.2), (errors, rates)
    if corrected:
        assert errors[-1] < 1e-8


def test_restart_sets_start_derivative_to_backward_difference():
    # A restart at k makes the correction zero there (start derivative = current one).
    v = jnp.asarray([0.0, 1.0, 4.0, 9.0, 16.0])
    q = Quadrature.start(v[0], True)
    for k in range(1, 4):
        q, _ = q.advance(v[k], 0.1, float(k == 1), float(k == 2))
    _, correction = q.advance(v[4], 0.1, 0.0, 0.0, restart=1.0)
    assert float(correction) == 0.0


# -- the restart schedule, with the period a constant or data ------------------------------------


@given(
    st.integers(0, 40),
    st.sampled_from([None, 0, 1]),
    st.lists(st.integers(0, 200), min_size=1, max_size=30),
)
def test_restarts_with_the_period_as_data_are_the_constants(period, lag, ks):
    """``restarting`` and ``schedule`` give the same samples whether the period is a Python
    int (held by the program) or an integer array (data), 0 meaning never; and the rule
    itself: a restart at every multiple of the period, counted from ``lag``."""
    k = jnp.asarray(ks, jnp.int32)
    const = restarting(k, period, lag)
    data = restarting(k, jnp.asarray(period, jnp.int32), lag)
    want = np.array(
        [bool(period) and (x - (lag or 0)) % period == 0 and x >= (lag or 0) for x in ks]
    )
    np.testing.assert_array_equal(np.broadcast_to(np.asarray(const), want.shape), want)
    np.testing.assert_array_equal(np.asarray(data), want)
    a = schedule(k, period, jnp.float64)
    b = schedule(k, jnp.asarray(period, jnp.int32), jnp.float64)
    for x, y in zip(a[:3], b[:3], strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    restart = np.zeros(len(ks)) if a.restart is None else np.asarray(a.restart)
    np.testing.assert_array_equal(restart, np.asarray(b.restart))
