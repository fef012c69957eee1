"""Sensor placement end to end: the candidates, the analytic search (``search.py``), and with a
study the Monte Carlo ranking (``rank.py``), written to ``DIR/placement.json`` and
``DIR/figures/placement.png``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from .._bondgraph.graph import BondGraph
from .._bondgraph.library import load_bond_graph
from .._errors import JfdiInputError
from .._io import atomic_write_text, os_problem
from .._study.spec import Study, load_study
from .candidates import (
    Candidate,
    check_candidates,
    default_candidates,
    parse_candidates,
    read_candidates,
)
from .search import MAX_SETS, Search, count_sets, search

TOP = 8  # ranked minimal sets by default (and the all-candidates set)


@dataclasses.dataclass(frozen=True)
class Placement:
    """A placement: the ``candidates``, the analytic ``search`` and, with a study, the
    ``ranking`` (best first). :meth:`to_json` is ``placement.json``."""

    model: str
    installed: tuple[str, ...]
    candidates: tuple[Candidate, ...]
    search: Search
    study: str | None = None
    target_false_alarm: float | None = None
    ranking: tuple[dict, ...] | None = None

    def to_json(self) -> dict:
        s = self.search
        out = {
            "model": self.model,
            "installed": list(self.installed),
            "candidates": [c.to_json() for c in self.candidates],
            "max_sensors": s.max_sensors,
            "max_isolation": [sorted(c) for c in s.best.classes],
            "max_detectable": sorted(s.best.detectable),
            "max_cancellations": dict(sorted(s.best.cancellations.items())),
            "minimal_sets": [m.to_json() for m in s.isolation],
            "minimal_detection_sets": [m.to_json() for m in s.detection],
            "search": {
                "method": s.method,
                "complete_to": s.complete_to,
                "examined": s.examined,
                "sets": count_sets(len(self.candidates), s.max_sensors),
                "budget": MAX_SETS,
            },
        }
        if self.ranking is not None:
            out |= {
                "study": self.study,
                "target_false_alarm": self.target_false_alarm,
                "ranking": list(self.ranking),
            }
        return out


def _candidates(graph: BondGraph, candidates, source: str) -> list[Candidate]:
    if candidates is None:
        out = default_candidates(graph)
    elif isinstance(candidates, str | Path) and str(candidates).endswith(".toml"):
        out = read_candidates(candidates)
    elif isinstance(candidates, str):
        out = parse_candidates(candidates)
    else:
        out = list(candidates)
        for c in out:
            if not isinstance(c, Candidate):
                raise JfdiInputError(f"{source}: candidates: {c!r} is no jfdi Candidate")
    check_candidates(graph, out, source)
    return out


def _study(study, graph: BondGraph, model: str) -> Study:
    study = load_study(study)
    try:
        theirs = load_bond_graph(study.model)
    except JfdiInputError as e:
        raise JfdiInputError(f"{study.source}: model: {e}") from None
    from .rank import same_plant

    if not same_plant(theirs, graph):
        raise JfdiInputError(
            f"{study.source}: model: {study.model!r} is not the model placed ({model}); "
            "a placement study runs on the same plant"
        )
    return study


def place(
    model,
    candidates=None,
    *,
    max_sensors: int | None = None,
    study=None,
    top: int = TOP,
    out=None,
    progress: bool | None = None,
    log=print,
) -> Placement:
    """Where to put the sensors.

    **Arguments:**

    - ``model``: a built-in model name, a model file or a :class:`BondGraph`; its own
      detectors stay installed (cost 0).
    - ``candidates``: ``"NAME=De@JUNCTION[:cost=C][:noise=F][:derivative],…"``, a
      ``.toml`` file of ``[candidates.NAME]`` tables, a list of candidates, or ``None`` (a
      De on every 0-junction, a Df on every 1-junction).
    - ``max_sensors``: the largest set considered (default: every candidate).
    - ``study``: a study (file, built-in name or :class:`Study`) on the same plant: each of
      the ``top`` minimal sets and the all-candidates set is run as that study and ranked.
    - ``out``: the folder for ``placement.json``, ``figures/placement.png`` and ``sets/N/``
      (needed with a study; without one, ``None`` writes nothing).

    **Returns:** a :class:`Placement`. Bad input is a one-line :class:`JfdiInputError`, raised
    before anything is written.
    """
    graph = model if isinstance(model, BondGraph) else load_bond_graph(model)
    graph.validate()
    source = graph.source
    if max_sensors is not None and (isinstance(max_sensors, bool) or max_sensors < 1):
        raise JfdiInputError(f"max_sensors: must be a whole number >= 1 (got {max_sensors!r})")
    if isinstance(top, bool) or not isinstance(top, int) or top < 1:
        raise JfdiInputError(f"top: must be a whole number >= 1 (got {top!r})")
    chosen = _candidates(graph, candidates, source)
    placed_study = None if study is None else _study(study, graph, graph.name)
    if placed_study is not None and out is None:
        raise JfdiInputError("place: a study needs out, the folder of the sets' studies")
    found = search(graph, chosen, max_sensors, source)
    result = Placement(graph.name, tuple(graph.detectors), tuple(chosen), found)
    if out is None:
        return result
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JfdiInputError(f"{out}: cannot create the folder ({os_problem(e)})") from None
    _write(out, result)  # the analytic answer first: a ranking that stops keeps it
    if placed_study is None:
        return result
    from .._report.placement import placement_figure
    from .rank import rank_sets

    sets = ranked_sets(chosen, found, top)
    det = {m.sensors for m in found.detection}
    iso = {m.sensors for m in found.isolation}
    reaches = [
        [w for w, hit in (("detection", key in det), ("isolation", key in iso)) if hit]
        for key in (tuple(c.name for c in s) for s in sets)
    ]
    ranking = rank_sets(graph, placed_study, sets, reaches, out, progress=progress, log=log)
    result = dataclasses.replace(
        result,
        study=placed_study.name,
        target_false_alarm=placed_study.target_false_alarm,
        ranking=tuple(ranking),
    )
    _write(out, result)
    (out / "figures").mkdir(exist_ok=True)
    placement_figure(out / "figures" / "placement.png", result.to_json())
    return result


def ranked_sets(chosen: list[Candidate], found: Search, top: int) -> list[list[Candidate]]:
    """The sets a study ranks: the ``top`` first of the minimal sets for detection and for
    isolation together (by size, then cost), and every candidate installed, for reference."""
    by_name = {c.name: c for c in chosen}
    minimal = {m.sensors: m for m in (*found.detection, *found.isolation)}
    order = sorted(minimal.values(), key=lambda m: (len(m.sensors), m.cost, m.sensors))
    sets = [[by_name[n] for n in m.sensors] for m in order[:top]]
    if list(chosen) not in sets:
        sets.append(list(chosen))
    return sets


def _write(out: Path, result: Placement) -> None:
    atomic_write_text(out / "placement.json", json.dumps(result.to_json(), indent=2) + "\n")
