"""The results store: per-scenario rows of a chunk, and the chunk files they go to.

A chunk file ``chunks/chunk-NNNNN.parquet`` (five digits or more) holds the consecutive
scenarios ``[first, first + rows)``. Its parquet key-value metadata records ``first``,
``rows`` and the SHA-256 of every byte before the parquet footer (the data pages), so a
truncated, emptied or altered chunk is found without decoding it (:func:`verify_chunk`)."""

from __future__ import annotations

import hashlib
import io
import re
import struct
from pathlib import Path

import numpy as np

from .._detect.isolation import Isolator
from .._detect.rule import DetectRule
from .._registry import (
    CHANNEL_TARGETS,
    TARGET_LABELS,
    TARGET_REGISTRY,
    target_names,
)
from .._scenario.faults import DRIFT, MODE_LABELS, PROFILE_LABELS
from .._simulate.status import STATUS
from .generate import ScenarioTable


def detect_rule(study, model) -> DetectRule:
    """The detection rule of a resolved ``study`` on ``model`` (its families that run)."""
    from .._simulate.families import available_families

    return DetectRule.of(study, available_families(model, study.detect))


def _family_columns(rule: DetectRule, summary, ok, healthy, onset) -> dict:
    """score_F, alarm_F, detected_F and delay_F of every family the kernel ran."""
    out = {}
    for i, name in enumerate(rule.families):
        f = summary.families[i]
        det = ok & ~np.isnan(f.alarm)
        out[f"score_{name}"] = f.score.astype(float)
        out[f"alarm_{name}"] = f.alarm.astype(float)
        out[f"detected_{name}"] = det
        out[f"delay_{name}"] = np.where(det & ~healthy, f.alarm - onset, np.nan).astype(float)
    return out


def chunk_frame(
    model,
    isolator: Isolator,
    table: ScenarioTable,
    lo: int,
    hi: int,
    summary,
    iso: np.ndarray,
    rule: DetectRule | None = None,
):
    """Per-scenario rows of one chunk (see the README for the columns); ``rule``: the
    families the summary holds and the detection rule (default: the paper's, no family
    columns)."""
    import pandas as pd

    rule = DetectRule() if rule is None else rule
    k = table.kind[lo:hi]
    healthy = table.healthy[lo:hi]
    slots = [_rows(table.fault(j), lo, hi) for j in range(1 + table.extra.shape[0])]
    names = [_fault_names(model, f) for f in slots]
    fault, target, mode = names[0]
    for f, (more, _, _) in zip(slots[1:], names[1:], strict=True):
        fault = np.where(f["target"] >= 0, fault + "+" + more, fault)  # faults by onset
    kind = np.where(healthy, "none", np.asarray(PROFILE_LABELS, object)[np.maximum(k, 0)])
    status = np.asarray(STATUS, object)[summary.status]
    ok = summary.status == 0
    score, alarm = rule.score_alarm(summary)
    detected = ok & ~np.isnan(alarm)
    onset = table.onset[lo:hi]
    delay = np.where(detected & ~healthy, alarm - onset, np.nan)
    early = detected & ~healthy & (alarm < onset)  # a false alarm inside a faulty run
    cls = isolator.classify(*rule.features(summary, iso))
    true_cls = isolator.true_hypothesis(
        [isolator.true_class(f["param"], f["target"], f["channel"]) for f in slots]
    )
    isolated = isolator.label(cls, detected)
    # The classes partition the faults: every true fault is in the isolated classes exactly
    # when they hold the true ones (one fault: the isolated class is the true class).
    correct = detected & ~healthy & isolator.covers(cls, true_cls)
    exact = detected & ~healthy & (cls == true_cls)
    df = pd.DataFrame(
        {
            "scenario": np.arange(lo, hi, dtype=np.int64),
            "fault": fault.astype(str),
            "kind": kind.astype(str),
            "magnitude": table.magnitude[lo:hi].astype(float),
            "onset": onset.astype(float),
            "noise": table.noise[lo:hi].astype(float),
            "score": np.asarray(score).astype(float),
            "detected": detected,
            "delay": delay.astype(float),
            "isolated": isolated.astype(str),
            "status": status.astype(str),
            "drift_end": np.where(k == DRIFT, table.t1[lo:hi], np.nan).astype(float),
            "alarm": alarm.astype(float),
            "early_alarm": early,
            "true_class": isolator.label(true_cls).astype(str),
            "isolation_correct": correct,
            "isolation_exact": exact,
            "energy_in": summary.energy_in.astype(float),
            "rd_final": summary.rd_final.astype(float),
        }
    )
    # The fault's target and mode, after the pinned columns (parametric studies: parameter).
    at = df.columns.get_loc("status") + 1
    df.insert(at, "target", target.astype(str))
    df.insert(at + 1, "mode", mode.astype(str))
    for i, s in enumerate(model.state_names):
        df[f"r_max_{s}"] = summary.r_max[i].astype(float)
    for i, s in enumerate(model.state_names):
        df[f"x_max_{s}"] = summary.x_max[i].astype(float)
    # float32: its resolution (about 1e-7 relative to the horizon) is far below dt, and it
    # halves the largest column.
    df["alarm_grid"] = list(summary.crossings.T.astype(np.float32))
    for name, col in _family_columns(rule, summary, ok, healthy, onset).items():
        df[name] = col
    df["process_noise"] = table.process[lo:hi].astype(float)
    for j, (f, (name, tg, md)) in enumerate(zip(slots[1:], names[1:], strict=True), start=2):
        kind_j = np.asarray(PROFILE_LABELS, object)[np.maximum(f["kind"], 0)]
        df[f"fault_{j}"] = name.astype(str)
        df[f"kind_{j}"] = np.where(f["kind"] < 0, "none", kind_j).astype(str)
        df[f"magnitude_{j}"] = f["magnitude"].astype(float)
        df[f"onset_{j}"] = f["onset"].astype(float)
        df[f"drift_end_{j}"] = np.where(f["kind"] == DRIFT, f["t1"], np.nan).astype(float)
        df[f"target_{j}"] = tg.astype(str)
        df[f"mode_{j}"] = md.astype(str)
    return df


