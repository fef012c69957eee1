"""Which residual families run on a model, and why not where one does not (each family's
``needs`` in :mod:`jfdi._registry`)."""

from __future__ import annotations

from .._registry import FAMILIES, REGISTRY, wanted
from .loop import undetermined_states


def _needs(model) -> dict[str, str | None]:
    """{need: ``None`` where the model meets it, else why not} for each family need: the
    measured states (every model without detectors, or a sensed model whose detectors
    determine every state); a sensed model's ARRs (at least one realisable)."""
    missing = undetermined_states(model)
    states = None
    if missing:
        states = f"its detectors do not determine the state(s) {', '.join(missing)}"
    detectors = tuple(model.detector_names)
    graph = getattr(model, "graph", None)
    if not detectors or graph is None:
        arrs = "the model has no detectors (ARRs relate sensor readings)"
    else:
        from .._bondgraph.arrs import derive_arrs

        got = derive_arrs(graph)
        why = "; ".join(f"{d}: {r}" for d, r in got.unavailable.items())
        arrs = None if got.names else f"no ARR is realisable ({why or 'none found'})"
    return {"states": states, "arrs": arrs}


def family_availability(model) -> dict[str, str | None]:
    """{family: ``None`` where it runs on ``model``, else the reason it does not}, in
    :data:`FAMILIES` order."""
    needs = _needs(model)
    return {f: needs[REGISTRY[f].needs] for f in FAMILIES}


def available_families(model, asked=()) -> tuple[str, ...]:
    """The families that run on ``model`` (:data:`FAMILIES` order): those that always run
    where the model meets their needs, and those of ``asked`` (a rule's ``detect``) that
    run only where a rule names them (``Family.always``)."""
    avail = family_availability(model)
    return tuple(f for f, why in avail.items() if why is None and wanted(f, asked))


def component_count(model, family: str) -> int:
    """The number of residuals (components) of ``family`` on ``model``, where it runs."""
    return len(component_names(model, family))


def component_names(model, family: str) -> tuple[str, ...]:
    """The names of ``family``'s residuals (components) on ``model``, where it runs: its
    symbol alone, the states, or the ARRs."""
    kind = REGISTRY[family].components
    if kind == "one":
        return (REGISTRY[family].symbol,)
    if kind == "states":
        return tuple(model.state_names)
    from .._bondgraph.arrs import derive_arrs

    return derive_arrs(model).names


def family_sizes(model) -> dict[str, int]:
    """The number of residuals (components) of each family on ``model`` (0: does not run)."""
    avail = family_availability(model)
    return {f: 0 if avail[f] is not None else component_count(model, f) for f in FAMILIES}
