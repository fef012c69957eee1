"""Fault isolation (signature) tables: which states each parameter's fault touches."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from .._host import device_array
from .._memo import Memo
from .._model.ph import AbstractPortHamiltonian
from .elements import JUNCTIONS, STORAGES, TWO_PORTS
from .graph import BondGraph, energy_signature


@dataclasses.dataclass(frozen=True)
class IsolationTable:
    """Signature table of a model.

    ``signatures`` maps each parameter to the set of states whose derivative depends on it
    (structurally). ``numeric`` is the same from the sparsity of ∂f/∂θ (autodiff at random
    states); ``literal`` is the paper's topological rule (Sec. III-D step 4), for comparison.
    ``classes`` groups parameters with identical signatures: they cannot be told apart.

    With detectors: ``sensors`` (their names), ``arrs`` (ARR name → its parameters),
    ``arr_text`` (each relation in words), ``arr_unavailable`` (detector → why it has no
    junction ARR) and ``arr_classes`` (parameters with equal ARR signatures; those in no ARR
    form one group). ``energy``: the parameters R_d responds to (not TF/GY moduli).
    """

    model: str
    states: tuple[str, ...]
    parameters: tuple[str, ...]
    signatures: dict[str, frozenset[str]]
    numeric: dict[str, frozenset[str]]
    literal: dict[str, frozenset[str]] | None
    classes: tuple[frozenset[str], ...]
    sensors: tuple[str, ...] = ()
    arrs: dict[str, frozenset[str]] = dataclasses.field(default_factory=dict)
    arr_text: dict[str, str] = dataclasses.field(default_factory=dict)
    arr_unavailable: dict[str, str] = dataclasses.field(default_factory=dict)
    arr_classes: tuple[frozenset[str], ...] = ()
    energy: frozenset[str] = frozenset()
    # Sensed models: the channel targets' faults' signatures, {target: {name: {family:
    # residuals}}} (``fault_signatures``; JSON keys ``TARGET_faults``), and the classes over
    # every fault kind (state signatures).
    channel_faults: dict = dataclasses.field(default_factory=dict)
    fault_classes: tuple[frozenset[str], ...] = ()
    # Where the structure and jax.jacfwd disagree: {parameter: why} (the analytic answer is
    # the signature given); ARRs: {parameter: the relations whose algebra removes it}.
    cancellations: dict[str, str] = dataclasses.field(default_factory=dict)
    arr_cancellations: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def sensor_faults(self) -> dict:
        """The sensor faults' signatures, {sensor: {family: residuals}}."""
        return self.channel_faults.get("sensor", {})

    @property
    def actuator_faults(self) -> dict:
        """The actuator faults' signatures, {source: {family: residuals}}."""
        return self.channel_faults.get("actuator", {})

    def class_of(self, pattern) -> frozenset[str] | None:
        """The isolability class whose signature equals the set of states ``pattern``, or
        ``None`` ("unknown")."""
        pattern = frozenset(pattern)
        if not pattern:
            return None
        for c in self.classes:
            if self.signatures[next(iter(c))] == pattern:
                return c
        return None

    def class_of_parameter(self, name: str) -> frozenset[str]:
        return next(c for c in self.classes if name in c)

    def signature_matrix(self) -> np.ndarray:
        """(class, state) booleans in the model's state order, rows in ``classes`` order."""
        return np.array(
            [[s in self.signatures[next(iter(c))] for s in self.states] for c in self.classes],
            dtype=bool,
        )

    def literal_differences(self) -> dict[str, tuple[frozenset[str], frozenset[str]]]:
        """Parameters where the paper's literal rule gives another set: name → (rule, actual)."""
        if self.literal is None:
            return {}
        return {
            p: (self.literal[p], self.signatures[p])
            for p in self.parameters
            if self.literal[p] != self.signatures[p]
        }

    def to_json(self) -> dict:
        out = {
            "model": self.model,
            "states": sorted(self.states),
            "parameters": sorted(self.parameters),
            "signatures": {p: sorted(self.signatures[p]) for p in sorted(self.parameters)},
            "classes": sorted(sorted(c) for c in self.classes),
        }
        if self.cancellations:  # only where there is one: other models keep their keys
            out["cancellations"] = dict(sorted(self.cancellations.items()))
        if self.sensors:
            out["sensors"] = sorted(self.sensors)
            out["arrs"] = {a: sorted(ps) for a, ps in self.arrs.items()}
            out["arr_unavailable"] = dict(sorted(self.arr_unavailable.items()))
            out["arr_classes"] = sorted(sorted(c) for c in self.arr_classes)
            for target, faults in self.channel_faults.items():
                out[f"{target}_faults"] = {k: faults[k] for k in sorted(faults)}
            out["fault_classes"] = sorted(sorted(c) for c in self.fault_classes)
            if self.arr_cancellations:
                out["arr_cancellations"] = dict(sorted(self.arr_cancellations.items()))
        return out

    def _format_channel_faults(self) -> list[str]:
        from .._registry import FAMILIES, REGISTRY

        heads = "; ".join(REGISTRY[f].symbol for f in FAMILIES)
        lines = ["", f"Sensor and actuator faults (residuals they enter: {heads}):"]
        for kind, faults in self.channel_faults.items():
            for name, sig in faults.items():
                fam = "; ".join(", ".join(sig[f]) or "-" for f in FAMILIES)
                lines.append(f"  {kind} {name}: {fam}")
        lines += ["", "Isolability classes over every fault kind (state residuals):"]
        lines += ["  {" + ", ".join(c) + "}" for c in sorted(sorted(c) for c in self.fault_classes)]
        return lines

    def _format_arrs(self) -> list[str]:
        lines = [
            "",
            f"Detectors: {', '.join(self.sensors)}",
            "",
            "Analytical redundancy relations:",
        ]
        w = max(len(a) for a in self.arrs) + 3 if self.arrs else 0
        for a, ps in self.arrs.items():
            lines.append(f"  {a:<{w}}{{{', '.join(sorted(ps))}}}")
            lines.append(f"  {'':<{w}}{self.arr_text[a]}")
        for d, why in sorted(self.arr_unavailable.items()):
            lines.append(f"  {d}: no ARR: {why}")
        for p, why in sorted(self.arr_cancellations.items()):
            lines.append(f"  {p} cancels: {why}")
        lines += ["", "ARR isolability classes:"]
        lines += ["  {" + ", ".join(c) + "}" for c in sorted(sorted(c) for c in self.arr_classes)]
        lines += ["", "R_d responds to: {" + ", ".join(sorted(self.energy)) + "}"]
        return lines + self._format_channel_faults()

    def format(self) -> str:
        w = max(len("Fault on"), *(len(p) for p in self.parameters)) + 3
        lines = [f"Isolation table: {self.model}", "", f"{'Fault on':<{w}}affects states"]
        for p in self.parameters:
            states = [s for s in self.states if s in self.signatures[p]]
            lines.append(f"{p:<{w}}{', '.join(states) if states else '(none)'}")
        lines += ["", "Isolability classes (parameters in one class cannot be told apart):"]
        for c in sorted(sorted(c) for c in self.classes):
            lines.append("  {" + ", ".join(c) + "}")
        diff = self.literal_differences()
        if self.literal is not None:
            lines.append("")
            if not diff:
                lines.append(
                    "The paper's literal topological rule (Sec. III-D) agrees on every parameter."
                )
            else:
                lines.append("The paper's literal topological rule (Sec. III-D) differs for:")
                for p, (rule, actual) in diff.items():
                    lines.append(
                        f"  {p}: rule gives {{{', '.join(sorted(rule))}}}, "
                        f"structure gives {{{', '.join(sorted(actual))}}}"
                    )
        if self.cancellations:
            lines += ["", "Structure and autodiff disagree (the autodiff signature is given):"]
            lines += [f"  {p}: {why}" for p, why in sorted(self.cancellations.items())]
        if self.sensors:
            lines += self._format_arrs()
        return "\n".join(lines)


