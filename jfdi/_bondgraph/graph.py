"""Bond graphs: the Python builder, the TOML model file format, and their validation.

A bond graph here is plain Python data (names, types, values and bonds). It is turned into a
port-Hamiltonian JAX model by :meth:`BondGraph.to_model` (causality in ``causality.py``, the
compiled model in ``compile.py``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from .. import _validate as V
from .._errors import ModelError
from .._io import read_toml
from .elements import (
    DETECTORS,
    ELEMENT_TYPES,
    JUNCTIONS,
    KEYS,
    SIGNALS,
    SOURCES,
    STORAGES,
    TOP_KEYS,
    TWO_PORTS,
    Bond,
    Element,
    Signal,
)


def _required(where: V.Where, spec: dict, key: str, check, **kw):
    if key not in spec:
        raise where.error(None, f"missing {key!r}")
    return where.check(key, spec[key], check, **kw)


def _detector_name(name: str) -> str:
    """A detector's name: a name that is none of the other columns ``jfdi simulate`` writes
    (the rule of state names)."""
    try:
        return V.state_name(name)
    except V.Invalid as e:
        raise V.Invalid(str(e).replace("state name", "detector name")) from None


def _is_state_name(name: str) -> bool:
    try:
        V.state_name(name)
    except V.Invalid:
        return False
    return True


def _state_problem(name: str) -> str:
    try:
        V.state_name(name)
    except V.Invalid as e:
        return str(e)
    return ""


_SIGNAL_KEYS = {
    "constant": {"value"},
    "step": {"value", "before", "at"},
    "sine": {"value", "amplitude", "frequency", "phase"},
    "square": {"value", "amplitude", "frequency", "phase", "duty"},
}
_SIGNAL_RANGES = {"at": {"low": 0}, "frequency": {"low": 0}, "duty": {"low": 0, "high": 1}}


def _signal(where: V.Where, spec: dict) -> Signal:
    """A source's signal from its element table."""
    kind = where.check("signal", spec.get("signal", "constant"), V.choice, SIGNALS)
    extra = sorted(set(spec) - _SIGNAL_KEYS[kind] - {"type", "signal"})
    if extra:
        raise where.error(None, f"key {extra[0]!r} does not apply to a {kind} signal")
    needed = _SIGNAL_KEYS[kind] - {"before", "phase", "duty"}
    values = {}
    for key in ("value", "before", "at", "amplitude", "frequency", "phase", "duty"):
        kw = dict(_SIGNAL_RANGES.get(key, {}))
        if kind == "square" and key in ("frequency", "duty"):
            kw["low_open"] = kw["high_open"] = True  # frequency > 0, duty in (0, 1)
        if key in needed:
            values[key] = _required(where, spec, key, V.number, **kw)
        else:
            default = 0.5 if key == "duty" else 0.0
            values[key] = where.check(key, spec.get(key, default), V.number, **kw)
    return Signal(kind=kind, **values)


