"""Running a study's chunks as tasks on a Dask cluster (``jfdi run --scheduler``).

The client keeps the store: it generates the scenarios, sends each task its chunk's slice of
the scenario table, and writes each returned chunk atomically into the same files as a local
run, so resume works the same and workers need no shared file system. Workers keep one
compiled kernel per study in memory (one compile per worker, not per chunk). Dask reschedules
the tasks of a worker that dies; each chunk is written once, by the client, when its first
result arrives.
"""

from __future__ import annotations

import contextlib
import os
import time

from .._errors import JfdiInputError
from .._xla import cpu_flags

CONNECT_TIMEOUT_S = 10
WORKER_XLA_FLAGS = cpu_flags(devices=1, flags="")
_CACHE: dict = {}  # on workers: (study, size, threshold) -> (model, runner, table)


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
        return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError, ValueError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JfdiInputError(
            f"--scheduler {scheduler}: cannot reach the Dask scheduler ({msg})"
        ) from None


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


def _chunk_task(study, graph, table, lo, hi, size, threshold, iso):
    """On a worker: run scenarios [lo, hi) (``table`` holds just that slice) → parquet bytes."""
    import io

    import numpy as np

    from .._bondgraph.signatures import isolation_table
    from .kernel import make_runner
    from .store import chunk_frame

    key = (repr(study.to_dict()), size, threshold)
    if key not in _CACHE:
        from .spec import apply_sources

        model = apply_sources(study, graph.to_model())
        _CACHE.clear()  # one study at a time per worker
        _CACHE[key] = (model, make_runner(study, model, threshold, size), isolation_table(model))
    model, runner, iso_table = _CACHE[key]
    n = hi - lo
    summary = runner.run(table, 0, n, index_offset=lo)
    df = chunk_frame(study, model, iso_table, table, 0, n, summary, threshold, np.asarray(iso))
    df["scenario"] = np.arange(lo, hi, dtype=np.int64)
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return buf.getvalue()


def run_chunks_dask(
    client,
    study,
    model_graph,
    table,
    todo,
    size,
    threshold,
    iso,
    store,
    *,
    log=print,
    progress=None,
):
    """Submit the chunks ``todo`` [(c, lo, hi)], storing each result with ``store(c, data)``
    as it arrives."""
    from dask.distributed import as_completed

    from .generate import ScenarioTable
    from .progress import progress_bar

    def part(lo, hi):
        return ScenarioTable(
            *(
                getattr(table, f)[..., lo:hi]
                for f in ("param", "kind", "magnitude", "onset", "t1", "noise", "plant_scale")
            )
        )

    import hashlib

    # Task keys unique to this study's content and size: two studies sharing a scheduler
    # never share a task.
    tag = hashlib.sha256(repr((study.to_dict(), size, threshold, len(table))).encode())
    tag = f"{study.name}-{tag.hexdigest()[:16]}"
    futures = {}
    for c, lo, hi in todo:
        f = client.submit(
            _chunk_task,
            study,
            model_graph,
            part(lo, hi),
            lo,
            hi,
            size,
            threshold,
            list(iso),
            key=f"jfdi-{tag}-{c}",
            pure=False,
            retries=2,
        )
        futures[f] = (c, lo, hi)
    total = sum(hi - lo for _, lo, hi in todo)
    bar = progress_bar(total, progress)
    done, t0 = 0, time.perf_counter()
    for fut in as_completed(list(futures)):
        c, lo, hi = futures[fut]
        store(c, fut.result())
        done += hi - lo
        if bar is not None:
            bar.update(hi - lo)
        else:
            el = time.perf_counter() - t0
            log(
                f"chunk {c + 1}: {done}/{total} scenarios, {done / max(el, 1e-9):.0f} "
                f"scenarios/s ({len(client.scheduler_info()['workers'])} workers)"
            )
    if bar is not None:
        bar.close()
