"""Candidate sensors: a De on a 0-junction (its common effort) or a Df on a 1-junction (its
common flow), each with a cost and a noise factor, from ``--candidates`` text, a TOML table, or
by default one per junction. A model's own detectors stay installed (cost 0)."""

from __future__ import annotations

import dataclasses

from .. import _validate as V
from .._bondgraph.graph import BondGraph
from .._errors import JfdiInputError
from .._io import read_toml

KINDS = {"De": "0", "Df": "1"}  # sensor type -> the junction type it reads
KEYS = ("type", "junction", "cost", "noise", "derivative")  # a candidate's table


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A sensor that could be installed: ``name`` (its column), ``type`` (De, Df), the
    ``junction`` it reads, its ``cost``, ``noise`` (σ factor, as a detector's) and
    ``derivative`` (it reads the rate of the variable)."""

    name: str
    type: str
    junction: str
    cost: float = 1.0
    noise: float = 1.0
    derivative: bool = False

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def _candidate(where: V.Where, name, spec: dict) -> Candidate:
    where.table(spec, KEYS)
    for key in ("type", "junction"):
        if key not in spec:
            raise where.error(None, f"missing {key!r}")
    return Candidate(
        name=where.check("name", name, V.state_name),
        type=where.check("type", spec["type"], V.choice, tuple(KINDS)),
        junction=where.check("junction", spec["junction"], V.text, nonempty=True),
        cost=where.check("cost", spec.get("cost", 1.0), V.number, low=0),
        noise=where.check("noise", spec.get("noise", 1.0), V.number, low=0),
        derivative=where.check("derivative", spec.get("derivative", False), V.boolean),
    )


def parse_candidates(text: str) -> list[Candidate]:
    """``NAME=De@JUNCTION[:cost=C][:noise=F][:derivative]``, comma-separated."""
    out = []
    for item in (s.strip() for s in text.split(",")):
        where = V.Where("--candidates", f"{item!r}:")
        name, eq, rest = item.partition("=")
        kind, at, tail = rest.partition("@")
        if not (eq and at and name.strip() and kind.strip()):
            raise where.error(None, "expected NAME=De@JUNCTION or NAME=Df@JUNCTION[:cost=C]")
        junction, *options = tail.split(":")
        spec: dict = {"type": kind.strip(), "junction": junction.strip()}
        for opt in options:
            key, has, value = (s.strip() for s in opt.partition("="))
            if key == "derivative" and not has:
                spec[key] = True
                continue
            if key not in ("cost", "noise", "derivative") or not has:
                raise where.error(None, f"unknown option {opt!r} (cost=C, noise=F, derivative)")
            if key == "derivative":
                if value not in ("true", "false"):
                    raise where.error("derivative", f"must be true or false (got {value!r})")
                spec[key] = value == "true"
                continue
            try:
                spec[key] = float(value)
            except ValueError:
                raise where.error(key, f"must be a number (got {value!r})") from None
        out.append(_candidate(where, name.strip(), spec))
    return out


def read_candidates(path) -> list[Candidate]:
    """A TOML file with one ``[candidates.NAME]`` table per candidate (keys ``type``,
    ``junction``, ``cost``, ``noise``, ``derivative``)."""
    data = read_toml(path, "candidates")
    V.Where(str(path)).table(data, ("candidates",))
    table = data.get("candidates")
    if not isinstance(table, dict) or not table:
        raise JfdiInputError(f"{path}: 'candidates' must be a table of [candidates.NAME] tables")
    out = []
    for name, spec in table.items():
        where = V.Where(str(path), f"[candidates.{name}]")
        if not isinstance(spec, dict):
            raise where.error(None, "must be a table (keys: " + ", ".join(KEYS) + ")")
        out.append(_candidate(where, name, spec))
    return out


def default_candidates(graph: BondGraph) -> list[Candidate]:
    """One per junction not already read by a detector of its kind: ``e_J`` (De) on a
    0-junction J, ``f_J`` (Df) on a 1-junction."""
    read = {(graph.detector_site(d)[0], e.derivative) for d, e in graph.detectors.items()}
    out = []
    for name, e in graph.elements.items():
        if e.type not in KINDS.values() or (name, False) in read:
            continue
        kind = "De" if e.type == "0" else "Df"
        sensor, k = f"{kind[1]}_{name}", 2
        while sensor in graph.elements:
            sensor, k = f"{kind[1]}_{name}_{k}", k + 1
        out.append(Candidate(sensor, kind, name))
    return out


def check_candidates(graph: BondGraph, candidates: list[Candidate], source: str) -> None:
    """Each candidate on a junction of its kind, not a duplicate of another candidate or of an
    installed sensor, its name free; else a one-line :class:`JfdiInputError`."""
    if not candidates:
        raise JfdiInputError(f"{source}: no candidate sensors (the model has no junction left)")
    installed = {
        (graph.detector_site(d)[0], e.type, e.derivative): d for d, e in graph.detectors.items()
    }
    seen: dict = {}
    for c in candidates:
        where = V.Where(source, f"candidate {c.name!r}:")
        if c.name in graph.elements:
            raise where.error("name", f"is an element of model {graph.name!r}")
        if c.name in seen:
            raise where.error("name", "given twice")
        j = graph.elements.get(c.junction)
        if j is None:
            junctions = sorted(n for n, e in graph.elements.items() if e.type in ("0", "1"))
            raise where.error(
                "junction",
                f"{c.junction!r} is no junction of model {graph.name!r} "
                f"(junctions: {', '.join(junctions)})",
            )
        if j.type != KINDS[c.type]:
            what = "effort of a 0-junction" if c.type == "De" else "flow of a 1-junction"
            raise where.error(
                "type",
                f"a {c.type} reads the common {what}; {c.junction!r} is "
                + (f"a {j.type}-junction" if j.type in KINDS.values() else f"a {j.type}"),
            )
        key = (c.junction, c.type, c.derivative)
        if key in installed:
            raise where.error(
                "junction", f"duplicates the installed sensor {installed[key]!r} of the model"
            )
        if key in seen.values():
            other = next(n for n, k in seen.items() if k == key)
            raise where.error("junction", f"reads what candidate {other!r} reads")
        seen[c.name] = key


def with_sensors(graph: BondGraph, sensors: list[Candidate]) -> BondGraph:
    """``graph`` with ``sensors`` installed (one element and one bond each), validated."""
    data = graph.to_dict()
    for c in sensors:
        data["elements"][c.name] = {"type": c.type, "noise": c.noise, "derivative": c.derivative}
        data["bonds"].append([c.junction, c.name])
    out = BondGraph.from_dict(data, source=graph.source)
    out.validate()
    return out
