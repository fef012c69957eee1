"""Executors: where a study's chunks run. Both have ``run(todo, store)``: run the chunks
``todo`` [(c, lo, hi)] and hand each chunk's parquet bytes to ``store(c, data)`` as it
finishes.

- :class:`LocalExecutor`: this process's devices, through the chunk kernel (which splits a
  chunk over the devices and into passes), with one chunk in flight while the previous one
  is stored.
- :class:`DaskExecutor`: chunks as tasks on a Dask cluster (``jfdi run --scheduler``). The
  client keeps the store: it sends each task its chunk's slice of the scenario table and
  writes each returned chunk into the same files as a local run, so resume works the same
  and workers need no shared file system. Workers keep one compiled kernel per study in
  memory (one compile per worker, not per chunk). Dask reschedules the tasks of a worker
  that dies; each chunk is stored once, when its first result arrives.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os

import numpy as np

from .._bondgraph.library import load_bond_graph
from .._bondgraph.signatures import isolation_table
from .._cache import status
from .._detect.isolation import Isolator
from .._errors import JfdiInputError
from .._registry import ISOLATING
from .._xla import cpu_flags
from .generate import ScenarioTable
from .identify import identify_chunk, study_identify
from .kernel import Runner, make_runner
from .progress import ChunkProgress
from .spec import Study, apply_sources
from .store import chunk_parquet, detect_rule

CONNECT_TIMEOUT_S = 10
WORKER_XLA_FLAGS = cpu_flags(devices=1, flags="")
_CACHE: dict = {}  # on workers: (study, size, threshold) -> (model, runner, isolator)


@dataclasses.dataclass
class StudyChunks:
    """What running a study's chunks needs.

    - ``study``, ``model``: the study and its model (sources applied).
    - ``table``: the study's scenarios; ``size``: scenarios per chunk; ``n_chunks``: chunks in
      the whole study (for progress lines).
    - ``threshold``, ``iso``: the resolved detection and isolation thresholds.
    """

    study: Study
    model: object
    table: ScenarioTable
    size: int
    n_chunks: int
    threshold: float
    iso: np.ndarray


def make_executor(work: StudyChunks, client=None, *, log=print, progress=None):
    """The local executor, or the Dask one when a ``client`` is given."""
    if client is None:
        return LocalExecutor(work, log=log, progress=progress)
    return DaskExecutor(client, work, log=log, progress=progress)


def study_isolator(model, study=None) -> Isolator:
    """The isolation decision: over every fault kind where the study draws sensor or actuator
    faults, else over the parameters; with a detect rule other than the paper's, over the
    joint patterns of the state residuals and the rule's ARR and energy families; over
    hypotheses of up to the study's largest count of simultaneous faults (the union rule)."""
    joint = detect_rule(study, model).joint if study is not None else ()
    if joint and joint != (ISOLATING,):
        isolator = Isolator.joint(isolation_table(model), model, joint, study.channel_targets)
    elif study is not None and study.channel_targets:
        isolator = Isolator.with_channels(isolation_table(model), model)
    else:
        isolator = Isolator.of(isolation_table(model), model.parameter_names)
    return isolator.up_to(study.max_count) if study is not None else isolator


def chunk_estimates(study, runner, rule, table, lo, hi, summary, index_offset=0):
    """The identification's columns of a chunk that ran (``None`` where ``[identify]`` is
    off): the lanes the detect rule alarmed on, fitted from the rule's alarm."""
    settings = study_identify(study)
    if not settings.enabled:
        return None
    _, alarm = rule.score_alarm(summary)
    return identify_chunk(runner, table, lo, hi, summary, settings, index_offset, alarm)


class LocalExecutor:
    """Chunks on this process's devices."""

    scheduler = None

    def __init__(self, work: StudyChunks, *, log=print, progress=None):
        self.work, self.log, self.progress = work, log, progress
        self.runner = make_runner(work.study, work.model, work.threshold, work.size)
        self.isolator = study_isolator(work.model, work.study)
        self.rule = detect_rule(work.study, work.model)

    def run(self, todo, store) -> None:
        w = self.work
        prog = ChunkProgress(
            sum(hi - lo for _, lo, hi in todo), w.n_chunks, self.progress, self.log
        )

        def finish(c, lo, hi, launched):
            summary = Runner.fetch(launched, hi - lo)
            extra = chunk_estimates(w.study, self.runner, self.rule, w.table, lo, hi, summary)
            data = chunk_parquet(
                w.model, self.isolator, w.table, lo, hi, summary, w.iso, rule=self.rule, extra=extra
            )
            store(c, data)
            prog.chunk_done(c, hi - lo)

        # One chunk in flight while the previous one is stored: the devices do not wait for
        # the host's table and parquet work.
        pending = None
        for c, lo, hi in todo:
            launched = self.runner.launch(w.table, lo, hi)
            if pending is not None:
                finish(*pending)
            pending = (c, lo, hi, launched)
        if pending is not None:
            finish(*pending)
        prog.close()


