"""The study engine: calibrate, run scenario chunks through one compiled batch kernel, store
each chunk atomically, resume, and hand the results to the report."""

from __future__ import annotations

import datetime
import json
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np

from .._bondgraph.library import load_model
from .._errors import JfdiInputError
from .._io import (
    Lock,
    atomic_write_bytes,
    atomic_write_text,
    read_json,
    remove_stale_temporaries,
    writable_folder,
)
from .._simulate.loop import states_measured
from .._timings import Clock
from .calibrate import METHOD_KEYS, Calibration, calibrate as calibrate_study
from .executors import StudyChunks, make_executor
from .generate import generate_scenarios
from .spec import Study, apply_sources, load_study, validate_against_model
from .store import ChunkError, chunk_files, chunk_name, model_digest, verify_chunk

__all__ = ["Lock", "check_folder", "prepare", "simulate_study", "spec_identity"]


def calibrate(study: Study, model, size: int) -> tuple[float, list[float]]:
    """The study's detection and isolation thresholds (:func:`calibrate_study` has the
    families' too)."""
    cal = calibrate_study(study, model, size)
    return cal.threshold, cal.isolation


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for p in ("jfdi", "jax", "jaxlib", "diffrax", "equinox", "numpy", "pandas", "pyarrow"):
        try:
            out[p] = version(p)
        except PackageNotFoundError:
            pass
    return out


def spec_identity(study: Study, model) -> dict:
    """What a results folder must match to be resumed: the study and the model's content
    (an edited model file must not mix its chunks with the old model's)."""
    d = study.to_dict()
    d["model_sha256"] = model_digest(model)
    return json.loads(json.dumps(d))


def prepare(study, scenarios: int | None = None):
    """The study (``scenarios`` overriding its count) and its model, validated against each
    other, with the study's source overrides applied."""
    study = load_study(study)
    if scenarios is not None:
        study = study.replace(scenarios=scenarios)  # checked there: 1.5 or True is refused
    model = load_model(study.model)
    validate_against_model(study, model)
    return study, apply_sources(study, model)


def holds_results(out: Path) -> bool:
    """Whether ``out`` holds stored scenario results (chunks or scenarios.parquet)."""
    return bool(chunk_files(out / "chunks")) or (out / "scenarios.parquet").exists()


def check_folder(out: Path, spec: dict) -> None:
    """Refuse a results folder holding another study's results (or anything else), or one
    that cannot be written. A folder with the spec of another study but no results (a run
    killed before its first chunk) is no loss: the run replaces its setup."""
    writable_folder(out)
    spec_path = out / "spec.json"
    if out.exists():
        if spec_path.exists():
            old = read_json(spec_path)
            if old != spec and holds_results(out):
                raise JfdiInputError(
                    f"{out}: holds results of a different study "
                    f"({old.get('name')!r}); use another --out"
                )
        # A folder with only a lock or temporary files is a run that died before writing.
        elif any(not p.name.startswith(".") for p in out.iterdir()):
            raise JfdiInputError(f"{out}: exists and is not a jfdi results folder")


class NewFiles:
    """The setup files and folders a run creates in DIR. A run that fails before storing
    its first chunk removes them (:meth:`undo`), so nothing it leaves blocks the corrected
    run; once a chunk is stored they belong to the results and stay."""

    def __init__(self):
        self.paths: list[Path] = []
        self.stored = False

    def write(self, path: Path, text: str) -> None:
        if not path.exists():
            self.paths.append(path)
        atomic_write_text(path, text)

    def mkdir(self, path: Path) -> None:
        if not path.exists():
            path.mkdir()
            self.paths.append(path)

    def undo(self) -> None:
        if self.stored:
            return
        for p in reversed(self.paths):  # spec.json, written first, goes last
            try:
                p.rmdir() if p.is_dir() else p.unlink(missing_ok=True)
            except OSError:
                pass


def read_resolved(path: Path, model) -> dict:
    """resolved.json (the thresholds and chunk size of a run), checked."""
    d = read_json(path)

    def positive(v) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and 0 < v < math.inf

    iso = d.get("isolation_thresholds")
    states = states_measured(model)  # else no energy or state thresholds (null)
    ok = (
        (positive(d.get("threshold")) if states else d.get("threshold") is None)
        and (isinstance(iso, list) if states else iso is None)
        and (len(iso) == model.n_states and all(positive(v) for v in iso) if states else True)
        and isinstance(d.get("chunk"), int)
        and positive(d["chunk"])
    )
    fams = d.get("families", {})
    ok = ok and isinstance(fams, dict)
    for f in fams.values() if ok else ():
        spread = f.get("spread") if isinstance(f, dict) else None
        ok = ok and positive(f.get("threshold")) and isinstance(spread, list)
        ok = ok and all(positive(v) for v in spread or [None])
    if not ok:
        raise JfdiInputError(
            f"{path}: corrupted (want a positive threshold, {model.n_states} positive "
            f"isolation_thresholds, a positive integer chunk and families with positive "
            f"thresholds and spreads); remove it to recalibrate"
        )
    return d


