"""A study end to end: the study stage (calibration, chunks, store) and then the report stage
(summary, figures), under one lock on the results folder."""

from __future__ import annotations

import json
from pathlib import Path

from ._errors import JfdiInputError
from ._io import atomic_write_text, os_problem
from ._report.figures import plot_scenario
from ._report.report import report
from ._report.worker import FigureWorker
from ._scenario.faults import FaultSpec
from ._simulate.single import run_single
from ._study.kernel import chunk_size
from ._study.run import (
    Lock,
    NewFiles,
    check_folder,
    close_client,
    prepare,
    simulate_study,
    spec_identity,
)
from ._study.spec import Study
from ._timings import Clock, cache_report

PHASES = ("calibration", "kernel", "report")  # manifest.json's timings, with startup, compile


def run_study(
    study,
    out,
    *,
    scenarios: int | None = None,
    progress: bool | None = None,
    scheduler: str | None = None,
    log=print,
):
    """Run a study into folder ``out`` (resuming what a previous run there finished).

    **Arguments:**

    - ``study``: :class:`Study`, study file or built-in name.
    - ``out``: results folder.
    - ``scenarios``: override the study's scenario count.
    - ``progress``: progress bar (default: on a terminal).
    - ``scheduler``: Dask scheduler address or ``local[:N]`` (chunks become Dask tasks).

    **Returns:** the summary dict (also in ``out/summary.json``).
    """
    clock = Clock()
    study, model = prepare(study, scenarios)
    out = Path(out)
    spec = spec_identity(study, model)
    check_folder(out, spec)
    size = chunk_size(study, model)
    client = None
    if scheduler is not None:
        from ._study.executors import connect

        client = connect(scheduler)  # before DIR exists: an unreachable scheduler leaves none
    created = not out.exists()
    # Started first: the helper's imports overlap the compile and the simulation.
    worker = FigureWorker.start()
    try:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise JfdiInputError(f"{out}: cannot create the folder ({os_problem(e)})") from None
        with Lock(out / ".lock"):
            new = NewFiles()
            try:
                resolved, manifest = simulate_study(
                    study, model, out, spec, size, progress, client, log, new, clock
                )
            except BaseException:
                new.undo()  # failed before its first chunk: leave nothing that blocks a retry
                raise
            with clock.phase("report"):
                summary = report(
                    out, study=resolved, model=model, log=log, lock=False, worker=worker
                )
                _examples(study, model, out / "figures")
                if worker is not None:
                    worker.finish()
            manifest["compilation_cache"] = cache_report(clock)
            manifest["timings"] = clock.timings(PHASES)
            atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2))
            return summary
    except BaseException:
        if created:
            try:
                out.rmdir()  # only when this run made it and nothing is left in it
            except OSError:
                pass
        raise
    finally:
        if worker is not None:
            worker.close()
        if client is not None:
            close_client(client)


def _examples(study: Study, model, folder: Path) -> None:
    """The study's example scenarios (noise-free, like the paper's Fig. 6), one PNG each."""
    for i, spec in enumerate(study.examples):
        run = run_single(
            model,
            [FaultSpec.parse(spec)],
            t_end=study.t_end,
            dt=study.dt,
            max_step=study.max_step,
            window=study.window,
            target_false_alarm=study.target_false_alarm,
            isolation_quantile=study.isolation_quantile,
            isolation_margin=study.isolation_margin,
        )
        plot_scenario(run, folder / f"example-{i + 1}.png", title=f"a) R_d, fault {spec}")