def numeric_signatures(
    model: AbstractPortHamiltonian, n_samples: int = 5, seed: int = 0
) -> dict[str, frozenset[str]]:
    """Sparsity of ∂f/∂θ by ``jax.jacfwd`` at random states and inputs, at random parameter
    values around the model's (so that no sample sits on an accidental zero) and at random
    parameter values of order one.

    A dependence is structural: it does not depend on the values. The order-one samples see
    it where the model's own values are extreme (a product of 1e150 and 1e-150 values in ∂f/∂θ
    underflows to 0 or overflows at some sample); the samples around the model's values
    still see every dependence they saw before (an entry is "touched" where it is nonzero,
    infinite included; a NaN, e.g. 0·∞ after an overflow, says nothing and is skipped)."""
    rng = np.random.default_rng(seed)
    n, m = model.n_states, model.n_inputs
    names = model.parameter_names
    dtype = model.x0.dtype
    jac_fn = jax.jit(jax.jacfwd(lambda p, x, u: model.vector_field(x, u, p)))
    touched = {p: np.zeros(n, bool) for p in names}
    for around_model in (True, False):
        for _ in range(n_samples):
            x = device_array(rng.standard_normal(n), dtype)
            u = device_array(rng.standard_normal(m), dtype)
            scale = np.exp(rng.uniform(-0.5, 0.5, len(names)))
            # On the host: each draw is data for the one compiled Jacobian, not a program.
            p0 = {
                k: device_array(
                    (np.asarray(model.params[k]) if around_model else 1.0) * scale[j],
                    model.params[k].dtype,
                )
                for j, k in enumerate(names)
            }
            jac = jac_fn(p0, x, u)
            for p in names:
                d = np.asarray(jac[p])
                touched[p] |= (d != 0) & ~np.isnan(d)
    return {
        p: frozenset(s for s, t in zip(model.state_names, touched[p], strict=True) if t)
        for p in names
    }


