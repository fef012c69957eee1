"""Shared test helpers (imported by the test modules; ``conftest.py`` puts this folder on the
path the usual pytest way): tree comparison and model-file TOML, the CLI in a subprocess, the
port-Hamiltonian checks, the bad model files, the DC motor single-run references and the
study-engine fixtures' studies and recounts. The fixtures themselves live in ``conftest.py``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
import tomli_w
from scipy.integrate import cumulative_trapezoid

import jfdi


def tree_allclose(x, y, rtol: float = 1e-10, atol: float = 1e-12) -> bool:
    """Same PyTree structure and every pair of leaves allclose (shapes must match)."""
    xs, xt = jax.tree.flatten(x)
    ys, yt = jax.tree.flatten(y)
    if xt != yt:
        return False
    for a, b in zip(xs, ys, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or not np.allclose(a, b, rtol=rtol, atol=atol):
            return False
    return True


def to_toml(data: dict) -> str:
    """A model-file dict (``name``, ``description``, ``bonds``, ``elements``) as TOML text
    (NaN and infinities included: bad-input tests write them on purpose)."""
    return tomli_w.dumps(data)


def bond_graph_data(bg) -> dict:
    """A :class:`jfdi.BondGraph` built in Python, as a model-file dict (for ``note()`` and for
    reproducing a failing generated graph as a file)."""
    elements = {}
    for e in bg.elements.values():
        spec: dict = {"type": e.type}
        if e.signal is not None:
            spec["value"] = e.signal.value
        elif e.value is not None:
            spec["value"] = e.value
        if e.state is not None and e.state != e.name:
            spec["state"] = e.state
        if e.modulated_by is not None:
            spec["modulated_by"] = e.modulated_by
        if e.initial:
            spec["initial"] = e.initial
        elements[e.name] = spec
    return {
        "name": bg.name,
        "bonds": [[b.source, b.target] for b in bg.bonds],
        "elements": elements,
    }


CLI_ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


def run_cli(*args: str, timeout: float = 300):
    """``jfdi ARGS`` in a fresh interpreter (exit code and output as a user sees them)."""
    return subprocess.run(
        [sys.executable, "-m", "jfdi._cli", *map(str, args)],
        capture_output=True,
        text=True,
        env=CLI_ENV,
        timeout=timeout,
    )


def run_cli_here(*args: str):
    """``jfdi ARGS`` in this process (``main``'s exit code, its stdout and stderr), for the
    refusals a test checks by the dozen: the same entry point as :func:`run_cli` without a
    fresh interpreter's start-up. An exception ``main`` lets through fails the test, as a
    traceback would."""
    import contextlib
    import io
    import types

    from jfdi._cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return types.SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


# -- port-Hamiltonian checks: built-in models, hand-written models and random bond graphs ------


def random_points(model, seed: int, batch: tuple[int, ...] = ()):
    """A random state and input, magnitudes in [0.5, 2.5] (away from zero, so a modulated
    two-port in division causality stays well defined)."""
    rng = np.random.default_rng(seed)

    def draw(n):
        v = rng.uniform(0.5, 2.5, (n, *batch)) * rng.choice([-1.0, 1.0], (n, *batch))
        return jnp.asarray(v)

    return draw(model.n_states), draw(model.n_inputs)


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


# -- bad model files (the ``jfdi table`` CLI and the Python builder read the same cases) --------


def motorette(**changes):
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
BAD_MODELS = {
    "malformed_toml": ('name = "x"\nbonds = [["V", "s"]\n[elements.V]\n', None, ["TOML"]),
    "unknown_type": (motorette(R1={"type": "Q", "value": 1.0}), "R1", ["unknown type"]),
    "missing_element": (_with_bonds(motorette(), [["s", "Nope"]]), "Nope", []),
    "r_two_bonds": (
        _with_bonds(
            motorette(s2={"type": "0"}, C2={"type": "C", "value": 1.0}),
            [["R1", "s2"], ["s2", "C2"]],
        ),
        "R1",
        ["bond"],
    ),
    "source_bond_in": (
        {**motorette(), "bonds": [["s", "V"], ["s", "R1"], ["s", "L1"]]},
        "V",
        ["bond"],
    ),
    "r_bond_out": (
        {**motorette(), "bonds": [["V", "s"], ["R1", "s"], ["s", "L1"]]},
        "R1",
        ["bond"],
    ),
    "negative_value": (motorette(R1={"type": "R", "value": -1.0}), "R1", ["positive"]),
    "zero_value": (motorette(L1={"type": "I", "value": 0.0}), "L1", ["positive"]),
    "nan_value": (motorette(R1={"type": "R", "value": float("nan")}), "R1", ["finite"]),
    "inf_value": (motorette(L1={"type": "I", "value": float("inf")}), "L1", ["finite"]),
    "string_value": (motorette(R1={"type": "R", "value": "2"}), "R1", ["finite"]),
    "duplicate_state": (
        _with_bonds(motorette(L2={"type": "I", "value": 1.0, "state": "p"}), [["s", "L2"]]),
        "L2",
        ["'p'"],
    ),
    "modulated_by_no_state": (
        _with_bonds(
            motorette(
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
            motorette(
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
            motorette(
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


def build_model(data: dict):
    """A model-file dict through the Python builder."""
    bg = jfdi.BondGraph(data["name"])
    for name, spec in data["elements"].items():
        spec = dict(spec)
        bg.add(name, spec.pop("type"), spec.pop("value", None), **spec)
    for a, b in data["bonds"]:
        bg.bond(a, b)
    return bg.to_model()


# -- single runs of the DC motor ------------------------------------------------------------------

F = jfdi.FaultSpec
simulate_jit = eqx.filter_jit(jfdi.simulate)

# The model file's values (jfdi/models/dc_motor.toml).
NOMINAL = dict(Va=12.0, Ra=1.0, La=0.5, Ve=10.0, Re=10.0, Le=5.0, k=0.1, J=0.5, b=0.5)

# Shared horizon of the run_single tests (one compile for all of them).
T_END, DT = 5.0, 1e-3
ABRUPT_B = F("b", 1.0, 1.2345)  # onset between the samples 1.234 and 1.235
DRIFT_LA = F("La", 0.7, 0.5, 1.5)
COARSE = dict(t_end=T_END, dt=1e-2, max_step=1e-2, threshold=1.0, iso_thresholds=1.0)

# Batch size of the vmap, noise and failure tests (one compile: the ``short`` fixture).
N_SCENARIOS = 1000


def no_alarm_detector(grid=()):
    return jfdi.Detector(jnp.asarray(np.inf), jnp.asarray(grid, float).reshape(-1))


def supplied_energy(traj):
    """∫₀ᵗ |yᵀu| dτ at every sample (trapezoid on the samples)."""
    power = np.sum(traj["y_meas"] * traj["u"], axis=1)
    return cumulative_trapezoid(np.abs(power), traj["t"], initial=0.0)


def random_scenarios(model, seed: int, n: int = N_SCENARIOS) -> jfdi.Scenario:
    """``n`` single-fault scenarios (random parameter, abrupt or drift, value nominal ×
    U(0.5, 1.5), t0 ∈ [0.2, 0.8], t1 = t0 + U(0.05, 0.3), σ = 1e-3), on a trailing axis."""
    rng = np.random.default_rng(seed)
    names = model.parameter_names
    nominal = np.array([float(model.params[p]) for p in names])
    param = rng.integers(0, len(names), n)
    kind = rng.integers(0, 2, n)  # abrupt / drift
    value = nominal[param] * rng.uniform(0.5, 1.5, n)
    t0 = rng.uniform(0.2, 0.8, n)
    t1 = t0 + rng.uniform(0.05, 0.3, n)
    faults = jfdi.Faults(
        jnp.asarray(param)[None],
        jnp.asarray(kind)[None],
        jnp.asarray(value)[None],
        jnp.asarray(t0)[None],
        jnp.asarray(t1)[None],
        jnp.ones((1, n), bool),
    )
    nch = model.n_states + model.n_inputs
    return jfdi.Scenario(
        {p: jnp.full((n,), model.params[p]) for p in names},
        faults,
        jnp.full((nch, n), 1e-3),
        jfdi.scenario_keys(seed, jnp.arange(n)),
    )


def lane(tree, i):
    """Lane ``i`` of a states-major (trailing batch axis) pytree."""
    return jax.tree.map(lambda a: a[..., i], tree)


def assert_summaries_close(a, b, rtol=1e-10, atol=1e-11):
    # atol: R_d is a difference of ~100 J terms; reassociation leaves ~1e-14 J.
    for name in ("status", "score", "alarm", "crossings", "r_max", "x_max", "energy_in"):
        np.testing.assert_allclose(
            np.asarray(getattr(a, name)),
            np.asarray(getattr(b, name)),
            rtol=rtol,
            atol=atol,
            equal_nan=True,
            err_msg=name,
        )
    np.testing.assert_allclose(a.rd_final, b.rd_final, rtol=rtol, atol=atol, equal_nan=True)


# -- studies --------------------------------------------------------------------------------------

# The small study dict of the validation tests (valid as it is; tests change one field).
SMALL_STUDY = dict(
    name="v",
    model="dc_motor",
    t_end=1.0,
    dt=0.01,
    max_step=0.01,
    scenarios=16,
    chunk=16,
    detector={"calibration": 16},
)

# The shared study of the study-engine tests (the ``base_run`` fixture in conftest.py): DC
# motor, dt = max_step = 10 ms, chunk 16, seed 11. A long horizon makes a chunk take ~0.1 s, so
# the crash test can kill the run between chunks; compile time does not depend on the horizon
# (the time loop is a scan).
BASE_STUDY = """\
name = "test_base"
model = "dc_motor"
t_end = 50.0
dt = 0.01
max_step = 0.01
scenarios = 160
seed = 11
healthy_fraction = 0.5
chunk = 16

[faults]
magnitude = [-0.3, -0.05, 0.05, 0.3]

[noise]
sigma = [0.0, 0.001]

[detector]
calibration = 32
"""
N_BASE, CHUNK = 160, 16

# La → 10⁻⁴ La makes the armature stiff (time constant 50 µs) for RK4 at 10 ms: those plants
# blow up. 40 scenarios and 24 calibration runs in chunks of 16: both end with a partial chunk.
FAILING_STUDY = (
    BASE_STUDY.replace("scenarios = 160", "scenarios = 40")
    .replace("calibration = 32", "calibration = 24")
    .replace(
        "magnitude = [-0.3, -0.05, 0.05, 0.3]",
        'parameters = ["La"]\nkinds = ["abrupt"]\nmagnitude = [-0.9999, 0.5]',
    )
)


def quiet(*args, **kw):
    pass


def _jfdi_command() -> list[str]:
    script = Path(sys.executable).with_name("jfdi")
    return [str(script)] if script.exists() else [sys.executable, "-m", "jfdi._cli"]


JFDI = _jfdi_command()


def jfdi_cli(*args, env, timeout=300):
    """The installed ``jfdi`` script with ARGS under ``env`` (the ``env`` fixture: a shared
    persistent JAX compilation cache)."""
    return subprocess.run(
        [*JFDI, *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout
    )


def one_line_error(p) -> str:
    """A finished ``jfdi`` process refused its input: exit 2, one ``jfdi: error:`` line."""
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("jfdi: error: ")
    return lines[0]


def auc_rank(pos, neg) -> float:
    """Mann–Whitney U / (n_pos n_neg) from mid-ranks (ties get the average rank)."""
    pos, neg = np.asarray(pos, float), np.asarray(neg, float)
    ranks = scipy.stats.rankdata(np.concatenate([pos, neg]))
    n1, n0 = pos.size, neg.size
    return (ranks[:n1].sum() - n1 * (n1 + 1) / 2) / (n1 * n0)


def recount(df, labels: list[str]) -> dict:
    """The summary's headline numbers, recounted row by row."""
    mat = {(t, p): 0 for t in labels for p in labels}
    pos, neg, det_h, det_f, iso = [], [], [], [], []
    for row in df.itertuples(index=False):
        if row.status != "ok":
            continue
        faulty = row.fault != "none"
        true = row.true_class if faulty else "none"
        pred = row.isolated if row.detected else "none"
        mat[true, pred] += 1
        (pos if faulty else neg).append(row.score)
        (det_f if faulty else det_h).append(bool(row.detected))
        if faulty and row.detected:
            iso.append(row.fault in row.isolated.split("|"))
    return {
        "matrix": [[mat[t, p] for p in labels] for t in labels],
        "roc_auc": auc_rank(pos, neg) if pos and neg else None,
        "false_alarm_rate": sum(det_h) / len(det_h) if det_h else None,
        "detection_rate": sum(det_f) / len(det_f) if det_f else None,
        "isolation_accuracy": sum(iso) / len(iso) if iso else None,
        "healthy": len(neg),
        "faulty": len(pos),
    }


def check_summary_against_table(summary, df):
    """A DC motor study's summary against :func:`recount` of its per-scenario table."""
    labels = summary["confusion"]["labels"]
    classes = sorted(
        "|".join(sorted(c)) for c in jfdi.isolation_table(jfdi.load_model("dc_motor")).classes
    )
    assert labels == classes + ["unknown", "none"]
    ref = recount(df, labels)
    assert summary["confusion"]["matrix"] == ref["matrix"]
    for key in ("roc_auc", "false_alarm_rate", "detection_rate", "isolation_accuracy"):
        if ref[key] is None:
            assert summary[key] is None, key
        else:
            assert summary[key] == pytest.approx(ref[key], abs=1e-12), key
    assert summary["healthy"] == ref["healthy"] and summary["faulty"] == ref["faulty"]
    assert summary["scenarios"] == len(df)
    assert summary["failed"] == int((df["status"] != "ok").sum())


def friction_rig_detect(folder, study: str, seed: int):
    """A noisy friction-rig log (friction 1 → 10 at 10 s, σ = 0.01) at ``folder/rig.csv``
    and ``jfdi.detect`` on it with built-in ``study``'s rule (64 calibration runs), outputs in
    ``folder/out``: (detection, the CSV path)."""
    import jfdi

    run = jfdi.run_single(
        jfdi.load_model("friction_rig"),
        [jfdi.FaultSpec("friction", 10.0, 10.0)],
        t_end=20.0,
        dt=0.01,
        noise=0.01,
        seed=seed,
    )
    path = folder / "rig.csv"
    run.to_csv(path)
    rule = jfdi.load_study(study).replace(calibration=64)
    det = jfdi.detect("friction_rig", path, study=rule, out=folder / "out", identify=False)
    return det, path
