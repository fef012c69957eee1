"""Study results → scenarios.parquet, summary.json and figures (no simulation): the report
stage, reading only a results folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .._errors import JfdiInputError
from .._io import atomic_file, atomic_write_text
from .summary import summarize

__all__ = ["load_results", "report", "summarize"]


def _chunk_files(out: Path) -> list[Path]:
    return sorted((out / "chunks").glob("chunk-*.parquet"))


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


def _results_table(out: Path, columns=None):
    """All results as one Arrow table (chunks hold consecutive scenarios, in file order)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = _chunk_files(out)
    if not files:
        if (out / "scenarios.parquet").exists():
            return pq.read_table(out / "scenarios.parquet", columns=columns)
        raise JfdiInputError(f"{out}: no study results here")
    return pa.concat_tables([pq.read_table(f, columns=columns) for f in files])


def _count_rows(out: Path) -> int:
    import pyarrow.parquet as pq

    files = _chunk_files(out) or [out / "scenarios.parquet"]
    return sum(pq.ParquetFile(f).metadata.num_rows for f in files)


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
                t = pq.read_table(f)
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


def report(out, *, study=None, model=None, log=print) -> dict:
    """Rebuild ``scenarios.parquet``, ``summary.json`` and ``figures/`` of a results folder."""
    from .._bondgraph.library import load_model
    from .._bondgraph.signatures import isolation_table
    from .._study.spec import Study

    out = Path(out)
    if not out.is_dir():
        raise JfdiInputError(f"{out}: no such results folder")
    if study is None:
        if not (out / "study.toml").exists():
            raise JfdiInputError(f"{out}: no study.toml here (not a jfdi results folder)")
        study = Study.from_file(out / "study.toml")
    if model is None:
        model = load_model(study.model)
    files = _chunk_files(out)
    if not files and not (out / "scenarios.parquet").exists():
        raise JfdiInputError(f"{out}: no study results here")
    spec_path = out / "spec.json"
    if spec_path.exists():
        expected = json.loads(spec_path.read_text()).get("scenarios")
        rows = _count_rows(out)
        if expected and rows < expected:
            log(
                f"warning: {out} holds {rows} of {expected} scenarios (an "
                f"unfinished run; `jfdi run` on it resumes)"
            )
    if files:
        _write_parquet(out / "scenarios.parquet", files)
    results = _results_table(out, columns=list(SUMMARY_COLUMNS))
    holder = [results]
    del results
    df, grid = _frame_and_grid(holder)
    table = isolation_table(model)
    s = summarize(df, study, model, table, grid)
    atomic_write_text(out / "summary.json", json.dumps(s, indent=2))
    from .figures import study_figures

    study_figures(out / "figures", df, s, study, model)
    _print_table(s, log)
    return s


def _print_table(s, log):
    def f(v, fmt="{:.4f}"):
        return "n/a" if v is None else fmt.format(v)

    rows = [
        ("scenarios (failed)", f"{s['scenarios']} ({s['failed']})"),
        ("healthy / faulty", f"{s['healthy']} / {s['faulty']}"),
        ("ROC AUC", f(s["roc_auc"])),
        ("threshold (J)", f(s["threshold"], "{:.4g}")),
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
    w = max(len(r[0]) for r in rows)
    log("")
    for k, v in rows:
        log(f"  {k:<{w}}  {v}")
