"""Signatures of sensor and actuator faults in every residual family, from the structure:
which residuals read the faulty channel.

- **State residuals** r_i = x_i − ∫ f_i^nom(x_meas, u): a sensor fault on a channel that
  gives a measured state x_j (a model without detectors: the state itself; a sensed model:
  the state rebuilt from that reading) enters r_j and every r_i whose vector field reads
  x_j; an actuator fault on source s (the plant gets the faulty input, the residuals the
  commanded one) enters every r_i whose vector field reads u_s. Which f_i read which x_j and
  u_s is the sparsity of ∂f/∂x and ∂f/∂u (autodiff at random points, as for parameters).
- **ARRs**: every ARR whose expressions read the detector (its reading, derivative or
  smoothed derivative) or the source (u_s or its rate).
- **R_d**: a sensor fault on a channel R_d reads (a measured state or port output); an
  actuator fault through the supplied power yᵀu (computed with the commanded u).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import symbols as S


def _jacobian_sparsity(model, n_samples: int = 5, seed: int = 0):
    """(∂f/∂x, ∂f/∂u) sparsity as booleans (state, state), (state, input)."""
    rng = np.random.default_rng(seed)
    n, m = model.n_states, model.n_inputs
    dtype = model.x0.dtype
    fx = jax.jit(jax.jacfwd(lambda x, u: model.vector_field(x, u, model.params), argnums=(0, 1)))
    sx, su = np.zeros((n, n), bool), np.zeros((n, m), bool)
    for _ in range(n_samples):
        x = jnp.asarray(rng.standard_normal(n), dtype)
        u = jnp.asarray(rng.standard_normal(m), dtype)
        jx, ju = fx(x, u)
        jx, ju = np.asarray(jx).reshape(n, n), np.asarray(ju).reshape(n, m)
        sx |= (jx != 0) & ~np.isnan(jx)
        su |= (ju != 0) & ~np.isnan(ju)
    return sx, su


def _arr_reads(graph) -> dict[str, set[str]]:
    """{ARR name: the signals its expressions read, ``(READING | INPUT, name)``} (their
    derivative and smoothed forms folded onto the signal)."""
    from .arrs import derive_arrs

    out = {}
    for a in derive_arrs(graph).arrs:
        exprs = [a.integrand, a.potential]
        for _, rate, shift, _ in a.states:
            exprs += [rate, shift]
        names = set()
        for e in exprs:
            for s in getattr(e, "free_symbols", ()):
                sig = S.signal(s)
                if sig is not None:
                    names.add(sig)
        out[a.name] = names
    return out


def fault_signatures(model) -> tuple[dict, dict]:
    """``(sensor_faults, actuator_faults)``: {name: {family: sorted residual names}} for
    every sensor (``jfdi._scenario.faults.sensor_names``) and source; families ``energy``
    (``["R_d"]`` or ``[]``), ``state`` (``r_<state>``) and ``arr`` (ARR names). Families
    that do not run (a sensed model whose detectors do not determine every state) are
    empty."""
    from .._scenario.faults import sensor_names

    states = tuple(model.state_names)
    n = len(states)
    sx, su = _jacobian_sparsity(model)
    detectors = tuple(model.detector_names)
    families = not detectors or all(model.reconstructable)
    graph = getattr(model, "graph", None)
    reads = _arr_reads(graph) if detectors and graph is not None else {}

    def state_set(direct: set[int], through: np.ndarray) -> list[str]:
        hit = set(direct) | {i for i in range(n) if through[i]}
        return sorted(f"r_{states[i]}" for i in hit) if families else []

    sensors = {}
    for c, name in enumerate(sensor_names(model)):
        if detectors:
            js = [j for j, d in enumerate(model.state_detectors or ()) if d == c]
        else:
            js = [c] if c < n else []
        through = sx[:, js].any(axis=1) if js else np.zeros(n, bool)
        energy = families and (bool(js) or (not detectors and c >= n))
        sensors[name] = {
            "energy": ["R_d"] if energy else [],
            "state": state_set(set(js), through),
            "arr": sorted(a for a, r in reads.items() if (S.READING, name) in r),
        }
    actuators = {}
    for k, name in enumerate(model.input_names):
        actuators[name] = {
            "energy": ["R_d"] if families else [],
            "state": state_set(set(), su[:, k]),
            "arr": sorted(a for a, r in reads.items() if (S.INPUT, name) in r),
        }
    return sensors, actuators


def fault_classes(table, sensors: dict, actuators: dict) -> tuple[frozenset[str], ...]:
    """Isolability classes over every fault kind: parameters, sensors and actuators with
    equal state-residual signatures (the family the isolation decision matches)."""
    groups: dict[frozenset[str], set[str]] = {}
    for p in table.parameters:
        groups.setdefault(frozenset(table.signatures[p]), set()).add(p)
    for faults in (sensors, actuators):
        for name, sig in faults.items():
            key = frozenset(s[2:] for s in sig["state"])
            groups.setdefault(key, set()).add(name)
    return tuple(sorted((frozenset(g) for g in groups.values()), key=lambda c: sorted(c)))
