"""A run's phases in seconds (``timings`` in ``manifest.json`` and ``detection.json``) and its
persistent compilation cache's hits and misses, from JAX's monitoring events.

``compile`` is the time JAX spent making programs ready: tracing, lowering to StableHLO, and
the XLA compile or the load from the persistent cache (JAX's ``/jax/core/compile/*`` events,
overlaps merged). Every other phase is its wall-clock time less the compile time inside it,
so the phases do not overlap; ``total`` also holds what no phase names (reading inputs,
generating scenarios, writing files). ``startup`` (imports, the command line, up to the
run's start) is known when the ``jfdi`` command started the run, else ``None``.

A *miss* is a program compiled with the cache on (and stored in it), a *hit* one loaded from
it; both count this process's programs only (not a Dask worker's).
"""

from __future__ import annotations

import contextlib
import time

COMPILE_EVENTS = {  # JAX's event: its part of compile
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "xla",  # XLA's compile, or the cache's load
}
PARTS = ("trace", "lower", "xla")
_REQUESTS = "/jax/compilation_cache/compile_requests_use_cache"
_HITS = "/jax/compilation_cache/cache_hits"

_spans: list[tuple[float, float, str]] = []  # (start, end, part) of compile events, time.time()
_counts = {"requests": 0, "hits": 0}
_listening = False
_process_start: list[float] = []  # set by the jfdi command (process_started)


def process_started(at: float | None) -> None:
    """Note the command's start (``time.time()`` when ``jfdi``'s ``main`` began; ``None`` at
    its end): the ``startup`` of the run it starts counts from there (the interpreter's own
    start before it, a few tens of ms, is not counted)."""
    _process_start[:] = [] if at is None else [at]


def listen() -> None:
    """Register the listeners on JAX's monitoring events (once per process)."""
    global _listening
    if _listening:
        return
    import jax.monitoring

    jax.monitoring.register_event_time_span_listener(_span)
    jax.monitoring.register_event_listener(_event)
    _listening = True


def _span(event: str, start: float, end: float, **_) -> None:
    if event in COMPILE_EVENTS:
        _spans.append((start, end, COMPILE_EVENTS[event]))


def _event(event: str, **_) -> None:
    if event == _REQUESTS:
        _counts["requests"] += 1
    elif event == _HITS:
        _counts["hits"] += 1


def compile_seconds(a: float, b: float, part: str | None = None) -> float:
    """The compile time between ``a`` and ``b`` (overlapping events counted once), or that
    of one ``part`` (``trace``, ``lower``, ``xla``)."""
    total, reach = 0.0, a
    for s, e, p in sorted(_spans):
        if part is not None and p != part:
            continue
        s, e = max(s, reach), min(e, b)
        if e > s:
            total += e - s
            reach = e
    return total


class Clock:
    """One run's phases: ``with clock.phase(name):`` around each; :meth:`timings` and
    :meth:`cache_counts` at the end."""

    def __init__(self):
        listen()
        self.t0 = time.time()
        self.origin = _process_start.pop() if _process_start else None  # one run's start-up
        self.walls: dict[str, float] = {}
        self.counts = dict(_counts)

    @contextlib.contextmanager
    def phase(self, name: str):
        a = time.time()
        try:
            yield
        finally:
            b = time.time()
            self.walls[name] = self.walls.get(name, 0.0) + (b - a) - compile_seconds(a, b)

    def timings(self, names=()) -> dict:
        """``{"startup", *names, "compile", "total", "compile_parts"}`` in seconds (a phase
        that did not run: 0; ``compile_parts``: ``compile``'s trace, lower and xla)."""
        end = time.time()
        origin = self.origin
        out = {"startup": None if origin is None else max(self.t0 - origin, 0.0)}
        out |= {n: self.walls.get(n, 0.0) for n in names}
        out["compile"] = compile_seconds(self.t0, end)
        out["total"] = end - (self.t0 if origin is None else min(origin, self.t0))
        out["compile_parts"] = {p: compile_seconds(self.t0, end, p) for p in PARTS}
        return out

    def cache_counts(self) -> dict:
        """``{"hits", "misses"}`` since the clock started."""
        hits = _counts["hits"] - self.counts["hits"]
        return {"hits": hits, "misses": _counts["requests"] - self.counts["requests"] - hits}


def cache_report(clock: Clock) -> dict:
    """``compilation_cache`` of a run: enabled, dir, reason (when off), hits and misses
    (``None`` when off)."""
    from ._cache import status

    s = status()
    counts = clock.cache_counts() if s["enabled"] else {"hits": None, "misses": None}
    out = {"enabled": s["enabled"], "dir": s["dir"], **counts}
    if not s["enabled"]:
        out["reason"] = s["reason"]
    return out
