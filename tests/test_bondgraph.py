"""Bond graphs → port-Hamiltonian models → isolation tables (issue 2).

Covers: the paper's Table I, the structural and autodiff signatures agreeing on every built-in
model, the PH structure (J skew, R symmetric PSD, ẋ = (J − R)∇H + G u, y = Gᵀ∇H, the power
balance by autodiff), batching, a hand-written nonlinear model, the CLI's JSON, every bad-input
case, and a hypothesis property test over random bond graphs.
"""

from __future__ import annotations

import concurrent.futures
import json
import tomllib

import equinox as eqx
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import bond_graph_data, run_cli, to_toml, tree_allclose
from hypothesis import Phase, given, note, settings

import jfdi

BUILTINS = jfdi.builtin_models()


@pytest.fixture(scope="module", params=BUILTINS)
def builtin(request):
    return jfdi.load_model(request.param)


def random_points(model, seed: int, batch: tuple[int, ...] = ()):
    """A random state and input, magnitudes in [0.5, 2.5] (away from zero, so a modulated
    two-port in division causality stays well defined)."""
    rng = np.random.default_rng(seed)

    def draw(n):
        v = rng.uniform(0.5, 2.5, (n, *batch)) * rng.choice([-1.0, 1.0], (n, *batch))
        return jnp.asarray(v)

    return draw(model.n_states), draw(model.n_inputs)


# -- checks shared by the built-in models, the hand-written model and random bond graphs ----


def check_structure(model, x):
    """J skew-symmetric, R symmetric positive semidefinite, G of the right shape. Returns
    (J, R, G)."""
    J, R, G = model.structure(x, model.params)
    n, m = model.n_states, model.n_inputs
    assert J.shape == (n, n) and R.shape == (n, n) and G.shape == (n, m)
    scale = 1.0 + float(jnp.max(jnp.abs(R), initial=0.0))
    assert tree_allclose(J, -J.T), J
    assert tree_allclose(R, R.T), R
    assert np.all(np.linalg.eigvalsh(np.asarray(R)) >= -1e-12 * scale), R
    return J, R, G


def check_vector_field(model, x, u, structure=None):
    """ẋ = (J − R)∇H + G u, y = Gᵀ∇H, P_diss = ∇Hᵀ R ∇H, ∇H = jax.grad H."""
    J, R, G = model.structure(x, model.params) if structure is None else structure
    g = model.grad_hamiltonian(x)
    assert tree_allclose(g, jax.grad(model.hamiltonian)(x, model.params))
    f = model.vector_field(x, u)
    scale = float(jnp.max(jnp.abs(J @ g)) + jnp.max(jnp.abs(R @ g)) + jnp.max(jnp.abs(G @ u)))
    atol = 1e-12 * (1.0 + scale)
    assert tree_allclose(f, (J - R) @ g + G @ u, atol=atol), (f, (J - R) @ g + G @ u)
    assert tree_allclose(model.output(x), G.T @ g, atol=atol)
    pd = model.dissipation(x)
    assert tree_allclose(pd, g @ R @ g, atol=atol * (1.0 + float(jnp.max(jnp.abs(g)))))
    terms = model.dissipation_terms(x)
    assert tree_allclose(sum(terms.values()), pd, atol=atol * (1.0 + float(jnp.abs(pd))))
    for name, term in terms.items():
        assert float(term) >= -atol, (name, term)


def check_power_balance(model, x, u):
    """dH/dt (forward-mode autodiff along ẋ) = yᵀu − P_diss."""
    f = model.vector_field(x, u)
    _, dH = jax.jvp(model.hamiltonian, (x,), (f,))
    y = model.output(x)
    supplied = jnp.dot(y, u)
    pd = model.dissipation(x)
    scale = float(jnp.abs(supplied) + jnp.abs(pd) + jnp.abs(dH))
    assert abs(float(dH - (supplied - pd))) <= 1e-10 * scale + 1e-12, (dH, supplied, pd)
    assert float(pd) >= -1e-12 * (1.0 + scale)


# -- the paper's DC motor ---------------------------------------------------------------------