class BondGraph:
    """A bond graph under construction (Python builder) or read from a model file.

    **Example:**

    ```python
    bg = BondGraph("rlc")
    bg.add("V", "Se", value=1.0).add("s", "1").add("R1", "R", value=2.0)
    bg.add("L1", "I", value=0.1, state="p").add("C1", "C", value=0.01, state="q")
    bg.bond("V", "s").bond("s", "R1").bond("s", "L1").bond("s", "C1")
    model = bg.to_model()
    ```
    """

    def __init__(self, name: str, description: str = "", *, source: str | None = None):
        self.source = source if source is not None else f"<bond graph {name!r}>"
        top = V.Where(self.source, "", ModelError)
        self.name = top.check("name", name, V.text, nonempty=True)
        self.description = top.check("description", description, V.text)
        self.elements: dict[str, Element] = {}
        self.bonds: list[Bond] = []

    # Equal graphs compare and hash equal, so a model loaded twice reuses compiled code (the
    # graph is static structure of the compiled model).
    def _key(self):
        return (self.name, self.description, tuple(self.elements.values()), tuple(self.bonds))

    def __eq__(self, other):
        return isinstance(other, BondGraph) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    def __repr__(self):
        # The content, not the address: a compiled model's static structure prints the same
        # in every process (jfdi._exported names traced programs by it).
        digest = hashlib.sha256(repr(self._key()).encode()).hexdigest()[:16]
        return f"BondGraph({self.name!r}, sha256={digest})"

    # -- builder ---------------------------------------------------------------------------

    def _err(self, what: str, problem: str) -> ModelError:
        return ModelError(f"{self.source}: {what}: {problem}")

    def add(self, name: str, type: str, value: float | None = None, **keys: Any) -> BondGraph:
        """Add an element. Keys are those of the model file (``state``, ``initial``,
        ``modulated_by``, ``signal``, ``before``, ``at``, ``amplitude``, ``frequency``,
        ``phase``; detectors: ``noise``, ``derivative``). Returns the graph, so calls
        chain."""
        spec = dict(keys, type=type)
        if value is not None:
            spec["value"] = value
        self._add_spec(name, spec)
        return self

    def bond(self, source: str, target: str) -> BondGraph:
        """Add a bond with power positive from ``source`` to ``target``."""
        self.bonds.append(Bond(len(self.bonds), source, target))
        return self

    def _add_spec(self, name: str, spec: Any) -> None:
        """One element from its model-file table (the builder's ``add`` comes here too):
        every key and value through :mod:`jfdi._validate`."""
        if not isinstance(name, str) or not name:
            raise self._err(f"element {name!r}", "the name must be a non-empty string")
        where = V.Where(self.source, f"element {name!r}:", ModelError)
        if not isinstance(spec, dict):
            raise where.error(None, f"must be a table (got {spec!r})")
        if name in self.elements:
            raise where.error(None, "defined twice")
        if "type" not in spec:
            raise where.error(None, "missing 'type'")
        etype = spec["type"]
        if not isinstance(etype, str) or etype not in ELEMENT_TYPES:
            raise where.error(None, f"unknown type {etype!r} (one of {', '.join(ELEMENT_TYPES)})")
        if etype in DETECTORS:  # a detector's name is a column of jfdi simulate
            where.check("name", name, _detector_name)
        elif etype not in JUNCTIONS:  # junction names name no parameter, port or column
            where.check("name", name, V.name)
        unknown = sorted(set(spec) - KEYS[etype])
        if unknown:
            raise where.error(
                None,
                f"unknown key {unknown[0]!r} for type {etype} "
                f"(allowed: {', '.join(sorted(KEYS[etype]))})",
            )
        value = state = modulated_by = signal = None
        initial, noise, derivative = 0.0, 1.0, False
        process_noise, unit = 1.0, None
        if etype in DETECTORS:
            noise = where.check("noise", spec.get("noise", 1.0), V.number, low=0)
            derivative = where.check("derivative", spec.get("derivative", False), V.boolean)
        elif etype in SOURCES:
            signal = _signal(where, spec)
        elif etype in (*STORAGES, "R"):
            value = _required(where, spec, "value", V.number, low=0, low_open=True, tiny=True)
            if etype in STORAGES:
                if "state" not in spec and not _is_state_name(name):
                    raise where.error(
                        "state",
                        f"the element name {name!r} cannot be the state name "
                        f"({_state_problem(name)}): give 'state'",
                    )
                state = where.check("state", spec.get("state", name), V.state_name)
                initial = where.check("initial", spec.get("initial", 0.0), V.number)
                process_noise = where.check(
                    "process_noise", spec.get("process_noise", 1.0), V.number, low=0
                )
                if "unit" in spec:
                    unit = where.check("unit", spec["unit"], V.text, nonempty=True)
        elif etype in TWO_PORTS:
            value = _required(where, spec, "value", V.number)
            if value == 0:
                raise where.error("value", "must be nonzero (it is the modulus) (got 0.0)")
            where.check("value", value, V.number, tiny=True)
            modulated_by = spec.get("modulated_by")
            if modulated_by is not None:
                where.check("modulated_by", modulated_by, V.name)
        self.elements[name] = Element(
            name,
            etype,
            value,
            state,
            initial,
            modulated_by,
            signal,
            noise,
            derivative,
            process_noise,
            unit,
        )

    # -- file format -----------------------------------------------------------------------

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "<model>") -> BondGraph:
        """Build from the parsed contents of a model file (see the README for the format)."""
        top = V.Where(source, "", ModelError)
        top.table(data, TOP_KEYS)
        name = top.check("name", data.get("name"), V.text, nonempty=True)
        description = top.check("description", data.get("description", ""), V.text)
        bg = cls(name, description, source=source)
        elements = data.get("elements")
        if not isinstance(elements, dict) or not elements:
            raise ModelError(f"{source}: 'elements' must be a non-empty table")
        for ename, spec in elements.items():
            bg._add_spec(str(ename), spec)
        bonds = data.get("bonds")
        if not isinstance(bonds, list) or not bonds:
            raise ModelError(f"{source}: 'bonds' must be a non-empty list of [from, to] pairs")
        for i, b in enumerate(bonds):
            if not (isinstance(b, list) and len(b) == 2 and all(isinstance(s, str) for s in b)):
                raise ModelError(f"{source}: bond {i} must be a pair [from, to] (got {b!r})")
            bg.bond(b[0], b[1])
        return bg

    def to_dict(self) -> dict[str, Any]:
        """The model file's contents (``from_dict`` reads it back as an equal graph): each
        element's keys where they differ from their defaults."""
        elements: dict[str, dict[str, Any]] = {}
        for name, e in self.elements.items():
            spec: dict[str, Any] = {"type": e.type}
            if e.type in SOURCES:
                sig = e.signal
                spec |= {"signal": sig.kind, "value": sig.value}
                for key in sorted(_SIGNAL_KEYS[sig.kind] - {"value"}):
                    spec[key] = getattr(sig, key)
            elif e.value is not None:
                spec["value"] = e.value
            if e.type in STORAGES:
                spec |= {"state": e.state, "initial": e.initial}
                if e.process_noise != 1.0:
                    spec["process_noise"] = e.process_noise
                if e.unit is not None:
                    spec["unit"] = e.unit
            if e.modulated_by is not None:
                spec["modulated_by"] = e.modulated_by
            if e.type in DETECTORS:
                spec |= {"noise": e.noise, "derivative": e.derivative}
            elements[name] = spec
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        out["bonds"] = [[b.source, b.target] for b in self.bonds]
        out["elements"] = elements
        return out

    @classmethod
    def from_file(cls, path: str | Path) -> BondGraph:
        """Read a TOML model file."""
        return cls.from_dict(read_toml(path, "model", ModelError), source=str(path))

    # -- validation ------------------------------------------------------------------------

    def bonds_of(self, name: str) -> list[Bond]:
        return [b for b in self.bonds if name in (b.source, b.target)]

    # -- detectors -------------------------------------------------------------------------

    @property
    def detectors(self) -> dict[str, Element]:
        """The detector elements (De, Df), by name (sorted): the measured channels."""
        return {
            n: self.elements[n] for n in sorted(self.elements) if self.elements[n].type in DETECTORS
        }

    def detector_site(self, name: str) -> tuple[str, str]:
        """``(junction, "flow" | "effort")``: what detector ``name`` measures (the graph is
        validated)."""
        e = self.elements[name]
        (b,) = self.bonds_of(name)
        junction = b.target if b.source == name else b.source
        return junction, "flow" if e.type == "Df" else "effort"

    def power_graph(self) -> BondGraph:
        """The graph without its detectors and their bonds (bonds renumbered in their order):
        what carries power, whose causality and dynamics the model is. A detector takes no
        power, so a graph without detectors is its own power graph (an equal copy)."""
        pg = BondGraph(self.name, self.description, source=self.source)
        pg.elements = {n: e for n, e in self.elements.items() if e.type not in DETECTORS}
        kept = [b for b in self.bonds if b.source in pg.elements and b.target in pg.elements]
        pg.bonds = [Bond(i, b.source, b.target) for i, b in enumerate(kept)]
        return pg

    def validate(self) -> None:
        """Check structure: bonds name elements, bond counts and directions (junctions count
        power bonds only), detectors on junctions of their kind, unique state names,
        modulating states exist, one connected graph. Raises ModelError."""
        if not self.elements:
            raise ModelError(f"{self.source}: the bond graph has no elements")
        for b in self.bonds:
            for end in (b.source, b.target):
                if end not in self.elements:
                    raise self._err(
                        f"bond {b.index} [{b.source!r}, {b.target!r}]", f"names no element {end!r}"
                    )
            if b.source == b.target:
                raise self._err(f"bond {b.index}", f"connects {b.source!r} to itself")
        states: dict[str, str] = {}
        for e in self.elements.values():
            if e.state is not None:
                if e.state in states:
                    raise self._err(
                        f"element {e.name!r}",
                        f"state name {e.state!r} already used by {states[e.state]!r}",
                    )
                states[e.state] = e.name
        # Detectors first: one bonded to an element would otherwise read as that element's
        # extra bond.
        for e in self.detectors.values():
            self._check_detector(e, self.bonds_of(e.name))
        for e in self.elements.values():
            what = f"element {e.name!r}"
            bonds = self.bonds_of(e.name)
            if e.type in DETECTORS:
                continue
            if e.type in JUNCTIONS:  # detectors' bonds carry no power: they do not count
                bonds = [b for b in bonds if self._power_bond(b)]
            ins = [b for b in bonds if b.target == e.name]
            outs = [b for b in bonds if b.source == e.name]
            if e.type in SOURCES and (len(bonds) != 1 or len(outs) != 1):
                raise self._err(
                    what,
                    f"a source needs exactly one bond pointing out "
                    f"(has {len(ins)} in, {len(outs)} out)",
                )
            if e.type in (*STORAGES, "R") and (len(bonds) != 1 or len(ins) != 1):
                raise self._err(
                    what,
                    f"an {e.type} element needs exactly one bond pointing in "
                    f"(has {len(ins)} in, {len(outs)} out)",
                )
            if e.type in TWO_PORTS and (len(ins) != 1 or len(outs) != 1):
                raise self._err(
                    what,
                    f"a {e.type} needs one bond in and one bond out "
                    f"(has {len(ins)} in, {len(outs)} out)",
                )
            if e.type in JUNCTIONS and len(bonds) < 2:
                sensed = len(self.bonds_of(e.name)) > len(bonds)
                raise self._err(
                    what,
                    f"a {e.type}-junction needs at least two bonds (has {len(bonds)}"
                    f"{' not counting detectors' if sensed else ''})",
                )
            if e.modulated_by is not None and e.modulated_by not in states:
                raise self._err(what, f"'modulated_by' names no state {e.modulated_by!r}")
        # One connected graph: an isolated part would be a second, unrelated system. A
        # modulation (signal from a state to a TF/GY) connects too, as in the DC motor.
        names = list(self.elements)
        links = {n: set() for n in names}
        for b in self.bonds:
            links[b.source].add(b.target)
            links[b.target].add(b.source)
        for e in self.elements.values():
            if e.modulated_by is not None:
                links[e.name].add(states[e.modulated_by])
                links[states[e.modulated_by]].add(e.name)
        seen = {names[0]}
        stack = [names[0]]
        while stack:
            for m in links[stack.pop()]:
                if m not in seen:
                    seen.add(m)
                    stack.append(m)
        missing = [n for n in names if n not in seen]
        if missing:
            raise self._err(
                f"element {missing[0]!r}",
                f"not connected to element {names[0]!r} (the graph is disconnected)",
            )
        if not any(e.type in STORAGES for e in self.elements.values()):
            raise ModelError(f"{self.source}: the bond graph has no storage (I or C) element")

    def _power_bond(self, b: Bond) -> bool:
        return all(self.elements[n].type not in DETECTORS for n in (b.source, b.target))

    def _check_detector(self, e: Element, bonds: list[Bond]) -> None:
        """A De on a 0-junction, a Df on a 1-junction, by exactly one bond (either way)."""
        where = V.Where(self.source, f"element {e.name!r}:", ModelError)
        kind, junction = ("flow", "1") if e.type == "Df" else ("effort", "0")
        if len(bonds) != 1:
            raise where.error(
                "bonds",
                f"a {e.type} ({kind} detector) needs exactly one bond, to a {junction}-junction "
                f"(has {len(bonds)})",
            )
        (b,) = bonds
        other = b.target if b.source == e.name else b.source
        otype = self.elements[other].type
        if otype != junction:
            what = f"a {otype}-junction" if otype in JUNCTIONS else f"an element of type {otype}"
            hint = {
                "Df": " (a De measures a 0-junction's effort)",
                "De": " (a Df measures a 1-junction's flow)",
            }
            raise where.error(
                "type",
                f"a {e.type} measures the common {kind} of a {junction}-junction; it is bonded "
                f"to {other!r}, {what}" + (hint[e.type] if otype in JUNCTIONS else ""),
            )

    def to_model(self):
        """Validate, assign causality and compile to a :class:`BondGraphModel`."""
        from .compile import BondGraphModel

        return BondGraphModel.from_bond_graph(self)


def energy_signature(bg: BondGraph) -> frozenset[str]:
    """The parameters whose change breaks the power balance R_d (Eq. 11): every storage and
    resistor; TF and GY moduli conserve power."""
    return frozenset(
        n for n, e in bg.elements.items() if e.value is not None and e.type not in ("TF", "GY")
    )
