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

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._model.ph import states_measured
from . import symbols as S
from .graph import energy_signature


def jacobian_sparsity(model, n_samples: int = 5, seed: int = 0):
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


@dataclasses.dataclass(frozen=True)
class FamilySignature:
    """Which of one family's residuals each fault reaches: its ``components`` (residual
    names, in the order of its lanes and of its joint-pattern features), and for each
    parameter (given an isolation table) and each name of every channel target (``channels``:
    {target: {name: components}}, :data:`~jfdi._registry.CHANNEL_TARGETS`) the components it
    enters."""

    components: tuple[str, ...]
    parameters: dict[str, frozenset[str]]
    channels: dict[str, dict[str, frozenset[str]]]


def family_signature(family: str, model, table=None, channels: bool = True) -> FamilySignature:
    """``family``'s :class:`FamilySignature` (its registry ``signature`` builder): the
    parameters' where ``table`` (the model's :class:`IsolationTable`) is given, the
    sensors' and sources' with ``channels``."""
    from .._registry import signature_builder

    return signature_builder(family)(model, table, channels)


def sensor_states(model) -> list[list[int]]:
    """For each sensor (``sensor_names`` order), the states it gives: a model without
    detectors, the state itself (a port-output channel none); a sensed model, the states
    rebuilt from that reading."""
    from .._model.ph import sensor_names

    n = model.n_states
    if model.detector_names:
        dets = model.state_detectors or ()
        return [[j for j, d in enumerate(dets) if d == c] for c in range(len(sensor_names(model)))]
    return [[c] if c < n else [] for c in range(len(sensor_names(model)))]


def make_signature(components, parameters, model, channels, **hits):
    """A :class:`FamilySignature` from ``hits``, one function per channel target (``sensor``,
    ``actuator``): ``hits[target](i, name)``, the components a fault on the target's ``i``-th
    name reaches, called only with ``channels``."""
    from .._registry import CHANNEL_TARGETS, target_names

    faults = {}
    for target in CHANNEL_TARGETS:
        names = target_names(target, model) if channels else ()
        faults[target] = {n: frozenset(hits[target](i, n)) for i, n in enumerate(names)}
    return FamilySignature(
        tuple(components), {p: frozenset(h) for p, h in parameters.items()}, faults
    )


def energy_family_signature(model, table, channels: bool) -> FamilySignature:
    """R_d: a parameter of an element that stores or dissipates (``energy_signature``; every
    parameter of a model without a bond graph); a sensor fault on a channel R_d reads (a
    measured state or port output); an actuator fault through the supplied power yᵀu."""
    graph = getattr(model, "graph", None)
    params = () if table is None else table.parameters
    seen = energy_signature(graph) if graph is not None else set(params)
    runs = states_measured(model)
    states_of = sensor_states(model) if channels else []
    n = model.n_states
    sensed = bool(model.detector_names)

    def sensor(c, _):
        return {"R_d"} if runs and (states_of[c] or (not sensed and c >= n)) else set()

    return make_signature(
        ["R_d"],
        {p: {"R_d"} if p in seen else set() for p in params},
        model,
        channels,
        sensor=sensor,
        actuator=lambda k, _: {"R_d"} if runs else set(),
    )


def state_family_signature(model, table, channels: bool) -> FamilySignature:
    """The state residuals r_i: a parameter's, the table's (autodiff); a sensor fault on a
    channel that gives x_j enters r_j and every r_i whose vector field reads x_j; an
    actuator fault on source s every r_i whose vector field reads u_s."""
    states = tuple(model.state_names)
    params = {} if table is None else table.signatures
    runs = states_measured(model)
    if channels:
        sx, su = jacobian_sparsity(model)
        states_of = sensor_states(model)

    def hits(direct, through) -> set[str]:
        hit = set(direct) | {i for i in range(len(states)) if through[i]}
        return {f"r_{states[i]}" for i in hit} if runs else set()

    def sensor(c, _):
        js = states_of[c]
        return hits(js, sx[:, js].any(axis=1) if js else np.zeros(len(states), bool))

    return make_signature(
        [f"r_{s}" for s in states],
        {p: {f"r_{s}" for s in hit} for p, hit in params.items()},
        model,
        channels,
        sensor=sensor,
        actuator=lambda k, _: hits((), su[:, k]),
    )


def arr_family_signature(model, table, channels: bool) -> FamilySignature:
    """The ARRs of a sensed model: a parameter's, the relations that contain it; a sensor's
    or source's, every ARR whose expressions read that detector (its reading, derivative or
    smoothed derivative) or that source (u_s or its rate)."""
    from .arrs import derive_arrs

    graph = getattr(model, "graph", None)
    params = () if table is None else table.parameters
    if not model.detector_names or graph is None:
        none = {p: () for p in params}
        from .._registry import CHANNEL_TARGETS

        nothing = {t: lambda i, n: () for t in CHANNEL_TARGETS}
        return make_signature((), none, model, channels, **nothing)
    arrset = derive_arrs(graph)
    sig = arrset.signatures()
    reads = _arr_reads(graph) if channels else {}
    return make_signature(
        arrset.names,
        {p: {a for a in arrset.names if p in sig[a]} for p in params},
        model,
        channels,
        sensor=lambda c, n: {a for a, r in reads.items() if (S.READING, n) in r},
        actuator=lambda k, n: {a for a, r in reads.items() if (S.INPUT, n) in r},
    )


def fault_signatures(model) -> dict[str, dict]:
    """{target: {name: {family: sorted residual names}}} for every name of every channel
    target (:data:`~jfdi._registry.CHANNEL_TARGETS`: each sensor,
    ``jfdi._model.ph.sensor_names``, and each source), over every registered
    family (:data:`~jfdi._registry.FAMILIES`; ``energy``: ``["R_d"]`` or ``[]``, ``state``:
    ``r_<state>``, ``arr``: ARR names). Families that do not run (a sensed model whose
    detectors do not determine every state) are empty."""
    from .._registry import FAMILIES

    sigs = {f: family_signature(f, model) for f in FAMILIES}
    first = sigs[FAMILIES[0]]
    return {
        t: {n: {f: sorted(s.channels[t][n]) for f, s in sigs.items()} for n in names}
        for t, names in first.channels.items()
    }


def fault_classes(table, channel_faults: dict) -> tuple[frozenset[str], ...]:
    """Isolability classes over every fault kind: parameters, sensors and actuators with
    equal signatures in the isolating family (the state residuals: the family the isolation
    decision matches, :data:`~jfdi._registry.ISOLATING`)."""
    from .._registry import ISOLATING

    groups: dict[frozenset[str], set[str]] = {}
    for p in table.parameters:
        groups.setdefault(frozenset(table.signatures[p]), set()).add(p)
    for faults in channel_faults.values():
        for name, sig in faults.items():
            key = frozenset(s[2:] for s in sig[ISOLATING])
            groups.setdefault(key, set()).add(name)
    return tuple(sorted((frozenset(g) for g in groups.values()), key=lambda c: sorted(c)))
