"""A hand-written nonlinear model on the port-Hamiltonian base class (jfdi._model.ph): a
damped pendulum's structure, power balance, isolation table (numeric signatures only) and
batched forms.

References: the pendulum's equations of motion written out by hand, the PH identities
(``helpers.check_*``) and per-column evaluation for the batched forms.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    check_power_balance,
    check_structure,
    check_vector_field,
    random_points,
    tree_allclose,
)

import jfdi


class Pendulum(jfdi.AbstractPortHamiltonian):
    """H = p²/(2m) + m g l (1 − cos q), J = [[0, 1], [−1, 0]], R = diag(0, d), G = [[0], [1]]."""

    name: str = eqx.field(static=True)
    state_names: tuple[str, ...] = eqx.field(static=True)
    input_names: tuple[str, ...] = eqx.field(static=True)
    params: dict
    x0: jax.Array

    def __init__(self, m=1.3, g=9.81, l=0.7, d=0.4):  # noqa: E741
        self.name = "pendulum"
        self.state_names = ("q", "p")
        self.input_names = ("tau",)
        self.params = {k: jnp.asarray(v, dtype=float) for k, v in dict(m=m, g=g, l=l, d=d).items()}
        self.x0 = jnp.asarray([0.2, 0.0])

    def hamiltonian(self, x, params=None):
        p = self._p(params)
        return x[1] ** 2 / (2 * p["m"]) + p["m"] * p["g"] * p["l"] * (1 - jnp.cos(x[0]))

    def structure(self, x, params=None):
        p = self._p(params)
        J = jnp.asarray([[0.0, 1.0], [-1.0, 0.0]])
        R = jnp.asarray([[0.0, 0.0], [0.0, 1.0]]) * p["d"]
        G = jnp.asarray([[0.0], [1.0]])
        return J, R, G

    def inputs(self, t):
        return jnp.zeros((1,)) + 0 * t


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pendulum_ph(seed):
    model = Pendulum()
    x, u = random_points(model, seed)
    check_vector_field(model, x, u, check_structure(model, x))
    check_power_balance(model, x, u)
    P = {k: float(v) for k, v in model.params.items()}
    q, p = (float(v) for v in x)
    expected = [p / P["m"], -P["m"] * P["g"] * P["l"] * np.sin(q) - P["d"] * p / P["m"] + u[0]]
    assert tree_allclose(model.vector_field(x, u), jnp.asarray(expected))
    assert tree_allclose(model.output(x), jnp.asarray([p / P["m"]]))
    assert tree_allclose(model.dissipation(x), P["d"] * (p / P["m"]) ** 2)


def test_pendulum_isolation_table():
    model = Pendulum()
    assert model.structural_signatures() is None
    table = jfdi.isolation_table(model)
    assert table.signatures == {"m": {"q", "p"}, "g": {"p"}, "l": {"p"}, "d": {"p"}}
    assert table.numeric == table.signatures
    assert set(table.classes) == {frozenset({"m"}), frozenset({"g", "l", "d"})}
    assert table.literal is None and table.literal_differences() == {}
    assert set(table.to_json()) == {"model", "states", "parameters", "signatures", "classes"}


def test_pendulum_batched():
    model = Pendulum()
    B = 4
    x, u = random_points(model, 9, batch=(B,))
    f = model.vector_field(x, u)
    y, pd, H = model.output(x), model.dissipation(x), model.hamiltonian(x)
    assert f.shape == (2, B) and y.shape == (1, B) and pd.shape == H.shape == (B,)
    for b in range(B):
        assert tree_allclose(f[:, b], model.vector_field(x[:, b], u[:, b]))
        assert tree_allclose(y[:, b], model.output(x[:, b]))
        assert tree_allclose(pd[b], model.dissipation(x[:, b]))
        assert tree_allclose(H[b], model.hamiltonian(x[:, b]))


def test_pendulum_batched_params():
    model = Pendulum()
    B = 3
    x, u = random_points(model, 4, batch=(B,))
    pb = dict(model.params)
    pb["m"] = jnp.asarray([1.0, 2.0, 4.0])
    f = model.vector_field(x, u, pb)
    for b in range(B):
        p = {k: (v[b] if v.ndim else v) for k, v in pb.items()}
        assert tree_allclose(f[:, b], model.vector_field(x[:, b], u[:, b], p))
