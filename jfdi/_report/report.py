"""Study results → scenarios.parquet, summary.json and figures (no simulation)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .._errors import JfdiInputError
from .._io import atomic_write_text
from .._stats.metrics import confusion, rate, roc_auc, roc_curve, threshold_for_far


def _chunk_files(out: Path) -> list[Path]:
    return sorted((out / "chunks").glob("chunk-*.parquet"))


# What the summary and the figures read (the per-state maxima, energies and raw alarm times
# stay in the parquet): a million-scenario report holds a third of the table.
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
    import os
    import tempfile

    import pyarrow.parquet as pq

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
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
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _frame_and_grid(holder: list):
    """The per-scenario columns as a compact DataFrame (strings as categoricals) and the
    threshold-grid crossing times as a float32 (scenario, grid) array, without Python objects
    per row: a million-scenario study stays small. ``holder`` is a one-element list holding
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


def _clean(v):
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_clean(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _magnitude_bins(mag: np.ndarray, n: int = 6) -> tuple[np.ndarray, list[str]]:
    a = np.abs(mag)
    vals = np.unique(a[a > 0])
    if vals.size <= n:
        edges = None
        idx = np.searchsorted(vals, a)
        return np.where(a > 0, idx, -1), [f"{v:.3g}" for v in vals]
    edges = np.quantile(a[a > 0], np.linspace(0, 1, n + 1))
    idx = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, n - 1)
    return np.where(a > 0, idx, -1), [f"{edges[i]:.3g}–{edges[i + 1]:.3g}" for i in range(n)]