def _rows(fault: dict, lo: int, hi: int) -> dict:
    return {k: v[lo:hi] for k, v in fault.items()}


def _fault_names(model, fault: dict):
    """Each scenario's ``fault`` (its parameter, sensor or source; ``none``), ``target``
    (``parameter``, ``sensor``, ``actuator``, ``none``) and ``mode`` (``parameter``, a sensor
    or actuator mode, ``none``), of one fault slot's rows (:meth:`ScenarioTable.fault`)."""
    p, tg, ch, md = fault["param"], fault["target"], fault["channel"], fault["mode"]
    fault = np.where(tg < 0, "none", np.asarray(model.parameter_names, object)[np.maximum(p, 0)])
    for target in CHANNEL_TARGETS:
        code, names = TARGET_REGISTRY[target].code, target_names(target, model)
        if names:
            pick = np.asarray(names, object)[np.clip(ch, 0, len(names) - 1)]
            fault = np.where(tg == code, pick, fault)
    target = np.where(tg < 0, "none", np.asarray(TARGET_LABELS, object)[np.maximum(tg, 0)])
    mode = np.where(md < 0, "none", np.asarray(MODE_LABELS, object)[np.maximum(md, 0)])
    return fault, target, mode


def chunk_parquet(
    model, isolator: Isolator, table, lo, hi, summary, iso, first=None, rule=None, extra=None
):
    """A chunk's rows (:func:`chunk_frame`) as parquet bytes with their checksum; ``first``:
    the index of the chunk's first scenario where ``table`` holds only the chunk (default:
    ``lo``); ``rule``: see :func:`chunk_frame`; ``extra``: further columns ``{name: (hi −
    lo,) array}`` appended after the others (the identification's estimates)."""
    df = chunk_frame(model, isolator, table, lo, hi, summary, iso, rule)
    for name, values in (extra or {}).items():
        df[name] = np.asarray(values)
    first = lo if first is None else first
    if first != lo:
        df["scenario"] = np.arange(first, first + hi - lo, dtype=np.int64)
    return frame_parquet(df, first)


# -- chunk files ---------------------------------------------------------------------------------

