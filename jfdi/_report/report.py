"""Study results → scenarios.parquet, summary.json and figures (no simulation): the report
stage, reading only a results folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .._errors import JfdiInputError
from .._io import (
    Lock,
    atomic_file,
    atomic_write_text,
    read_json,
    remove_stale_temporaries,
    writable_folder,
)
from .._registry import FAMILIES
from .summary import summarize

__all__ = ["load_results", "report", "summarize"]


# What the summary and the figures read: the per-state maxima, energies and raw alarm times
# stay in the parquet, so a large study's report holds only part of its table in memory.
SUMMARY_COLUMNS = (
    "fault",
    "kind",
    "magnitude",
    "onset",
    "noise",
    "score",
    "detected",
    "delay",
    "isolated",
    "status",
    "true_class",
    "isolation_correct",
    "isolation_exact",
    "alarm_grid",
)
_TEXT = ("fault", "kind", "isolated", "status", "true_class")
_BOOL = ("detected", "isolation_correct", "isolation_exact")
# Each residual family's columns, where the engine wrote them (not in results from before
# families existed, nor for a family the model does not support).
_PER_FAMILY = ("score", "alarm", "detected", "delay")
FAMILY_COLUMNS = tuple(f"{c}_{f}" for f in FAMILIES for c in _PER_FAMILY)


def _column_ok(name: str, t) -> bool:
    import pyarrow as pa

    if name in _TEXT:
        return pa.types.is_string(t) or pa.types.is_large_string(t)
    if name in _BOOL or name.startswith("detected_"):
        return pa.types.is_boolean(t)
    if name == "alarm_grid":
        return pa.types.is_list(t) and pa.types.is_floating(t.value_type)
    return pa.types.is_floating(t)


def _check_table_file(path: Path) -> int:
    """The row count of a results parquet file with every summary column of the right type;
    else a one-line error naming the file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        f = pq.ParquetFile(path)
        schema, rows = f.schema_arrow, f.metadata.num_rows
    except (pa.ArrowException, OSError) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JfdiInputError(f"{path}: unreadable or corrupted parquet file ({why})") from None
    for c in SUMMARY_COLUMNS:
        if c not in schema.names or not _column_ok(c, schema.field(c).type):
            raise JfdiInputError(f"{path}: corrupted (column {c!r} missing or of the wrong type)")
    for c in FAMILY_COLUMNS:
        if c in schema.names and not _column_ok(c, schema.field(c).type):
            raise JfdiInputError(f"{path}: corrupted (column {c!r} of the wrong type)")
    return rows


def _common_columns(out: Path, files: list[Path]) -> set[str]:
    """The column names every results file holds (the chunks, else scenarios.parquet)."""
    import pyarrow.parquet as pq

    paths = files or [out / "scenarios.parquet"]
    return set.intersection(*(set(pq.ParquetFile(f).schema_arrow.names) for f in paths))


def _family_columns(have: set[str]) -> list[str]:
    """The family columns of the results (a family's score without its other columns is not
    read)."""
    return [
        f"{c}_{f}"
        for f in FAMILIES
        if all(f"{c}_{f}" in have for c in _PER_FAMILY)
        for c in _PER_FAMILY
    ]


def _estimate_columns(have: set[str]) -> list[str]:
    """The identification's columns (and what its summary counts failed fits by) where the
    results hold them (``[identify]`` enabled)."""
    from .._study.identify import COLUMNS

    if not set(COLUMNS) <= have:
        return []
    return list(COLUMNS) + [c for c in ("target", "early_alarm") if c in have]


def _checked_chunks(out: Path, expected: int | None) -> tuple[list[Path], int]:
    """The chunk files by number, each verified (whole, checksum, schema) and holding
    scenarios after the previous one's (an unfinished run may have gaps), within the study's
    ``expected`` count; a bad one is a one-line error naming it. Returns them and their
    total row count."""
    from .._study.store import ChunkError, chunk_files, verify_chunk

    files = chunk_files(out / "chunks")
    end = total = 0
    for f in files:
        try:
            first, rows = verify_chunk(f)
        except ChunkError as e:
            raise JfdiInputError(
                f"{f}: {e}; `jfdi run` on {out} recomputes it (or remove it)"
            ) from None
        if first < end or (expected is not None and first + rows > expected):
            raise JfdiInputError(
                f"{f}: holds scenarios {first}..{first + rows - 1}, which overlap another "
                f"chunk or lie outside the study; remove it and resume with `jfdi run`"
            )
        _check_table_file(f)
        end, total = first + rows, total + rows
    return files, total