def summarize(df, study, model, table, grid=None) -> dict:
    """The summary dict of a study's per-scenario results (``grid``: the alarm-grid crossing
    times as a (scenario, grid) array; default: from ``df["alarm_grid"]``)."""
    grid_times = grid
    ok = (df["status"] == "ok").to_numpy()
    faulty = (df["fault"] != "none").to_numpy()
    score = df["score"].to_numpy(float)
    det = df["detected"].to_numpy(bool)
    pos, neg = score[ok & faulty], score[ok & ~faulty]
    fpr, tpr, thr = roc_curve(pos, neg)
    if fpr.size > 400:  # keep the JSON readable; the parquet has every score
        keep = np.unique(np.r_[np.linspace(0, fpr.size - 1, 400).astype(int), fpr.size - 1])
        fpr, tpr, thr = fpr[keep], tpr[keep], thr[keep]
    s: dict = {
        "study": study.name,
        "model": model.name,
        "scenarios": int(len(df)),
        "failed": int((~ok).sum()),
        "healthy": int((ok & ~faulty).sum()),
        "faulty": int((ok & faulty).sum()),
        "score": "max over the horizon of |R_d(t)| (J)",
        "roc_auc": roc_auc(pos, neg),
        "roc": {"fpr": fpr, "tpr": tpr, "thresholds": thr},
        "threshold": float(study.threshold),
        "target_false_alarm": study.target_false_alarm,
    }
    fa = rate(det[ok & ~faulty])
    dr = rate(det[ok & faulty])
    s["false_alarm_rate"], s["false_alarm_ci95"] = fa["rate"], fa["ci95"]
    s["detection_rate"], s["detection_ci95"] = dr["rate"], dr["ci95"]
    s["missed_detection_rate"] = 1 - dr["rate"] if dr["n"] else math.nan
    # Isolation: over detected faulty scenarios (the logic only runs after an alarm).
    dmask = ok & faulty & det
    corr = df["isolation_correct"].to_numpy(bool)
    exact = df["isolation_exact"].to_numpy(bool)
    ia, ex = rate(corr[dmask]), rate(exact[dmask])
    s["isolation_accuracy"], s["isolation_accuracy_ci95"] = ia["rate"], ia["ci95"]
    s["exact_class_rate"], s["exact_class_ci95"] = ex["rate"], ex["ci95"]
    labels = sorted("|".join(sorted(c)) for c in table.classes) + ["unknown", "none"]
    true = np.where(faulty, df["true_class"].to_numpy(object), "none")[ok]
    pred = np.where(det, df["isolated"].to_numpy(object), "none")[ok]
    s["confusion"] = {
        "labels": labels,
        "matrix": confusion(true, pred, labels, labels),
        "rows": "true class (none: healthy)",
        "columns": "isolated class",
    }
    params = list(model.parameter_names)
    true_p = df["fault"].to_numpy(object)[ok]
    s["confusion_by_parameter"] = {
        "rows": params + ["none"],
        "columns": labels,
        "matrix": confusion(true_p, pred, params + ["none"], labels),
    }
    d = df["delay"].to_numpy(float)[ok & faulty & det]
    d = d[np.isfinite(d)]
    # An alarm before the onset is a false alarm inside a faulty run: counted, not a delay.
    s["early_alarms"] = int((d < 0).sum())
    d = d[d >= 0]
    s["delay"] = {
        "n": int(d.size),
        "median": float(np.median(d)) if d.size else None,
        "p90": float(np.quantile(d, 0.9)) if d.size else None,
        "mean": float(d.mean()) if d.size else None,
    }

    def by(col, values=None, key=str):
        out = {}
        col_v = df[col].to_numpy()
        for v in sorted(set(col_v[ok & faulty])) if values is None else values:
            m = ok & faulty & (col_v == v)
            out[key(v)] = {
                "n": int(m.sum()),
                "auc": roc_auc(score[m], neg),
                "detection_rate": rate(det[m])["rate"],
            }
        return out

    s["by_fault"] = by("fault")
    s["by_kind"] = by("kind")
    noise = df["noise"].to_numpy(float)
    s["by_noise"] = {}
    for v in sorted(set(noise[ok])):
        m, h = ok & faulty & (noise == v), ok & ~faulty & (noise == v)
        s["by_noise"][f"{v:g}"] = {
            "n": int(m.sum()),
            "auc": roc_auc(score[m], score[h]),
            "detection_rate": rate(det[m])["rate"],
            "false_alarm_rate": rate(det[h])["rate"],
            "healthy_score_median": float(np.median(score[h])) if h.any() else None,
        }
    mb, mlabels = _magnitude_bins(df["magnitude"].to_numpy(float))
    s["by_magnitude"] = {}
    for i, lab in enumerate(mlabels):
        m = ok & faulty & (mb == i)
        s["by_magnitude"][lab] = {
            "n": int(m.sum()),
            "auc": roc_auc(score[m], neg),
            "detection_rate": rate(det[m])["rate"],
        }
    # Sensitivity: detection probability over |magnitude| bin × noise level, and the
    # smallest |magnitude| bin detected in ≥ 90 % of cases per parameter.
    levels = sorted(set(noise[ok]))
    grid = np.full((len(mlabels), len(levels)), np.nan)
    for i in range(len(mlabels)):
        for j, v in enumerate(levels):
            m = ok & faulty & (mb == i) & (noise == v)
            if m.any():
                grid[i, j] = det[m].mean()
    s["sensitivity"] = {"magnitude_bins": mlabels, "noise": levels, "detection": grid}
    mdf = {}
    fault = df["fault"].to_numpy(object)
    for p in params:
        best = None
        for i, lab in enumerate(mlabels):
            m = ok & (fault == p) & (mb == i)
            if m.sum() >= 5 and det[m].mean() >= 0.9:
                best = lab
                break
        mdf[p] = best
    s["minimum_detectable_magnitude"] = mdf
    # Threshold sweep from the stored first-crossing times (no re-simulation).
    from .._detect.grid import grid_factors

    if grid_times is not None:
        grid_t = np.asarray(grid_times)
    else:
        grid_t = np.stack(df["alarm_grid"].to_numpy()) if len(df) else np.zeros((0, 0))
    factors = grid_factors(grid_t.shape[1]) if grid_t.size else np.zeros(0)
    sweep = []
    onset = df["onset"].to_numpy(float)
    for g, f in enumerate(factors):
        crossed = ok & ~np.isnan(grid_t[:, g])
        dl = (grid_t[:, g] - onset)[crossed & faulty]
        dl = dl[dl >= 0]  # early alarms are false alarms, not delays (as in "delay" above)
        sweep.append(
            {
                "threshold": float(study.threshold * f),
                "false_alarm_rate": rate(crossed[ok & ~faulty])["rate"],
                "detection_rate": rate(crossed[ok & faulty])["rate"],
                "median_delay": float(np.median(dl)) if dl.size else None,
            }
        )
    s["sweep"] = sweep
    s["threshold_at_target_far"] = (
        threshold_for_far(neg, study.target_false_alarm) if neg.size else None
    )
    return _clean(s)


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