def literal_signatures(bg: BondGraph) -> dict[str, frozenset[str]]:
    """The paper's rule, literally: an R touches the states stored on the junction it is
    attached to; an I/C touches its own junction's states and those of the junctions directly
    connected to it, through TF/GY or not. (A TF/GY modulus, which the rule does not cover,
    gets the states of the junctions on both of its sides.)"""

    def neighbours(n):
        return [b.target if b.source == n else b.source for b in bg.bonds_of(n)]

    def stored_on(node):
        out = set()
        for m in [node, *neighbours(node)] if bg.elements[node].type in JUNCTIONS else [node]:
            e = bg.elements[m]
            if e.type in STORAGES:
                out.add(e.state)
        return out

    def connected_junctions(node):
        # Junctions reachable from ``node`` by one bond, looking through TF/GY elements.
        found, stack, seen = set(), [node], {node}
        while stack:
            n = stack.pop()
            for m in neighbours(n):
                if m in seen:
                    continue
                seen.add(m)
                t = bg.elements[m].type
                if t in JUNCTIONS:
                    found.add(m)
                elif t in TWO_PORTS:
                    stack.append(m)
        return found

    out = {}
    for name, e in bg.elements.items():
        if e.value is None:
            continue
        (home, *_) = neighbours(name)
        if e.type == "R":
            out[name] = frozenset(stored_on(home))
        elif e.type in STORAGES:
            states = {e.state} | stored_on(home)
            if bg.elements[home].type in JUNCTIONS:
                for j in connected_junctions(home):
                    states |= stored_on(j)
            out[name] = frozenset(states)
        else:
            states = set()
            for side in neighbours(name):
                states |= stored_on(side)
            out[name] = frozenset(states)
    return out


def isolation_table(
    model: AbstractPortHamiltonian, *, n_samples: int = 5, seed: int = 0
) -> IsolationTable:
    """Build the isolation table of ``model``.

    **Arguments:** ``model``, a port-Hamiltonian model; ``n_samples``/``seed`` for the autodiff
    cross-check.

    **Returns:** an :class:`IsolationTable`. For bond graph models the signatures come from
    the derived structure, checked against the autodiff sparsity: where the structure lists
    a dependence that ∂f/∂θ is identically zero for (terms that cancel), the autodiff
    signature is given and the parameter is listed in ``cancellations``; a dependence the
    structure misses is a derivation error (``RuntimeError``). Hand-written models: the
    autodiff sparsity.
    """
    key = _table_key(model, n_samples, seed)
    table = None if key is None else _TABLES.get(key)
    if table is None:
        table = _isolation_table(model, n_samples, seed)
        if key is not None:
            _TABLES.put(key, table)
    return table


