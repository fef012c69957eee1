"""Which residual families run on a model, and why not where one does not."""

from __future__ import annotations

from .._validate import FAMILIES
from .loop import undetermined_states


def family_availability(model) -> dict[str, str | None]:
    """{family: ``None`` where it runs on ``model``, else the reason it does not}, in
    :data:`FAMILIES` order: the energy and state families need the measured states (every
    model without detectors, or a sensed model whose detectors determine every state), the
    ARR family a sensed model with at least one realisable ARR."""
    missing = undetermined_states(model)
    states = None
    if missing:
        states = f"its detectors do not determine the state(s) {', '.join(missing)}"
    out = {"energy": states, "state": states}
    detectors = tuple(model.detector_names)
    graph = getattr(model, "graph", None)
    if not detectors or graph is None:
        out["arr"] = "the model has no detectors (ARRs relate sensor readings)"
    else:
        from .._bondgraph.arrs import derive_arrs

        arrs = derive_arrs(graph)
        why = "; ".join(f"{d}: {r}" for d, r in arrs.unavailable.items())
        out["arr"] = None if arrs.names else f"no ARR is realisable ({why or 'none found'})"
    return {f: out[f] for f in FAMILIES}


def available_families(model) -> tuple[str, ...]:
    """The families that run on ``model`` (:data:`FAMILIES` order)."""
    return tuple(f for f, why in family_availability(model).items() if why is None)


def family_sizes(model) -> dict[str, int]:
    """The number of residuals (components) of each family on ``model`` (0: does not run)."""
    avail = family_availability(model)
    n_arr = 0
    if avail["arr"] is None:
        from .._bondgraph.arrs import derive_arrs

        n_arr = len(derive_arrs(model.graph).names)
    return {
        "energy": 1 if avail["energy"] is None else 0,
        "state": model.n_states if avail["state"] is None else 0,
        "arr": n_arr,
    }