def _read(path: Path, columns=None):
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JfdiInputError(f"{path}: unreadable or corrupted parquet file ({why})") from None


def _results_table(out: Path, columns=None, files=None):
    """All results as one Arrow table (chunks hold consecutive scenarios, by chunk number;
    ``files``: the already checked chunk files)."""
    import pyarrow as pa

    if files is None:
        files, _ = _checked_chunks(out, None)
    if not files:
        path = out / "scenarios.parquet"
        if path.exists():
            _check_table_file(path)
            return _read(path, columns)
        raise JfdiInputError(f"{out}: no study results here")
    return pa.concat_tables([_read(f, columns) for f in files])


def load_results(out):
    """All finished results of a results folder as one pandas DataFrame, by scenario."""
    return _results_table(Path(out)).to_pandas()


def _write_parquet(path: Path, files: list[Path]) -> None:
    """The chunk files as one parquet file, written atomically and a chunk at a time (the
    whole table is never in memory)."""
    import pyarrow.parquet as pq

    with atomic_file(path) as tmp:
        writer = None
        try:
            for f in files:
                t = _read(f)
                if writer is None:
                    writer = pq.ParquetWriter(tmp, t.schema)
                writer.write_table(t, row_group_size=1 << 16)
        finally:
            if writer is not None:
                writer.close()


def _frame_and_grid(holder: list):
    """The per-scenario columns as a compact DataFrame (strings as categoricals) and the
    threshold-grid crossing times as a float32 (scenario, grid) array, without Python objects
    per row, so that a large study stays small in memory. ``holder`` is a one-element list holding
    the Arrow table, handed over so that the conversion can free it as it goes."""
    table = holder.pop()
    n = table.num_rows
    if "alarm_grid" in table.column_names:
        col = table.column("alarm_grid").combine_chunks()
        flat = col.flatten().to_numpy(zero_copy_only=False)
        grid = flat.reshape(n, -1) if n else np.zeros((0, 0), np.float32)
        table = table.drop_columns(["alarm_grid"])
        del col, flat
    else:
        grid = np.zeros((n, 0), np.float32)
    return table.to_pandas(strings_to_categorical=True, self_destruct=True, split_blocks=True), grid


def _spec(out: Path, model, check_model: bool) -> int | None:
    """The study's scenario count from spec.json (None without one), after checking, where
    ``check_model``, that the model still has the content the results were made with."""
    spec_path = out / "spec.json"
    if not spec_path.exists():
        return None
    spec = read_json(spec_path)
    expected, digest = spec.get("scenarios"), spec.get("model_sha256")
    if not (isinstance(expected, int) and not isinstance(expected, bool) and expected > 0):
        raise JfdiInputError(f"{spec_path}: corrupted ('scenarios' is not a positive integer)")
    if digest is not None and not isinstance(digest, str):
        raise JfdiInputError(f"{spec_path}: corrupted ('model_sha256' is not a string)")
    if check_model and digest is not None:  # (folders of older versions may have none)
        from .._study.store import model_digest

        if digest != model_digest(model):
            raise JfdiInputError(
                f"{out}: the model {spec.get('model', '?')!r} changed since these results were "
                f"made (its content does not match spec.json's model_sha256); restore it, or "
                f"run the study again into another folder"
            )
    return expected


