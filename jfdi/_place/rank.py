"""Ranking candidate sets by Monte Carlo: each set's model (its sensors written into the
model file ``DIR/models/N.toml``) run as an ordinary study in ``DIR/sets/N/``, calibrated
for the study's false-alarm target, and ranked by detection rate, then median delay, then
exact-class rate."""

from __future__ import annotations

import math
from pathlib import Path

from .._bondgraph.graph import BondGraph
from .._errors import JfdiInputError
from .._io import atomic_write_text, to_toml
from .._run import run_study
from .._simulate.families import family_availability
from .._study.spec import Study
from .candidates import Candidate, with_sensors

SETS = "sets"  # DIR/sets/N/: the study of ranked set N
MODELS = "models"  # DIR/models/N.toml: set N's model, its sensors installed (a results
# folder holds only what jfdi run writes)


def same_plant(a: BondGraph, b: BondGraph) -> bool:
    """Whether two graphs are one plant: equal elements and bonds once their detectors are
    taken away (names and descriptions aside)."""
    pa, pb = a.power_graph(), b.power_graph()
    return (pa.elements, pa.bonds) == (pb.elements, pb.bonds)


def _families(study: Study, model) -> tuple[tuple[str, ...], dict[str, str]]:
    """The study's detect families that run with these sensors, and why the others do not."""
    why = family_availability(model)
    keep = tuple(f for f in study.detect if why[f] is None)
    return keep, {f: why[f] for f in study.detect if why[f] is not None}


def _entry(index: int, sensors: list[Candidate], summary: dict, families, dropped) -> dict:
    delay = summary.get("delay") or {}
    by_fault = {
        p: {k: v.get(k) for k in ("n", "detection_rate", "median_delay")}
        for p, v in (summary.get("by_fault") or {}).items()
    }
    return {
        "set": index,
        "study": f"{SETS}/{index}",
        "sensors": [c.name for c in sensors],
        "cost": math.fsum(c.cost for c in sensors),
        "families": list(families),
        "families_dropped": dropped,
        "healthy": summary.get("healthy"),
        "faulty": summary.get("faulty"),
        "detection_rate": summary.get("detection_rate"),
        "detection_ci95": summary.get("detection_ci95"),
        "false_alarm_rate": summary.get("false_alarm_rate"),
        "false_alarm_ci95": summary.get("false_alarm_ci95"),
        "delay": {"median": delay.get("median"), "p90": delay.get("p90"), "n": delay.get("n")},
        "isolation_accuracy": summary.get("isolation_accuracy"),
        "exact_class_rate": summary.get("exact_class_rate"),
        "by_fault": by_fault,
    }


def rank_key(e: dict):
    """Detection rate (higher first), median delay (shorter), exact-class rate (higher),
    cost (lower); a missing value ranks last."""
    delay = e["delay"]["median"]
    return (
        -(e["detection_rate"] or 0.0),
        math.inf if delay is None else delay,
        -(e["exact_class_rate"] or 0.0),
        e["cost"],
    )


def pareto(entries: list[dict]) -> list[bool]:
    """Which entries no other one beats on cost, detection rate and median delay at once."""

    def point(e):
        d = e["delay"]["median"]
        return e["cost"], -(e["detection_rate"] or 0.0), math.inf if d is None else d

    pts = [point(e) for e in entries]
    return [
        not any(all(q <= p for q, p in zip(o, s, strict=True)) and o != s for o in pts) for s in pts
    ]


def rank_sets(
    graph: BondGraph,
    study: Study,
    sets: list[list[Candidate]],
    reaches: list[list[str]],
    out: Path,
    *,
    progress: bool | None = None,
    log=print,
) -> list[dict]:
    """Run ``study`` with each of ``sets`` installed (``reaches``: which best answer each
    set reaches, "detection" and/or "isolation") (``out/sets/N``, N from 1; a finished
    set's study is resumed, not rerun) and return the ranking entries, best first."""
    entries = []
    for i, sensors in enumerate(sets, start=1):
        folder = out / SETS / str(i)
        model_graph = with_sensors(graph, sensors)
        names = ", ".join(c.name for c in sensors) or "(none)"
        log(f"set {i}/{len(sets)}: {names}")
        families, dropped = _families(study, model_graph.to_model())
        if not families:
            why = "; ".join(f"{f}: {r}" for f, r in dropped.items())
            raise JfdiInputError(
                f"{study.source}: [detector] detect: no family of the rule runs with the "
                f"sensors {names} ({why}); add 'arr' to detect"
            )
        (out / MODELS).mkdir(parents=True, exist_ok=True)
        path = out / MODELS / f"{i}.toml"
        text = to_toml(model_graph.to_dict())
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            atomic_write_text(path, text)
        set_study = study.replace(model=str(path.resolve()), detect=families)
        summary = run_study(set_study, folder, progress=progress, log=lambda *_: None)
        entries.append(_entry(i, sensors, summary, families, dropped) | {"reaches": reaches[i - 1]})
    entries.sort(key=rank_key)
    for r, (e, front) in enumerate(zip(entries, pareto(entries), strict=True), start=1):
        e["rank"], e["pareto"] = r, front
    return entries