def connect(scheduler: str):
    """A ``dask.distributed.Client`` for ``ADDRESS`` or ``local[:N]`` (a LocalCluster of N
    single-threaded worker processes; default: one per core). Raises JfdiInputError, within
    about ``CONNECT_TIMEOUT_S``, when the scheduler cannot be reached."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise JfdiInputError("--scheduler needs Dask: pip install 'jfdi[distributed]'") from None
    if scheduler == "local" or scheduler.startswith("local:"):
        n = scheduler.partition(":")[2]
        try:
            n = int(n) if n else (os.cpu_count() or 1)
        except ValueError:
            raise JfdiInputError(f"--scheduler {scheduler}: N must be an integer") from None
        if n < 1:
            raise JfdiInputError(f"--scheduler {scheduler}: N must be at least 1")
        # One XLA device per worker process, each process pinned to its own core: the
        # processes are the parallelism (XLA splits its loops over every core it may use, so
        # unpinned workers would fight over the same cores).
        with _env(XLA_FLAGS=WORKER_XLA_FLAGS):
            cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
            )
        client = Client(cluster)
        client.register_plugin(_pin_to_core_plugin())
        return client
    try:
        _probe(scheduler)
        return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError, ValueError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JfdiInputError(
            f"--scheduler {scheduler}: cannot reach the Dask scheduler ({msg})"
        ) from None


def _probe(scheduler: str) -> None:
    """Raise ``OSError`` at once where a ``tcp://`` scheduler's port refuses connections
    (Dask's client retries a refused port until its timeout); other addresses pass."""
    import socket

    from distributed.comm.addressing import parse_address, parse_host_port

    scheme, loc = parse_address(scheduler)
    if scheme == "tcp":
        socket.create_connection(parse_host_port(loc), timeout=CONNECT_TIMEOUT_S).close()


def _pin_to_core_plugin():
    """A Dask worker plugin pinning a local worker process to core ``name mod cores`` before
    JAX starts in it (XLA sizes its thread pool from the CPUs a process may run on)."""
    from dask.distributed import WorkerPlugin

    class PinToCore(WorkerPlugin):
        name = "jfdi-pin-to-core"

        def setup(self, worker):
            if not hasattr(os, "sched_getaffinity"):
                return
            cores = sorted(os.sched_getaffinity(0))
            try:
                index = int(worker.name)
            except (TypeError, ValueError):
                return
            os.sched_setaffinity(0, {cores[index % len(cores)]})

    return PinToCore()


@contextlib.contextmanager
def _env(**values):
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _chunk_task(study, graph, table, lo, hi, size, threshold, iso, cache=False):
    """On a worker: run scenarios [lo, hi) (``table`` holds just that slice) → parquet bytes.
    ``cache``: the submitting run uses the persistent compilation cache, so the worker does
    too (:func:`_worker_cache`)."""
    key = (repr(study.to_dict()), size, threshold)
    if key not in _CACHE:
        if cache:
            _worker_cache()
        model = apply_sources(study, graph.to_model())
        _CACHE.clear()  # one study at a time per worker
        runner = make_runner(study, model, threshold, size)
        _CACHE[key] = (model, runner, study_isolator(model, study), detect_rule(study, model))
    model, runner, isolator, rule = _CACHE[key]
    n = hi - lo
    summary = runner.run(table, 0, n, index_offset=lo)
    extra = chunk_estimates(study, runner, rule, table, 0, n, summary, index_offset=lo)
    return chunk_parquet(
        model, isolator, table, 0, n, summary, np.asarray(iso), first=lo, rule=rule, extra=extra
    )


def _worker_cache() -> None:
    """Turn on the persistent compilation cache in a worker whose JAX has none (a worker
    started by ``dask worker``; a local cluster's workers inherit the run's settings): the
    worker's own ``JFDI_CACHE_DIR`` or user cache folder, or none where that is off or
    unwritable. JAX opens its cache at the first compile that finds a folder set."""
    import jax

    if not jax.config.jax_compilation_cache_dir:
        from .._cache import configure

        configure()


class DaskExecutor:
    """Chunks as tasks on the Dask cluster of ``client``."""

    def __init__(self, client, work: StudyChunks, *, log=print, progress=None):
        self.client, self.work, self.log, self.progress = client, work, log, progress
        self.graph = load_bond_graph(work.study.model)
        self.scheduler = str(client.scheduler.address)

    def _part(self, lo, hi) -> ScenarioTable:
        t = self.work.table
        return ScenarioTable(*(getattr(t, f.name)[..., lo:hi] for f in dataclasses.fields(t)))

    def run(self, todo, store) -> None:
        from dask.distributed import as_completed

        w, client = self.work, self.client
        # Task keys unique to this study's content and size: two studies sharing a scheduler
        # never share a task.
        tag = hashlib.sha256(repr((w.study.to_dict(), w.size, w.threshold, len(w.table))).encode())
        tag = f"{w.study.name}-{tag.hexdigest()[:16]}"
        futures = {}
        cache = status()["enabled"]
        for c, lo, hi in todo:
            f = client.submit(
                _chunk_task,
                w.study,
                self.graph,
                self._part(lo, hi),
                lo,
                hi,
                w.size,
                w.threshold,
                list(np.asarray(w.iso).tolist()),
                cache,
                key=f"jfdi-{tag}-{c}",
                pure=False,
                retries=2,
            )
            futures[f] = (c, lo, hi)
        prog = ChunkProgress(
            sum(hi - lo for _, lo, hi in todo),
            w.n_chunks,
            self.progress,
            self.log,
            suffix=lambda: f"{len(client.scheduler_info()['workers'])} workers",
        )
        for fut in as_completed(list(futures)):
            c, lo, hi = futures[fut]
            store(c, fut.result())
            prog.chunk_done(c, hi - lo)
        prog.close()