def test_dc_motor_reproduces_table_I():
    table = jfdi.isolation_table(jfdi.load_model("dc_motor"))
    assert table.signatures == {
        "Ra": {"phi_a"},
        "Re": {"phi_e"},
        "b": {"p"},
        "La": {"p", "phi_a"},
        "J": {"p", "phi_a"},
        "Le": {"phi_e"},
        "k": {"phi_a", "p"},
    }
    assert set(table.classes) == {
        frozenset({"J", "La", "k"}),
        frozenset({"Le", "Re"}),
        frozenset({"Ra"}),
        frozenset({"b"}),
    }
    assert len(table.classes) == 4
    assert table.numeric == table.signatures
    assert table.literal_differences() == {}
    assert table.class_of({"p", "phi_a"}) == {"J", "La", "k"}
    assert table.class_of({"p", "phi_e"}) is None
    assert table.class_of(set()) is None
    assert table.class_of_parameter("Re") == {"Le", "Re"}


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


# -- every built-in model ---------------------------------------------------------------------


def test_builtin_models_listed():
    assert {"dc_motor", "rlc", "three_tank", "two_mass"} <= set(BUILTINS)


def test_builtin_structural_equals_numeric(builtin):
    structural = builtin.structural_signatures()
    assert structural is not None
    assert set(structural) == set(builtin.params)
    assert structural == jfdi.numeric_signatures(builtin)
    assert structural == jfdi.numeric_signatures(builtin, n_samples=3, seed=7)
    table = jfdi.isolation_table(builtin)
    assert table.signatures == structural
    # Classes partition the parameters by signature.
    assert sorted(p for c in table.classes for p in c) == sorted(builtin.params)
    for c in table.classes:
        assert len({table.signatures[p] for p in c}) == 1
    assert len({table.signatures[next(iter(c))] for c in table.classes}) == len(table.classes)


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


# -- where the paper's literal rule differs ----------------------------------------------------


def test_three_tank_pipe_between_tanks():
    model = jfdi.load_model("three_tank")
    table = jfdi.isolation_table(model)
    assert table.signatures["R12"] == {"V1", "V2"}
    assert table.signatures["R23"] == {"V2", "V3"}
    assert table.signatures["Rout"] == {"V3"}
    literal = jfdi.literal_signatures(model.graph)
    assert literal["R12"] == frozenset()
    assert table.literal == literal
    diff = table.literal_differences()
    assert diff and "R12" in diff
    assert diff["R12"] == (frozenset(), frozenset({"V1", "V2"}))
    assert "Rout" not in diff
    # Ground truth: V̇1 = Q − (V1/C1 − V2/C2)/R12, ...
    P = {k: float(v) for k, v in model.params.items()}
    x, u = random_points(model, 1)
    h1, h2, h3 = (float(x[i]) / P[c] for i, c in enumerate(["C1", "C2", "C3"]))
    q12, q23, qout = (h1 - h2) / P["R12"], (h2 - h3) / P["R23"], h3 / P["Rout"]
    expected = [float(u[0]) - q12, q12 - q23, q23 - qout]
    assert tree_allclose(model.vector_field(x, u), jnp.asarray(expected))
    assert "R12" in table.format()


def test_two_mass_spring_does_not_touch_its_own_state():
    model = jfdi.load_model("two_mass")
    table = jfdi.isolation_table(model)
    sig = table.signatures
    assert "x12" not in sig["k12"]
    assert sig["k12"] == {"p1", "p2"}
    assert jfdi.numeric_signatures(model)["k12"] == sig["k12"]
    # ... while the rule says a C touches its own state.
    assert "x12" in table.literal["k12"]
    assert "k12" in table.literal_differences()


def test_rlc_signatures():
    sig = jfdi.isolation_table(jfdi.load_model("rlc")).signatures
    assert sig == {"R1": {"p_L"}, "L1": {"p_L", "q_C"}, "C1": {"p_L"}}


# -- a hand-written nonlinear model -------------------------------------------------------------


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


# -- the CLI ------------------------------------------------------------------------------------