_FIRST, _ROWS, _SHA = b"jfdi.first", b"jfdi.rows", b"jfdi.sha256"
_CHUNK_NAME = re.compile(r"chunk-(\d+)\.parquet")


class ChunkError(Exception):
    """A chunk file that is not what jfdi wrote (the message says how)."""


def frame_parquet(df, first: int) -> bytes:
    """``df`` (rows for scenarios ``first``, ``first + 1``, …) as parquet bytes whose
    key-value metadata holds ``first``, the row count and the SHA-256 of the data pages."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pa.Table.from_pandas(df, preserve_index=False)
    sink = io.BytesIO()
    writer = pq.ParquetWriter(sink, t.schema)
    try:
        writer.write_table(t)
        data = sink.getvalue()  # everything before the footer, which close() writes
        writer.add_key_value_metadata(
            {
                _FIRST: str(first),
                _ROWS: str(t.num_rows),
                _SHA: hashlib.sha256(data).hexdigest(),
            }
        )
    finally:
        writer.close()
    out = sink.getvalue()
    assert out.startswith(data) and _footer_start(out) == len(data)
    return out


def _footer_start(data: bytes) -> int:
    (n,) = struct.unpack("<I", data[-8:-4])
    return len(data) - 8 - n


def chunk_name(c: int) -> str:
    return f"chunk-{c:05d}.parquet"


def chunk_number(path) -> int | None:
    """The number of a chunk file's name, or None for another name."""
    m = _CHUNK_NAME.fullmatch(Path(path).name)
    return int(m.group(1)) if m else None


def chunk_files(folder) -> list[Path]:
    """The chunk files in ``folder``, by chunk number (not by name: ``chunk-100000`` comes
    after ``chunk-99999``)."""
    found = [(chunk_number(p), p) for p in Path(folder).glob("chunk-*.parquet")]
    return [p for c, p in sorted((c, p) for c, p in found if c is not None)]


def verify_chunk(path, lo: int | None = None, hi: int | None = None) -> tuple[int, int]:
    """``(first, rows)`` of a chunk file after checking it: a whole parquet file whose data
    matches its checksum (files from before checksums: every row readable, scenarios
    consecutive) and, where given, holding exactly scenarios ``[lo, hi)``. Raises
    :class:`ChunkError` saying what is wrong."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise ChunkError(f"cannot be read ({e.strerror or type(e).__name__})") from None
    if len(data) < 12 or data[:4] != b"PAR1" or data[-4:] != b"PAR1":
        raise ChunkError("is empty or truncated (not a whole parquet file)")
    if not 4 <= _footer_start(data) <= len(data) - 8:
        raise ChunkError("is truncated or corrupted (bad parquet footer)")
    try:
        meta = pq.ParquetFile(pa.BufferReader(data)).metadata
        kv = meta.metadata or {}
        rows = meta.num_rows
        if _SHA in kv:
            if hashlib.sha256(data[: _footer_start(data)]).hexdigest() != kv[_SHA].decode():
                raise ChunkError("is corrupted (its data does not match its checksum)")
            first = int(kv[_FIRST])
            if int(kv[_ROWS]) != rows:
                raise ChunkError(f"holds {rows} rows, its metadata says {int(kv[_ROWS])}")
        else:
            t = pq.read_table(pa.BufferReader(data))
            scen = t.column("scenario").to_numpy()
            first = int(scen[0]) if rows else 0
            if not np.array_equal(scen, np.arange(first, first + rows)):
                raise ChunkError("holds scenarios that are not consecutive")
    except ChunkError:
        raise
    except (pa.ArrowException, OSError, KeyError, ValueError, IndexError) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ChunkError(f"is corrupted ({why})") from None
    if lo is not None and (first, rows) != (lo, hi - lo):
        raise ChunkError(f"holds scenarios {first}..{first + rows - 1}, expected {lo}..{hi - 1}")
    return first, rows


def model_digest(model) -> str:
    """SHA-256 of a model's content (its bond graph), as spec.json's ``model_sha256``: an
    edited model file must not mix its results with the old model's."""
    graph = getattr(model, "graph", None)
    key = repr(graph._key()) if graph is not None else repr(model)
    return hashlib.sha256(key.encode()).hexdigest()