def _setup(study, model, out: Path, spec: dict, size: int, new: NewFiles, log) -> dict:
    """Inside the lock: clean up after killed runs, then read the resolved thresholds or
    calibrate and write spec.json and resolved.json (only once calibration succeeded)."""
    check_folder(out, spec)  # again, now that no other run can write here
    gone = [p for d in (out, out / "chunks", out / "figures") for p in remove_stale_temporaries(d)]
    if gone:
        log(f"removed {len(gone)} temporary file(s) left by a killed run")
    spec_path, resolved_path = out / "spec.json", out / "resolved.json"
    if spec_path.exists() and read_json(spec_path) != spec:  # another study's, no results
        log(f"{out}: replacing the setup of a different study that stored no results")
        for name in ("study.toml", "resolved.json", "spec.json"):
            (out / name).unlink(missing_ok=True)
    if spec_path.exists() and resolved_path.exists():
        d = read_resolved(resolved_path, model)
        if "families" in d:  # else written before residual families: calibrate them
            return d
    t0 = time.perf_counter()
    cal = calibrate_study(study, model, size)
    for w in cal.method.get("threshold_warnings", []):  # a fallback is said, not only stored
        log(f"warning: {w}")
    resolved = {
        "threshold": cal.threshold,
        "isolation_thresholds": cal.isolation,
        "families": cal.families,
        "chunk": size,
        "calibration_seconds": time.perf_counter() - t0,
        **cal.method,
    }
    new.write(spec_path, json.dumps(spec, indent=2))
    new.write(resolved_path, json.dumps(resolved, indent=2))
    return resolved


def chunks_to_run(cdir: Path, chunks, log) -> list:
    """The chunks without a good file: missing ones, and bad ones (unreadable, truncated,
    checksum or scenario range wrong), which are logged and recomputed."""
    todo = []
    for c, lo, hi in chunks:
        path = cdir / chunk_name(c)
        if not path.exists():
            todo.append((c, lo, hi))
            continue
        try:
            verify_chunk(path, lo, hi)
        except ChunkError as e:
            log(f"{path}: {e}; recomputing it")
            todo.append((c, lo, hi))
    return todo


def close_client(client):
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def simulate_study(study, model, out, spec, size, progress, client, log, new=None, clock=None):
    """Inside the lock: calibrate (or read the resolved thresholds), write the resolved
    study, and run every chunk not yet stored (or stored badly). ``new``: a :class:`NewFiles`
    recording what this run creates; ``clock``: a :class:`~jfdi._timings.Clock` timing the
    calibration and kernel phases. Returns the resolved study and the manifest."""
    new = NewFiles() if new is None else new
    clock = Clock() if clock is None else clock
    started = datetime.datetime.now(datetime.UTC).isoformat()
    with clock.phase("calibration"):
        resolved = _setup(study, model, out, spec, size, new, log)
    size = resolved["chunk"]
    thr = resolved["threshold"]
    iso = resolved["isolation_thresholds"]
    if thr is None:  # no energy or state family (the sensors do not determine the states)
        thr, iso = math.nan, [math.nan] * model.n_states
    iso = np.asarray(iso, float)
    method = {k: resolved[k] for k in METHOD_KEYS if k in resolved}
    cal = Calibration(
        resolved["threshold"], resolved["isolation_thresholds"], resolved["families"], method
    )
    res_study = cal.resolve(study).replace(chunk=size)
    new.write(out / "study.toml", res_study.to_toml())
    table = generate_scenarios(study, model)
    n = len(table)
    chunks = [(c, c * size, min((c + 1) * size, n)) for c in range(math.ceil(n / size))]
    cdir = out / "chunks"
    new.mkdir(cdir)
    todo = chunks_to_run(cdir, chunks, log)
    if len(todo) < len(chunks):
        log(f"resuming: {len(chunks) - len(todo)} of {len(chunks)} chunks already done")

    def store(c, data: bytes):
        atomic_write_bytes(cdir / chunk_name(c), data)
        new.stored = True

    work = StudyChunks(res_study, model, table, size, len(chunks), thr, iso)
    executor = make_executor(work, client, log=log, progress=progress)
    t_start = time.perf_counter()
    with clock.phase("kernel"):
        executor.run(todo, store)
    elapsed = time.perf_counter() - t_start
    manifest = {
        "study": study.name,
        "seed": study.seed,
        "scenarios": n,
        "chunks": len(chunks),
        "chunk_size": size,
        "started": started,
        "finished": datetime.datetime.now(datetime.UTC).isoformat(),
        "run_seconds": elapsed,
        "versions": _versions(),
        "dtype": study.dtype,
        "backend": jax.default_backend(),
        "scheduler": executor.scheduler,
    }
    manifest["throughput_scenarios_per_s"] = (
        sum(hi - lo for _, lo, hi in todo) / elapsed if todo and elapsed > 0 else None
    )
    return res_study, manifest
