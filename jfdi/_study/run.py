"""The study engine: calibrate, run scenario chunks through one compiled batch kernel, store
each chunk atomically, resume, and hand the results to the report."""

from __future__ import annotations

import datetime
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

from .._bondgraph.library import load_model
from .._detect.calibration import calibrate_thresholds
from .._errors import JfdiInputError
from .._io import atomic_write_bytes, atomic_write_text
from .executors import StudyChunks, make_executor
from .generate import generate_scenarios
from .kernel import CALIBRATION_OFFSET, make_runner
from .spec import Study, apply_sources, load_study, to_toml, validate_against_model


def calibrate(study: Study, model, size: int) -> tuple[float, list[float]]:
    """The study's thresholds: its own where given, else calibrated (``calibrate_thresholds``)
    on ``study.calibration`` healthy scenarios with their own seeds and the study's noise and
    uncertainty; failed runs are left out."""
    n = max(study.calibration, 1)
    healthy = generate_scenarios(study.replace(healthy_fraction=1.0, seed=study.seed + 1), model, n)
    runner = make_runner(study, model, 1.0, size)
    scores, rmax, xmax, ein = [], [], [], []
    for lo in range(0, n, size):
        s = runner.run(healthy, lo, min(lo + size, n), index_offset=CALIBRATION_OFFSET)
        ok = s.status == 0
        scores.append(s.score[ok])
        rmax.append(s.r_max[:, ok])
        xmax.append(s.x_max[:, ok])
        ein.append(s.energy_in[ok])
    scores = np.concatenate(scores)
    if scores.size == 0:
        raise JfdiInputError(f"{study.source}: every calibration scenario failed; check dt")
    cal = calibrate_thresholds(
        scores,
        np.concatenate(rmax, axis=1),
        np.concatenate(xmax, axis=1),
        np.concatenate(ein),
        target_false_alarm=study.target_false_alarm,
        isolation_quantile=study.isolation_quantile,
        isolation_margin=study.isolation_margin,
    )
    thr = cal.detection if study.threshold == "auto" else study.threshold
    iso = cal.isolation if study.isolation_thresholds == "auto" else study.isolation_thresholds
    return float(thr), [float(v) for v in iso]


class Lock:
    """An exclusive ``flock`` on DIR/.lock held for the whole run: released by the kernel
    when the process ends however it ends, so a crashed run never blocks the next one."""

    def __init__(self, path: Path):
        self.path = path
        self.fd = None

    def __enter__(self):
        import fcntl

        fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            other = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise JfdiInputError(
                f"{self.path.parent}: another jfdi run (pid {other}) is writing here"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self.fd = fd
        return self

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)
        os.close(self.fd)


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
    import hashlib

    d = study.to_dict()
    graph = getattr(model, "graph", None)
    key = repr(graph._key()) if graph is not None else repr(model)
    d["model_sha256"] = hashlib.sha256(key.encode()).hexdigest()
    return json.loads(json.dumps(d))


def prepare(study, scenarios: int | None = None):
    """The study (``scenarios`` overriding its count) and its model, validated against each
    other, with the study's source overrides applied."""
    study = load_study(study)
    if scenarios is not None:
        if scenarios <= 0:
            raise JfdiInputError(f"--scenarios must be positive (got {scenarios})")
        study = study.replace(scenarios=int(scenarios))
    model = load_model(study.model)
    validate_against_model(study, model)
    return study, apply_sources(study, model)


def check_folder(out: Path, spec: dict) -> None:
    """Refuse a results folder holding another study's results (or anything else)."""
    if out.exists() and not out.is_dir():
        raise JfdiInputError(f"{out}: exists and is not a folder")
    spec_path = out / "spec.json"
    if out.exists():
        if spec_path.exists():
            old = json.loads(spec_path.read_text())
            if old != spec:
                raise JfdiInputError(
                    f"{out}: holds results of a different study "
                    f"({old.get('name')!r}); use another --out"
                )
        # A folder with only a lock or temporary files is a run that died before writing.
        elif any(not p.name.startswith(".") for p in out.iterdir()):
            raise JfdiInputError(f"{out}: exists and is not a jfdi results folder")


def close_client(client):
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def simulate_study(study, model, out, spec, size, progress, client, log):
    """Inside the lock: calibrate (or read the resolved thresholds), write the resolved
    study, and run every chunk not yet stored. Returns the resolved study and the manifest."""
    started = datetime.datetime.now(datetime.UTC).isoformat()
    spec_path = out / "spec.json"
    resolved_path = out / "resolved.json"
    # The spec first: a run killed during calibration leaves a folder that resumes.
    atomic_write_text(spec_path, json.dumps(spec, indent=2))
    if resolved_path.exists():
        resolved = json.loads(resolved_path.read_text())
        size = resolved["chunk"]
    else:
        t0 = time.perf_counter()
        thr, iso = calibrate(study, model, size)
        resolved = {
            "threshold": thr,
            "isolation_thresholds": iso,
            "chunk": size,
            "calibration_seconds": time.perf_counter() - t0,
        }
        atomic_write_text(resolved_path, json.dumps(resolved, indent=2))
    thr = resolved["threshold"]
    iso = np.asarray(resolved["isolation_thresholds"])
    res_study = study.replace(threshold=thr, isolation_thresholds=tuple(iso.tolist()), chunk=size)
    atomic_write_text(out / "study.toml", to_toml(res_study.to_dict()))
    table = generate_scenarios(study, model)
    n = len(table)
    chunks = [(c, c * size, min((c + 1) * size, n)) for c in range(math.ceil(n / size))]
    cdir = out / "chunks"
    cdir.mkdir(exist_ok=True)
    todo = [c for c in chunks if not (cdir / f"chunk-{c[0]:05d}.parquet").exists()]
    if len(todo) < len(chunks):
        log(f"resuming: {len(chunks) - len(todo)} of {len(chunks)} chunks already done")

    def store(c, data: bytes):
        atomic_write_bytes(cdir / f"chunk-{c:05d}.parquet", data)

    work = StudyChunks(study, model, table, size, len(chunks), thr, iso)
    executor = make_executor(work, client, log=log, progress=progress)
    t_start = time.perf_counter()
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
