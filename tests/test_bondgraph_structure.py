"""The bond-graph compiler's port-Hamiltonian models (jfdi._bondgraph.compile): every built-in
model's structure and power balance, its batched forms, and the DC motor's equations.

References: the PH identities themselves (J skew, R symmetric PSD, ẋ = (J − R)∇H + G u,
y = Gᵀ∇H, dH/dt = yᵀu − P_diss with ∇H and dH/dt by autodiff), the generic base-class vector
field, per-column evaluation for the batched forms, and the paper's Eq. 9/10 written out by
hand for the DC motor.
"""

from __future__ import annotations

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

# -- the paper's DC motor ----------------------------------------------------------------------


def test_dc_motor_matches_eq_9():
    """The motor's equations (Eq. 9, with the errata: the gyrator modulus is k·φ_e, p/J)."""
    model = jfdi.load_model("dc_motor")
    P = {k: float(v) for k, v in model.params.items()}
    x, u = random_points(model, 3)
    phi_a, p, phi_e = (float(v) for v in x)
    assert model.state_names == ("phi_a", "p", "phi_e")
    assert model.input_names == ("Va", "Ve")
    Va, Ve = (float(v) for v in u)
    ia, w, ie = phi_a / P["La"], p / P["J"], phi_e / P["Le"]
    kphi = P["k"] * phi_e
    expected = [Va - P["Ra"] * ia - kphi * w, kphi * ia - P["b"] * w, Ve - P["Re"] * ie]
    assert tree_allclose(model.vector_field(x, u), jnp.asarray(expected))
    assert tree_allclose(model.output(x), jnp.asarray([ia, ie]))
    J, R, G = model.structure(x, model.params)
    # Eq. 10 in this state order (φa, p, φe): J[φa, p] = −kφe, J[p, φa] = +kφe.
    assert tree_allclose(J, jnp.asarray([[0.0, -kphi, 0.0], [kphi, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    assert tree_allclose(R, jnp.diag(jnp.asarray([P["Ra"], P["b"], P["Re"]])))
    assert tree_allclose(G, jnp.asarray([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]))
    assert tree_allclose(model.inputs(jnp.asarray(0.0)), jnp.asarray([12.0, 10.0]))


# -- every built-in model ----------------------------------------------------------------------

BUILTINS = jfdi.builtin_models()


def test_builtin_models_listed():
    assert {"dc_motor", "rlc", "three_tank", "two_mass"} <= set(BUILTINS)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_builtin_structure(builtin, seed):
    x, u = random_points(builtin, seed)
    check_vector_field(builtin, x, u, check_structure(builtin, x))
    # The bond graph's elementwise program agrees with the generic (J − R)∇H + G u.
    generic = jfdi.AbstractPortHamiltonian.vector_field(builtin, x, u)
    assert tree_allclose(builtin.vector_field(x, u), generic)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_builtin_power_balance(builtin, seed):
    x, u = random_points(builtin, 10 + seed)
    check_power_balance(builtin, x, u)
    # Scaled parameters: the balance holds for any parameter values, not just the nominal ones.
    rng = np.random.default_rng(seed)
    scaled = builtin.with_params(
        **{k: float(v) * rng.uniform(0.5, 2.0) for k, v in builtin.params.items()}
    )
    check_power_balance(scaled, x, u)


def test_builtin_batched_equals_per_column(builtin):
    B = 5
    x, u = random_points(builtin, 42, batch=(B,))
    f = builtin.vector_field(x, u)
    y = builtin.output(x)
    H = builtin.hamiltonian(x)
    g = builtin.grad_hamiltonian(x)
    pd = builtin.dissipation(x)
    terms = builtin.dissipation_terms(x)
    assert f.shape == (builtin.n_states, B)
    assert y.shape == (builtin.n_inputs, B)
    assert H.shape == pd.shape == (B,)
    assert g.shape == x.shape
    generic = jfdi.AbstractPortHamiltonian.vector_field(builtin, x, u)
    assert tree_allclose(f, generic)
    for b in range(B):
        xb, ub = x[:, b], u[:, b]
        assert tree_allclose(f[:, b], builtin.vector_field(xb, ub))
        assert tree_allclose(y[:, b], builtin.output(xb))
        assert tree_allclose(H[b], builtin.hamiltonian(xb))
        assert tree_allclose(g[:, b], builtin.grad_hamiltonian(xb))
        assert tree_allclose(pd[b], builtin.dissipation(xb))
        assert tree_allclose({k: v[b] for k, v in terms.items()}, builtin.dissipation_terms(xb))
    # Two trailing batch axes.
    x2 = x.reshape(builtin.n_states, 1, B)
    u2 = u.reshape(builtin.n_inputs, 1, B)
    assert tree_allclose(builtin.vector_field(x2, u2), f.reshape(-1, 1, B))


def test_builtin_batched_params(builtin):
    """Parameter leaves of batch shape: lane b uses parameter values b."""
    B = 4
    x, u = random_points(builtin, 5, batch=(B,))
    rng = np.random.default_rng(0)
    pb = {k: v * jnp.asarray(rng.uniform(0.5, 2.0, B)) for k, v in builtin.params.items()}
    f = builtin.vector_field(x, u, pb)
    pd = builtin.dissipation(x, pb)
    for b in range(B):
        p = {k: v[b] for k, v in pb.items()}
        assert tree_allclose(f[:, b], builtin.vector_field(x[:, b], u[:, b], p))
        assert tree_allclose(pd[b], builtin.dissipation(x[:, b], p))
