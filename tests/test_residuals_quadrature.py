"""The shared quadrature accumulator of the residual families (jfdi._residuals.quadrature):
trapezoid O(dt²), with the Euler–Maclaurin end correction O(dt⁴), and a restart.

Reference: ∫₀¹ eᵗ sin 3t dt in closed form (the observed convergence order), and a restart
making the correction vanish.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jfdi._residuals.quadrature import Quadrature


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
