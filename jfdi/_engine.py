"""The study engine: calibrate, run scenario chunks through one compiled batch kernel, store
each chunk atomically, resume, and hand the results to the report."""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import JfdiInputError
from ._isolation import isolation_table
from ._models import load_model
from ._random import scenario_keys
from ._scenario import Faults, Scenario
from ._simulate import STATUS, Detector, SimConfig, simulate
from ._store import atomic_write_bytes, atomic_write_text
from ._study import (
    ScenarioTable,
    Study,
    apply_sources,
    generate_scenarios,
    load_study,
    to_toml,
    validate_against_model,
)

CALIBRATION_OFFSET = 1 << 31  # calibration scenarios use indices no study scenario uses


def grid_factors(g: int) -> np.ndarray:
    """Threshold-sweep grid, relative to the study threshold: 10^-2 … 10^2 (``g`` points)."""
    return np.logspace(-2, 2, g) if g > 1 else np.ones(max(g, 0))


def chunk_size(study: Study, model) -> int:
    """Lanes per chunk: the study's ``chunk``, else about an eighth of the study (so progress,
    resume and distribution have several chunks), at least 256 lanes and at most 2048 or what
    2 % of free memory holds (the kernel keeps O(states + grid) numbers per lane, nothing per
    step); a whole number of lanes per local device. On CPU a device runs its lanes in passes
    of ``CPU_LANES`` anyway, so a larger chunk only amortises the per-chunk host work."""
    nd = len(jax.devices())
    if study.chunk:
        return int(study.chunk)
    per_lane = 8 * (40 * model.n_states + 8 * model.n_inputs + 2 * study.grid + 64)
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        avail = 1 << 30
    cap = int(max(256, min(2048, avail * 0.02 // per_lane)))
    size = min(cap, max(256, -(-study.scenarios // 8)), max(study.scenarios, 1))
    # Whole passes per device where the chunk spans several (the last chunk is padded).
    unit = nd * (CPU_LANES if size > nd * CPU_LANES else 1)
    return -(-size // unit) * unit


def _chunk_kernel(model, arrays, config, detector):
    """One chunk, states-major: every array has the lanes as its last axis."""
    names = model.parameter_names
    dtype = jnp.dtype(config.dtype)
    plant = {p: model.params[p].astype(dtype) * arrays["scale"][i] for i, p in enumerate(names)}
    stacked = jnp.stack([plant[p] for p in names])
    idx = jnp.maximum(arrays["param"], 0)
    base = jnp.take_along_axis(stacked, idx[None], axis=0)[0]
    faults = Faults(
        param=idx[None],
        kind=jnp.maximum(arrays["kind"], 0)[None],
        value=(base * (1 + arrays["magnitude"]))[None],
        t0=jnp.nan_to_num(arrays["onset"])[None],
        t1=jnp.nan_to_num(arrays["t1"])[None],
        active=(arrays["param"] >= 0)[None],
    )
    nch = model.n_states + model.n_inputs
    sigma = jnp.broadcast_to(arrays["noise"].astype(dtype), (nch, arrays["noise"].shape[0]))
    scenario = Scenario(plant, faults, sigma, arrays["key"])
    summary, _ = simulate(model, scenario, config, detector)
    return summary


# Lanes per pass of the time loop on CPU: the loop's working set (a few dozen per-lane
# arrays) then stays in the core's cache. Measured on the DC-motor workload, per lane:
# 256 lanes 1.5× faster than 1024, 2× faster than 2048; 64 lanes no faster than 256.
CPU_LANES = 256


def _in_passes(fn, arrays, lanes: int):
    """``fn(arrays)`` in sequential passes of ``lanes`` lanes (the last axis of every array):
    one compiled loop, run over the passes by ``lax.map``."""
    n = arrays["param"].shape[-1]
    # The fewest passes of equal size at most `lanes` (chunks of whole passes have k = n/lanes).
    k = next(k for k in range(-(-n // lanes), n + 1) if n % k == 0)
    if k == 1 or n // k < lanes // 4:  # no split, or only a tiny one: one pass
        return fn(arrays)

    def split(a):
        return jnp.moveaxis(a.reshape(*a.shape[:-1], k, lanes), -2, 0)

    def join(a):
        return jnp.moveaxis(a, 0, -2).reshape(*a.shape[1:-1], n)

    return jax.tree.map(join, jax.lax.map(fn, jax.tree.map(split, arrays)))


def _local_kernel(model, arrays, config, detector):
    """One device's lanes: on CPU in cache-sized passes; on GPUs all at once."""
    if jax.default_backend() != "cpu":
        return _chunk_kernel(model, arrays, config, detector)
    return _in_passes(lambda a: _chunk_kernel(model, a, config, detector), arrays, CPU_LANES)


def _sharded_chunk_kernel(model, arrays, config, detector):
    """The chunk kernel split over the local devices (CPU host devices, or GPUs) along the
    lanes: each device runs its own lanes' loop, with no communication."""
    devices = jax.devices()
    nd = len(devices)
    if nd == 1 or arrays["param"].shape[-1] % nd:
        return _local_kernel(model, arrays, config, detector)
    P = jax.sharding.PartitionSpec
    mesh = jax.sharding.Mesh(np.array(devices), ("lanes",))

    def spec(a):
        return P(*([None] * (a.ndim - 1)), "lanes")

    def local(m, a, d):
        return _local_kernel(m, a, config, d)

    out_specs = jax.tree.map(spec, jax.eval_shape(local, model, arrays, detector))
    f = jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(P(), jax.tree.map(spec, arrays), P()),
        out_specs=out_specs,
        check_vma=False,
    )
    return f(model, arrays, detector)


_kernel = eqx.filter_jit(_sharded_chunk_kernel)


@dataclasses.dataclass
class Runner:
    """A compiled kernel for one study: model, config, detector; runs chunks of ``size``."""

    model: object
    config: SimConfig
    detector: Detector
    size: int
    seed: int

    def run(self, table: ScenarioTable, lo: int, hi: int, index_offset: int = 0):
        """Scenarios [lo, hi) of ``table``, padded to the chunk size (one compile)."""
        return self.fetch(self.launch(table, lo, hi, index_offset), hi - lo)

    @staticmethod
    def fetch(out, n: int):
        """The numpy summary of a :meth:`launch` (waits for it), without the padding."""
        return jax.tree.map(lambda a: np.asarray(a)[..., :n], out)

    def launch(self, table: ScenarioTable, lo: int, hi: int, index_offset: int = 0):
        """Start scenarios [lo, hi) on the devices and return at once (JAX dispatches
        asynchronously): the host can store the previous chunk meanwhile."""
        n = hi - lo
        pad = self.size - n

        def take(a, fill):
            v = a[..., lo:hi]
            if pad:
                widths = [(0, 0)] * (v.ndim - 1) + [(0, pad)]
                v = np.pad(v, widths, constant_values=fill)
            return v

        dt = self.config.dtype
        arrays = {
            "param": jnp.asarray(take(table.param, -1), jnp.int32),
            "kind": jnp.asarray(take(table.kind, -1), jnp.int32),
            "magnitude": jnp.asarray(take(table.magnitude, 0.0), dt),
            "onset": jnp.asarray(take(table.onset, np.nan), dt),
            "t1": jnp.asarray(take(table.t1, np.nan), dt),
            "noise": jnp.asarray(take(table.noise, 0.0), dt),
            "scale": jnp.asarray(take(table.plant_scale, 1.0), dt),
            # Keys outside the kernel: the seed is data, not part of what is compiled.
            "key": scenario_keys(
                self.seed, np.arange(lo, lo + self.size, dtype=np.int64) + index_offset
            ),
        }
        return _kernel(self.model, arrays, self.config, self.detector)


def make_runner(study: Study, model, threshold: float, size: int) -> Runner:
    config = SimConfig.make(
        study.t_end,
        study.dt,
        max_step=study.max_step if study.max_step is not None else min(study.dt, 1e-3),
        noise=any(s > 0 for s in study.noise),
        dtype=study.dtype,
    )
    window = study.window if study.window is not None else study.t_end / 10
    detector = Detector(
        jnp.asarray(threshold, study.dtype),
        jnp.asarray(threshold * grid_factors(study.grid), study.dtype),
        window=int(round(window / study.dt)),
        form=study.form,
        bias_correction=study.bias_correction,
    )
    if study.dtype == "float32":
        model = jax.tree.map(
            lambda a: a.astype(jnp.float32) if eqx.is_inexact_array(a) else a, model
        )
    return Runner(model, config, detector, size, study.seed)


def calibrate(study: Study, model, size: int) -> tuple[float, list[float]]:
    """Thresholds from healthy calibration scenarios (their own seeds, the study's noise and
    uncertainty): the detection threshold reaching the target false-alarm rate, and per-state
    isolation thresholds margin × quantile of max|r_i| (+ 10⁻⁴ × median max|x_i|)."""
    from ._metrics import threshold_for_far

    n = max(study.calibration, 1)
    healthy = generate_scenarios(study.replace(healthy_fraction=1.0, seed=study.seed + 1), model, n)
    runner = make_runner(study, model, 1.0, size)
    scores, rmax, xmax = [], [], []
    for lo in range(0, n, size):
        s = runner.run(healthy, lo, min(lo + size, n), index_offset=CALIBRATION_OFFSET)
        ok = s.status == 0
        scores.append(s.score[ok])
        rmax.append(s.r_max[:, ok])
        xmax.append(s.x_max[:, ok])
    scores = np.concatenate(scores)
    rmax = np.concatenate(rmax, axis=1)
    xmax = np.concatenate(xmax, axis=1)
    if scores.size == 0:
        raise JfdiInputError(f"{study.source}: every calibration scenario failed; check dt")
    thr = study.threshold
    if thr == "auto":
        thr = threshold_for_far(scores, study.target_false_alarm)
        thr = max(thr, 1e-12)
    iso = study.isolation_thresholds
    if iso == "auto":
        iso = study.isolation_margin * np.quantile(
            rmax, study.isolation_quantile, axis=1
        ) + 1e-4 * np.median(xmax, axis=1)
        iso = [float(max(v, 1e-15)) for v in iso]
    return float(thr), [float(v) for v in iso]


class _Lock:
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


def chunk_frame(
    study: Study,
    model,
    table_iso,
    table: ScenarioTable,
    lo: int,
    hi: int,
    summary,
    threshold: float,
    iso: np.ndarray,
):
    """Per-scenario rows of one chunk (see the README for the columns)."""
    import pandas as pd

    names = model.parameter_names
    sig = table_iso.signature_matrix()
    labels = ["|".join(sorted(c)) for c in table_iso.classes]
    p = table.param[lo:hi]
    k = table.kind[lo:hi]
    healthy = p < 0
    fault = np.where(healthy, "none", np.asarray(names, object)[np.maximum(p, 0)])
    kind = np.where(healthy, "none", np.where(k == 1, "drift", "abrupt"))
    status = np.asarray(STATUS, object)[summary.status]
    ok = summary.status == 0
    alarm = summary.alarm
    detected = ok & ~np.isnan(alarm)
    onset = table.onset[lo:hi]
    delay = np.where(detected & ~healthy, alarm - onset, np.nan)
    early = detected & ~healthy & (alarm < onset)  # a false alarm inside a faulty run
    pattern = summary.r_max.T > iso[None, :]  # (lanes, states)
    match = np.all(pattern[:, None, :] == sig[None, :, :], axis=-1)  # (lanes, classes)
    cls = np.where(match.any(axis=1) & pattern.any(axis=1), match.argmax(axis=1), -1)
    lab = np.where(cls >= 0, np.asarray(labels, object)[np.maximum(cls, 0)], "unknown")
    isolated = np.where(detected, lab, "")
    true_cls = np.asarray(
        [
            labels[next(i for i, c in enumerate(table_iso.classes) if f in c)]
            if f != "none"
            else "none"
            for f in fault
        ],
        object,
    )
    correct = np.array(
        [
            d and f != "none" and f in s.split("|")
            for d, f, s in zip(detected, fault, isolated, strict=True)
        ],
        bool,
    )
    df = pd.DataFrame(
        {
            "scenario": np.arange(lo, hi, dtype=np.int64),
            "fault": fault.astype(str),
            "kind": kind.astype(str),
            "magnitude": table.magnitude[lo:hi].astype(float),
            "onset": onset.astype(float),
            "noise": table.noise[lo:hi].astype(float),
            "score": summary.score.astype(float),
            "detected": detected,
            "delay": delay.astype(float),
            "isolated": isolated.astype(str),
            "status": status.astype(str),
            "drift_end": np.where(k == 1, table.t1[lo:hi], np.nan).astype(float),
            "alarm": alarm.astype(float),
            "early_alarm": early,
            "true_class": true_cls.astype(str),
            "isolation_correct": correct,
            "isolation_exact": detected & (isolated == true_cls),
            "energy_in": summary.energy_in.astype(float),
            "rd_final": summary.rd_final.astype(float),
        }
    )
    for i, s in enumerate(model.state_names):
        df[f"r_max_{s}"] = summary.r_max[i].astype(float)
    for i, s in enumerate(model.state_names):
        df[f"x_max_{s}"] = summary.x_max[i].astype(float)
    # float32: crossing times need no more (1 µs at 10 s), and it halves the largest column.
    df["alarm_grid"] = list(summary.crossings.T.astype(np.float32))
    return df


def _spec_identity(study: Study, model) -> dict:
    """What a results folder must match to be resumed: the study and the model's content
    (an edited model file must not mix its chunks with the old model's)."""
    import hashlib

    d = study.to_dict()
    graph = getattr(model, "graph", None)
    key = repr(graph._key()) if graph is not None else repr(model)
    d["model_sha256"] = hashlib.sha256(key.encode()).hexdigest()
    return json.loads(json.dumps(d))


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

    **Arguments:** ``study``: :class:`Study`, file or built-in name; ``out``: results folder;
    ``scenarios``: override the count; ``progress``: progress bar (default: on a terminal);
    ``scheduler``: Dask scheduler address or ``local[:N]`` (chunks become Dask tasks).

    **Returns:** the summary dict (also in ``out/summary.json``).
    """
    study = load_study(study)
    if scenarios is not None:
        if scenarios <= 0:
            raise JfdiInputError(f"--scenarios must be positive (got {scenarios})")
        study = study.replace(scenarios=int(scenarios))
    model = load_model(study.model)
    validate_against_model(study, model)
    model = apply_sources(study, model)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise JfdiInputError(f"{out}: exists and is not a folder")
    spec = _spec_identity(study, model)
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
    size = chunk_size(study, model)
    client = None
    if scheduler is not None:
        from ._distributed import connect

        client = connect(scheduler)  # before DIR exists: an unreachable scheduler leaves none
    try:
        out.mkdir(parents=True, exist_ok=True)
        with _Lock(out / ".lock"):
            return _run_locked(study, model, out, spec, size, progress, client, log)
    finally:
        if client is not None:
            _close(client)


def _close(client):
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def _run_locked(study, model, out, spec, size, progress, client, log):
    from ._report import report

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
    iso_table = isolation_table(model)
    runner = make_runner(study, model, thr, size)

    def store_bytes(c, data: bytes):
        atomic_write_bytes(cdir / f"chunk-{c:05d}.parquet", data)

    def store(c, lo, hi, summary):
        import io

        df = chunk_frame(study, model, iso_table, table, lo, hi, summary, thr, iso)
        buf = io.BytesIO()
        df.to_parquet(buf, index=False)
        store_bytes(c, buf.getvalue())

    t_start = time.perf_counter()
    if client is not None:
        from ._distributed import run_chunks_dask
        from ._models import load_bond_graph

        run_chunks_dask(
            client,
            study,
            load_bond_graph(study.model),
            table,
            todo,
            size,
            thr,
            iso.tolist(),
            store_bytes,
            log=log,
            progress=progress,
        )
    else:
        total = sum(hi - lo for _, lo, hi in todo)
        bar = _progress(total, progress)
        done = 0

        def finish(c, lo, hi, launched):
            nonlocal done
            store(c, lo, hi, Runner.fetch(launched, hi - lo))
            done += hi - lo
            el = time.perf_counter() - t_start
            if bar is not None:
                bar.update(hi - lo)
            else:
                log(
                    f"chunk {c + 1}/{len(chunks)}: {done}/{total} "
                    f"scenarios, {done / max(el, 1e-9):.0f} scenarios/s"
                )

        # One chunk in flight while the previous one is stored: the devices do not wait for
        # the host's table and parquet work.
        pending = None
        for c, lo, hi in todo:
            launched = runner.launch(table, lo, hi)
            if pending is not None:
                finish(*pending)
            pending = (c, lo, hi, launched)
        if pending is not None:
            finish(*pending)
        if bar is not None:
            bar.close()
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
        "scheduler": None if client is None else str(client.scheduler.address),
    }
    summary = report(out, study=res_study, model=model, log=log)
    _examples(study, model, out / "figures")
    manifest["throughput_scenarios_per_s"] = (
        sum(hi - lo for _, lo, hi in todo) / elapsed if todo and elapsed > 0 else None
    )
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2))
    return summary


def _examples(study: Study, model, folder: Path) -> None:
    """The study's example scenarios (noise-free, like the paper's Fig. 6), one PNG each."""
    from ._figures import plot_scenario
    from ._single import FaultSpec, run_single

    for i, spec in enumerate(study.examples):
        run = run_single(
            model,
            [FaultSpec.parse(spec)],
            t_end=study.t_end,
            dt=study.dt,
            max_step=study.max_step,
            window=study.window,
        )
        plot_scenario(run, folder / f"example-{i + 1}.png", title=f"a) R_d, fault {spec}")


def _progress(total, progress):
    if progress is None:
        progress = sys.stderr.isatty()
    if not progress or not total:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="scen", desc="scenarios", smoothing=0.1)