# A run asks for its model's table several times (the study's isolator, the report, the
# example run); each is an autodiff check at random points and, for a sensed model, the
# ARRs' own. Kept per bond-graph model and parameter values.
_TABLES = Memo(32)


def _table_key(model, n_samples: int, seed: int):
    """What a bond-graph model's table depends on: its class, graph and parameter values
    (``None``: a model written in Python, or parameters being traced: not kept)."""
    graph = getattr(model, "graph", None)
    if not isinstance(graph, BondGraph):
        return None
    try:
        values = tuple(
            (k, str(np.asarray(v).dtype), np.asarray(v).tobytes())
            for k, v in sorted(model.params.items())
        )
    except (TypeError, jax.errors.TracerArrayConversionError):
        return None
    return type(model), graph, values, str(model.x0.dtype), n_samples, seed


def _isolation_table(model, n_samples: int, seed: int) -> IsolationTable:
    numeric = numeric_signatures(model, n_samples, seed)
    structural = model.structural_signatures()
    cancellations = {}
    if structural is not None and structural != numeric:
        missed = sorted(p for p in numeric if numeric[p] - structural[p])
        if missed:
            raise RuntimeError(
                f"model {model.name!r}: structural and autodiff signatures disagree for {missed}"
            )
        for p in sorted(p for p in numeric if numeric[p] != structural[p]):
            gone = ", ".join(f"d{s}/dt" for s in sorted(structural[p] - numeric[p]))
            cancellations[p] = (
                f"enters {gone} structurally, but its terms there cancel "
                f"(∂/∂{p} identically zero by jax.jacfwd at random states)"
            )
        structural = numeric
    signatures = structural if structural is not None else numeric
    graph = getattr(model, "graph", None)
    literal = literal_signatures(graph) if isinstance(graph, BondGraph) else None
    groups: dict[frozenset[str], set[str]] = {}
    for p in model.parameter_names:
        groups.setdefault(signatures[p], set()).add(p)
    classes = tuple(sorted((frozenset(g) for g in groups.values()), key=lambda c: sorted(c)))
    table = IsolationTable(
        model.name,
        tuple(model.state_names),
        model.parameter_names,
        signatures,
        numeric,
        literal,
        classes,
        cancellations=cancellations,
    )
    if isinstance(graph, BondGraph) and graph.detectors:
        table = _with_arrs(table, graph, n_samples, seed, model)
    return table


def _with_arrs(table: IsolationTable, graph: BondGraph, n_samples: int, seed: int, model):
    """``table`` with the ARRs of ``graph``'s detectors, their signatures checked by autodiff
    (they must agree; a mismatch raises ``RuntimeError``)."""
    from .arrs import derive_arrs, numeric_arr_signatures
    from .fault_signatures import fault_classes, fault_signatures

    arrset = derive_arrs(graph)
    structural = arrset.signatures()
    numeric = numeric_arr_signatures(graph, n_samples, seed)
    if numeric != structural:
        bad = sorted(a for a in structural if numeric.get(a) != structural[a])
        raise RuntimeError(
            f"model {table.model!r}: symbolic and autodiff ARR signatures disagree for {bad}"
        )
    channel_faults = fault_signatures(model)
    return dataclasses.replace(
        table,
        channel_faults=channel_faults,
        fault_classes=fault_classes(table, channel_faults),
        sensors=tuple(graph.detectors),
        arrs=structural,
        arr_text={a.name: a.text for a in arrset.arrs},
        arr_unavailable=dict(arrset.unavailable),
        arr_classes=arrset.classes,
        energy=energy_signature(graph),
        arr_cancellations=arr_cancellations(arrset),
    )


def arr_cancellations(arrset) -> dict[str, str]:
    """{parameter: why}: a parameter in the equations of some ARR's MSO set that the
    realised relation does not depend on (a product such as k·φ_e eliminated between two
    relations or a common factor), with the ARRs it drops from."""
    out: dict[str, list[str]] = {}
    for a in arrset.arrs:
        for p in sorted(a.structural - a.parameters):
            out.setdefault(p, []).append(a.name)
    return {
        p: f"in the equations of {', '.join(names)}, but eliminated by their algebra "
        f"(a product with an eliminated variable, or a common factor)"
        for p, names in out.items()
    }