def test_cli_table_json():
    r = run_cli("table", "dc_motor", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert set(data) == {"model", "states", "parameters", "signatures", "classes"}
    assert data["model"] == "dc_motor"
    assert data["states"] == sorted(data["states"]) == ["p", "phi_a", "phi_e"]
    assert data["parameters"] == sorted(data["parameters"])
    assert set(data["parameters"]) == {"Ra", "La", "k", "J", "b", "Re", "Le"}
    assert list(data["signatures"]) == sorted(data["signatures"])
    assert data["signatures"] == {
        "J": ["p", "phi_a"],
        "La": ["p", "phi_a"],
        "Le": ["phi_e"],
        "Ra": ["phi_a"],
        "Re": ["phi_e"],
        "b": ["p"],
        "k": ["p", "phi_a"],
    }
    assert all(c == sorted(c) for c in data["classes"])
    assert data["classes"] == sorted(data["classes"])
    assert data["classes"] == [["J", "La", "k"], ["Le", "Re"], ["Ra"], ["b"]]
    # The in-process JSON is the same.
    table = jfdi.isolation_table(jfdi.load_model("dc_motor"))
    assert table.to_json() == data


def test_cli_table_human(capsys):
    from jfdi._cli import main

    assert main(["table", "dc_motor"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split(None, 1)[1] for line in out.splitlines()[3:10]}
    assert rows["Ra"] == "phi_a"
    assert rows["Le"] == "phi_e"
    assert set(rows["k"].split(", ")) == {"p", "phi_a"}
    assert "{J, La, k}" in out and "{Le, Re}" in out


def test_cli_table_file(tmp_path, capsys):
    """A model file path gives the same table as the built-in name."""
    from jfdi._cli import main

    path = tmp_path / "motor.toml"
    path.write_text(to_toml(bond_graph_data(jfdi.load_bond_graph("dc_motor"))), "utf-8")
    assert main(["table", str(path), "--json"]) == 0
    from_file = json.loads(capsys.readouterr().out)
    assert main(["table", "dc_motor", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == from_file


def test_model_file_initial_states_and_signals(tmp_path):
    """``initial`` gives x0; ``state`` defaults to the element's name; source signals."""
    data = {
        "name": "signals",
        "description": "two sources",
        "bonds": [["V", "s"], ["s", "L1"], ["s", "z"], ["F", "z"], ["z", "C1"], ["z", "R1"]],
        "elements": {
            "V": {"type": "Se", "signal": "step", "before": -1.0, "value": 2.0, "at": 0.5},
            "F": {
                "type": "Sf",
                "signal": "sine",
                "value": 0.5,
                "amplitude": 2.0,
                "frequency": 0.25,
                "phase": 0.3,
            },
            "s": {"type": "1"},
            "z": {"type": "0"},
            "L1": {"type": "I", "value": 0.5, "state": "p", "initial": 1.5},
            "C1": {"type": "C", "value": 2.0, "initial": -0.25},
            "R1": {"type": "R", "value": 3.0},
        },
    }
    path = tmp_path / "signals.toml"
    path.write_text(to_toml(data), "utf-8")
    model = jfdi.load_model(str(path))
    assert model.name == "signals" and model.description == "two sources"
    assert model.state_names == ("p", "C1")
    assert model.input_names == ("V", "F")
    assert tree_allclose(model.x0, jnp.asarray([1.5, -0.25]))
    for t in [0.0, 0.25, 0.5, 1.7]:
        step = 2.0 if t >= 0.5 else -1.0
        sine = 0.5 + 2.0 * np.sin(2 * np.pi * 0.25 * t + 0.3)
        assert tree_allclose(model.inputs(jnp.asarray(t)), jnp.asarray([step, sine]))
    check_power_balance(model, *random_points(model, 0))


# -- bad input ----------------------------------------------------------------------------------


def _motorette(**changes):
    """A small valid model (Se → 1 ← I, R), as a file dict; ``changes`` edits elements."""
    data = {
        "name": "bad",
        "bonds": [["V", "s"], ["s", "R1"], ["s", "L1"]],
        "elements": {
            "V": {"type": "Se", "value": 1.0},
            "s": {"type": "1"},
            "R1": {"type": "R", "value": 2.0},
            "L1": {"type": "I", "value": 0.5, "state": "p"},
        },
    }
    for name, spec in changes.items():
        if spec is None:
            del data["elements"][name]
        else:
            data["elements"][name] = spec
    return data


def _with_bonds(data, bonds):
    return {**data, "bonds": data["bonds"] + bonds}


# name -> (model file dict or raw TOML text or None for no file, element named, extra words)
BAD_CASES = {
    "malformed_toml": ('name = "x"\nbonds = [["V", "s"]\n[elements.V]\n', None, ["TOML"]),
    "unknown_type": (_motorette(R1={"type": "Q", "value": 1.0}), "R1", ["unknown type"]),
    "missing_element": (_with_bonds(_motorette(), [["s", "Nope"]]), "Nope", []),
    "r_two_bonds": (
        _with_bonds(
            _motorette(s2={"type": "0"}, C2={"type": "C", "value": 1.0}),
            [["R1", "s2"], ["s2", "C2"]],
        ),
        "R1",
        ["bond"],
    ),
    "source_bond_in": (
        {**_motorette(), "bonds": [["s", "V"], ["s", "R1"], ["s", "L1"]]},
        "V",
        ["bond"],
    ),
    "r_bond_out": (
        {**_motorette(), "bonds": [["V", "s"], ["R1", "s"], ["s", "L1"]]},
        "R1",
        ["bond"],
    ),
    "negative_value": (_motorette(R1={"type": "R", "value": -1.0}), "R1", ["positive"]),
    "zero_value": (_motorette(L1={"type": "I", "value": 0.0}), "L1", ["positive"]),
    "nan_value": (_motorette(R1={"type": "R", "value": float("nan")}), "R1", ["finite"]),
    "inf_value": (_motorette(L1={"type": "I", "value": float("inf")}), "L1", ["finite"]),
    "string_value": (_motorette(R1={"type": "R", "value": "2"}), "R1", ["finite"]),
    "duplicate_state": (
        _with_bonds(_motorette(L2={"type": "I", "value": 1.0, "state": "p"}), [["s", "L2"]]),
        "L2",
        ["'p'"],
    ),
    "modulated_by_no_state": (
        _with_bonds(
            _motorette(
                T={"type": "TF", "value": 2.0, "modulated_by": "nowhere"},
                z={"type": "0"},
                C2={"type": "C", "value": 1.0},
            ),
            [["s", "T"], ["T", "z"], ["z", "C2"]],
        ),
        "T",
        ["nowhere"],
    ),
    "modulated_by_element_not_state": (
        _with_bonds(
            _motorette(
                T={"type": "TF", "value": 2.0, "modulated_by": "L1"},
                z={"type": "0"},
                C2={"type": "C", "value": 1.0},
            ),
            [["s", "T"], ["T", "z"], ["z", "C2"]],
        ),
        "T",
        ["modulated_by"],
    ),
    "disconnected": (
        _with_bonds(
            _motorette(
                z={"type": "0"}, C2={"type": "C", "value": 1.0}, R2={"type": "R", "value": 1.0}
            ),
            [["z", "C2"], ["z", "R2"]],
        ),
        "z",
        ["disconnected"],
    ),
    "derivative_causality": (
        {
            "name": "bad",
            "bonds": [["Se1", "1"], ["1", "I1"], ["1", "I2"]],
            "elements": {
                "Se1": {"type": "Se", "value": 1.0},
                "1": {"type": "1"},
                "I1": {"type": "I", "value": 1.0},
                "I2": {"type": "I", "value": 2.0},
            },
        },
        "I2",
        ["derivative causality"],
    ),
    "missing_file": (None, None, ["no such"]),
}


def _write_case(tmp_path, name):
    content = BAD_CASES[name][0]
    path = tmp_path / f"{name}.toml"
    if content is not None:
        path.write_text(content if isinstance(content, str) else to_toml(content), "utf-8")
    return path


def _check_error_output(case, path, code, out, err):
    _, element, words = BAD_CASES[case]
    assert code == 2, (out, err)
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    (line,) = lines
    assert line.startswith("jfdi: error: ")
    assert str(path) in line
    if element is not None:
        assert repr(element) in line, line
    for w in words:
        assert w in line, line
    assert out == ""


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input_cli(case, tmp_path, capsys):
    """``jfdi table FILE`` through the CLI's entry point, in process (fast)."""
    from jfdi._cli import main

    path = _write_case(tmp_path, case)
    code = main(["table", str(path)])
    captured = capsys.readouterr()
    _check_error_output(case, path, code, captured.out, captured.err)


# Each subprocess pays for importing JAX (~1.3 s of CPU): a representative few, in parallel.
SUBPROCESS_CASES = ["malformed_toml", "derivative_causality", "missing_file"]


def test_bad_input_cli_subprocess(tmp_path):
    """The real ``jfdi`` process: exit status 2, one line on stderr, no traceback."""
    paths = {case: _write_case(tmp_path, case) for case in SUBPROCESS_CASES}
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        futures = {c: pool.submit(run_cli, "table", str(p)) for c, p in paths.items()}
        results = {c: f.result() for c, f in futures.items()}
    for case, r in results.items():
        _check_error_output(case, paths[case], r.returncode, r.stdout, r.stderr)


def _build(data: dict):
    """The model-file dict through the Python builder."""
    bg = jfdi.BondGraph(data["name"])
    for name, spec in data["elements"].items():
        spec = dict(spec)
        bg.add(name, spec.pop("type"), spec.pop("value", None), **spec)
    for a, b in data["bonds"]:
        bg.bond(a, b)
    return bg.to_model()


@pytest.mark.parametrize("case", [c for c, v in BAD_CASES.items() if isinstance(v[0], dict)])
def test_bad_input_builder(case):
    data, element, words = BAD_CASES[case]
    with pytest.raises(jfdi.ModelError) as info:
        _build(data)
    assert isinstance(info.value, ValueError)
    assert isinstance(info.value, jfdi.JfdiInputError)
    msg = str(info.value)
    assert "\n" not in msg
    if element is not None:
        assert repr(element) in msg
    for w in words:
        assert w in msg
    # And through from_dict (the file format without a file).
    with pytest.raises(jfdi.ModelError):
        jfdi.BondGraph.from_dict(tomllib.loads(to_toml(data)), source="<dict>").to_model()


def test_derivative_causality_is_a_causality_error():
    with pytest.raises(jfdi.CausalityError, match="derivative causality"):
        _build(BAD_CASES["derivative_causality"][0])


def test_derivative_causality_names_both_storages():
    with pytest.raises(jfdi.CausalityError) as info:
        _build(BAD_CASES["derivative_causality"][0])
    assert "'I1'" in str(info.value) and "'I2'" in str(info.value)


def test_bad_input_missing_file_and_builtin():
    with pytest.raises(jfdi.ModelError, match="no such model file"):
        jfdi.load_model("/nonexistent/dir/model.toml")
    with pytest.raises(jfdi.ModelError, match="no such model file or built-in"):
        jfdi.load_model("no_such_builtin")


def test_bad_input_builder_add_errors():
    bg = jfdi.BondGraph("b").add("s", "1")
    with pytest.raises(jfdi.ModelError, match="defined twice"):
        bg.add("s", "0")
    with pytest.raises(jfdi.ModelError, match="unknown key 'state'"):
        bg.add("R1", "R", 1.0, state="x")
    with pytest.raises(jfdi.ModelError, match="nonzero"):
        bg.add("T", "TF", 0.0)
    with pytest.raises(jfdi.ModelError, match="identifier"):
        bg.add("L", "I", 1.0, state="not a name")


# -- random bond graphs (hypothesis) -------------------------------------------------------------

POSITIVE = st.floats(0.2, 5.0, allow_nan=False, allow_infinity=False)


@st.composite
def bond_graphs(draw):
    """Random bond graphs: a tree or chain of 0-/1-junctions joined by bonds, TFs or GYs
    (sometimes modulated by a state), each junction with 1-3 I/C/R elements, 1-2 sources.

    Choices lean towards graphs that keep integral causality (alternating junction types across
    a bond or TF, equal types across a GY, the junction's natural storage first, a source of
    the junction's kind) so that a good share compiles; the rest must give a CausalityError.
    """
    n = draw(st.integers(1, 5), label="junctions")
    chain = draw(st.booleans(), label="chain")
    parents = [None] + [i - 1 if chain else draw(st.integers(0, i - 1)) for i in range(1, n)]
    vias = [None] + [draw(st.sampled_from(["bond", "bond", "TF", "GY"])) for _ in range(1, n)]
    jtypes = [draw(st.sampled_from("01"))]
    for i in range(1, n):
        pt = jtypes[parents[i]]
        natural = pt if vias[i] == "GY" else ("1" if pt == "0" else "0")
        jtypes.append(draw(st.sampled_from([natural, natural, natural, "0", "1"])))
    junctions = [f"j{i}" for i in range(n)]
    elements: list[tuple[str, str, float | None, dict]] = [
        (j, t, None, {}) for j, t in zip(junctions, jtypes, strict=True)
    ]
    bonds: list[tuple[str, str]] = []
    storages: list[str] = []
    for i, j in enumerate(junctions):
        natural = "I" if jtypes[i] == "1" else "C"
        first = draw(st.sampled_from([natural] * 4 + ["I", "C", "R"]))
        kinds = [first, *draw(st.lists(st.sampled_from("RRRIC"), max_size=2))]
        for k, kind in enumerate(kinds):
            name = f"{kind}{i}_{k}"
            elements.append((name, kind, draw(POSITIVE), {}))
            bonds.append((j, name))
            if kind in "IC":
                storages.append(name)
    if not storages:
        kind = "I" if jtypes[0] == "1" else "C"
        elements.append((f"{kind}0_s", kind, draw(POSITIVE), {}))
        bonds.append((junctions[0], f"{kind}0_s"))
        storages.append(f"{kind}0_s")
    for i in range(1, n):
        a, b = junctions[parents[i]], junctions[i]
        if draw(st.booleans()):
            a, b = b, a
        if vias[i] == "bond":
            bonds.append((a, b))
        else:
            name = f"{vias[i]}{i}"
            extra = {}
            if draw(st.booleans()):
                extra["modulated_by"] = draw(st.sampled_from(storages))
            value = draw(POSITIVE) * draw(st.sampled_from([1.0, -1.0]))
            elements.append((name, vias[i], value, extra))
            bonds += [(a, name), (name, b)]
    for s in range(draw(st.integers(1, 2))):
        at = draw(st.integers(0, n - 1))
        natural = "Se" if jtypes[at] == "1" else "Sf"
        kind = draw(st.sampled_from([natural] * 3 + ["Se", "Sf"]))
        elements.append((f"{kind}{s}", kind, draw(st.floats(-3.0, 3.0)), {}))
        bonds.append((f"{kind}{s}", junctions[at]))
    bg = jfdi.BondGraph("random")
    for name, kind, value, extra in elements:
        bg.add(name, kind, value, **extra)
    for a, b in bonds:
        bg.bond(a, b)
    return bg


CAUSALITY_PROBLEMS = ("derivative causality", "algebraic loop", "feedthrough", "causality conflict")


def compile_or_reject(bg):
    """``bg.to_model()``, or None when it raises the causality error (any other error fails)."""
    try:
        return bg.to_model()
    except jfdi.CausalityError as e:
        note(f"rejected: {e}")
        assert any(p in str(e) for p in CAUSALITY_PROBLEMS), str(e)
        # The message names an element of the graph.
        assert any(repr(n) in str(e) for n in bg.elements), str(e)
        return None


@given(bg=bond_graphs(), seed=st.integers(0, 2**32 - 1))
def test_random_bond_graphs(bg, seed):
    note(to_toml(bond_graph_data(bg)))
    model = compile_or_reject(bg)
    if model is None:
        return
    x, u = random_points(model, seed)
    check_vector_field(model, x, u, check_structure(model, x))
    check_power_balance(model, x, u)
    structural = model.structural_signatures()
    assert structural == jfdi.numeric_signatures(model, n_samples=2, seed=seed % 1000)
    # The model file written from the graph means the same model.
    again = jfdi.BondGraph.from_dict(tomllib.loads(to_toml(bond_graph_data(bg)))).to_model()
    assert tree_allclose(again.vector_field(x, u), model.vector_field(x, u))
    assert set(jfdi.literal_signatures(bg)) == set(model.params)


def test_random_bond_graphs_mostly_compile():
    """The generator is useful: a good share of its graphs compile (and the rest give a
    CausalityError, never another error)."""
    outcomes = []

    @settings(max_examples=150, database=None, phases=[Phase.generate], derandomize=True)
    @given(bg=bond_graphs())
    def sample(bg):
        outcomes.append(compile_or_reject(bg) is not None)

    sample()
    assert len(outcomes) >= 100
    assert sum(outcomes) >= 0.25 * len(outcomes), sum(outcomes)
    assert not all(outcomes)  # and rejections do occur