def report(out, *, study=None, model=None, log=print, lock: bool = True, worker=None) -> dict:
    """Rebuild ``scenarios.parquet``, ``summary.json`` and ``figures/`` of a results folder.
    ``lock``: hold the folder's lock meanwhile (``run_study`` already holds it); ``worker``:
    a started figure helper (:func:`~.figures.study_figures`), finished by the caller."""
    out = Path(out)
    if not out.is_dir():
        raise JfdiInputError(f"{out}: no such results folder")
    writable_folder(out)
    if not lock:
        return _report(out, study, model, log, worker)
    with Lock(out / ".lock"):
        for d in (out, out / "figures"):
            remove_stale_temporaries(d)  # of a killed report (no live writer: the lock)
        return _report(out, study, model, log, worker)


def _report(out: Path, study, model, log, worker=None) -> dict:
    from .._bondgraph.library import load_model
    from .._bondgraph.signatures import isolation_table
    from .._study.spec import Study

    if study is None:
        if not (out / "study.toml").exists():
            raise JfdiInputError(f"{out}: no study.toml here (not a jfdi results folder)")
        study = Study.from_file(out / "study.toml")
    check_model = model is None
    if model is None:
        model = load_model(study.model)
    expected = _spec(out, model, check_model)
    files, rows = _checked_chunks(out, expected)
    if not files:
        if not (out / "scenarios.parquet").exists():
            raise JfdiInputError(f"{out}: no study results here")
        rows = _check_table_file(out / "scenarios.parquet")
    if expected and rows < expected:
        log(
            f"warning: {out} holds {rows} of {expected} scenarios (an "
            f"unfinished run; `jfdi run` on it resumes)"
        )
    if files:
        _write_parquet(out / "scenarios.parquet", files)
    columns = list(SUMMARY_COLUMNS) + (["target", "mode"] if study.channel_targets else [])
    have = _common_columns(out, files)
    columns += _family_columns(have) + _estimate_columns(have)
    results = _results_table(out, columns=columns, files=files)
    holder = [results]
    del results
    df, grid = _frame_and_grid(holder)
    table = isolation_table(model)
    resolved = read_json(out / "resolved.json") if (out / "resolved.json").exists() else {}
    s = summarize(df, study, model, table, grid, resolved)
    atomic_write_text(out / "summary.json", json.dumps(s, indent=2))
    from .figures import study_figures

    study_figures(out / "figures", df, s, study, model, worker)
    if resolved.get("tail"):
        from .tail import tail_figure

        tail_figure(out / "figures" / "tail.png", s, resolved)
    _print_table(s, log)
    return s


def _print_table(s, log):
    def f(v, fmt="{:.4f}"):
        return "n/a" if v is None else fmt.format(v)

    # Joules for R_d's own threshold; a normalised or combined rule's has no unit.
    threshold_label = "threshold (J)" if s["score"].endswith("(J)") else "threshold"

    rows = [
        ("scenarios (failed)", f"{s['scenarios']} ({s['failed']})"),
        ("healthy / faulty", f"{s['healthy']} / {s['faulty']}"),
        ("ROC AUC", f(s["roc_auc"])),
        (threshold_label, f(s["threshold"], "{:.4g}")),
        (
            "false-alarm rate",
            f(s["false_alarm_rate"]) + " [" + ", ".join(f(v) for v in s["false_alarm_ci95"]) + "]",
        ),
        (
            "detection rate",
            f(s["detection_rate"]) + " [" + ", ".join(f(v) for v in s["detection_ci95"]) + "]",
        ),
        ("isolation accuracy", f(s["isolation_accuracy"])),
        ("exact-class rate", f(s["exact_class_rate"])),
        ("delay median / p90 (s)", f(s["delay"]["median"]) + " / " + f(s["delay"]["p90"])),
    ]
    for name, fam in s.get("families", {}).items():
        rows.append(
            (
                f"{name} ({fam['statistic']}): AUC / FA / DR",
                " / ".join(f(fam[k]) for k in ("roc_auc", "false_alarm_rate", "detection_rate")),
            )
        )
    ident = s.get("identification")
    if ident:
        rows.append(
            (
                "identified: n / coverage / median |rel. error|",
                f"{ident['identified']} / {f(ident['coverage'])} / "
                + f(ident["median_abs_rel_error"], "{:.2e}"),
            )
        )
    w = max(len(r[0]) for r in rows)
    log("")
    for k, v in rows:
        log(f"  {k:<{w}}  {v}")
