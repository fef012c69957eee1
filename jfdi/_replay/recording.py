"""Recorded measurements: a table (CSV, Parquet or a pandas DataFrame) with a time column ``t``
and one column per measured channel, as ``jfdi simulate --out F.csv`` writes them: the state
names and the port outputs ``y_<source>`` (a sensed model: its detectors' names); a column
``u_<source>`` gives that source's recorded input. Other columns are ignored (and listed).

Every check happens here, before anything is computed or written: a missing channel, an empty
or non-numeric cell, a non-finite number, a time column that is not strictly increasing or not
uniformly spaced (1e-6 relative) is a one-line :class:`~jfdi._errors.JfdiInputError` naming the
column and the row (data rows counted from 1, the header not counted; for a CSV file also the
line). Nothing heavy is imported at module level (pandas loads when a table is read).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from .._errors import JfdiInputError

SPACING_TOLERANCE = 1e-6  # relative deviation of a sample interval from the mean interval
MIN_SAMPLES = 3
_MISSING = {"", "nan", "NaN", "NAN", "NA", "N/A", "null", "NULL", "None"}


@dataclasses.dataclass(frozen=True)
class Recording:
    """Checked measurements on a uniform grid (arrays sample-last).

    - ``t``: the sample times (s), strictly increasing; ``dt``: their mean spacing.
    - ``states``: (state, sample), in the model's state order; ``outputs``: (source, sample),
      the measured port outputs y in the model's source order.
    - ``inputs``: recorded source inputs by source name (sample,), for the ``u_*`` columns.
    - ``ignored``: the other columns, sorted; ``source``: the data's name in messages.
    - ``readings``: a sensed model's detector readings (detector, sample), the measured
      channels (``states`` and ``outputs`` then have no rows); ``None`` without detectors.
    """

    t: np.ndarray
    dt: float
    states: np.ndarray
    outputs: np.ndarray
    inputs: dict
    ignored: tuple[str, ...]
    source: str
    readings: np.ndarray | None = None

    @property
    def sensed(self) -> bool:
        return self.readings is not None

    @property
    def n_samples(self) -> int:
        return int(self.t.size)

    @property
    def horizon(self) -> float:
        """t_last − t_first: a whole number of ``dt`` by construction."""
        return (self.n_samples - 1) * self.dt

    @property
    def channels(self) -> np.ndarray:
        """(channel, sample): the states, then the port outputs (the order noise σ uses); a
        sensed model's readings."""
        if self.readings is not None:
            return self.readings
        return np.concatenate([self.states, self.outputs], axis=0)


def channel_names(model) -> list[str]:
    """The measured channels' column names: the states, then ``y_<source>``; a sensed
    model's detectors."""
    if model.detector_names:
        return list(model.detector_names)
    return list(model.state_names) + [f"y_{s}" for s in model.input_names]


def _where(source: str, column: str, row: int | None, csv_file: bool) -> str:
    if row is None:
        return f"{source}: column {column!r}"
    line = f" (line {row + 1})" if csv_file else ""
    return f"{source}: column {column!r}, row {row}{line}"


def _numeric(values, column: str, source: str, csv_file: bool) -> np.ndarray:
    """A column as finite float64, or the one-line error naming its first bad cell."""
    import pandas as pd

    s = pd.Series(values)
    if s.dtype == bool or s.dtype == object and any(isinstance(v, bool | np.bool_) for v in s):
        bad = next(i for i, v in enumerate(s) if isinstance(v, bool | np.bool_))
        raise JfdiInputError(
            f"{_where(source, column, bad + 1, csv_file)}: not a number ({s.iloc[bad]!r})"
        )
    if pd.api.types.is_numeric_dtype(s.dtype):
        x = s.to_numpy(dtype=float)
        text = None
    else:
        text = s.astype(object)
        x = pd.to_numeric(
            text.map(lambda v: v.strip() if isinstance(v, str) else v), errors="coerce"
        ).to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        i = int(bad[0])
        raw = None if text is None else text.iloc[i]
        where = _where(source, column, i + 1, csv_file)
        if np.isinf(x[i]):
            shown = raw if raw is not None else x[i]
            raise JfdiInputError(f"{where}: not a finite number ({shown!r})")
        if (
            raw is None
            or raw is pd.NA
            or (isinstance(raw, float) and math.isnan(raw))
            or (isinstance(raw, str) and raw.strip() in _MISSING)
        ):
            raise JfdiInputError(f"{where}: missing value (an empty cell or NaN)")
        raise JfdiInputError(f"{where}: not a number ({raw!r})")
    return x


def _read_csv(path: Path, source: str):
    import pandas as pd

    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            header = next(csv.reader(f), None)
    except UnicodeDecodeError:
        raise JfdiInputError(f"{source}: not a text (CSV) file") from None
    except OSError as e:
        raise JfdiInputError(f"{source}: cannot read ({e.strerror or e})") from None
    if not header:
        raise JfdiInputError(f"{source}: empty file (want a header line with the columns)")
    names = [h.strip() for h in header]
    dup = sorted({h for h in names if names.count(h) > 1})
    if dup:
        raise JfdiInputError(f"{source}: column {dup[0]!r} appears more than once")
    try:
        frame = pd.read_csv(
            path, dtype=str, keep_default_na=False, na_filter=False, encoding="utf-8-sig"
        )
    except (ValueError, pd.errors.ParserError, OSError) as e:
        why = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise JfdiInputError(f"{source}: not a readable CSV file ({why})") from None
    frame.columns = names
    return frame


def _read_parquet(path: Path, source: str):
    import pandas as pd

    try:
        return pd.read_parquet(path)
    except Exception as e:  # pyarrow raises its own types; any failure is a bad file
        why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise JfdiInputError(f"{source}: not a readable Parquet file ({why})") from None


def read_table(data):
    """``(frame, source, csv_file)`` from a path (``.csv``, ``.parquet``/``.pq``) or a
    DataFrame."""
    import pandas as pd

    if isinstance(data, pd.DataFrame):
        frame = data.copy()
        frame.columns = [str(c) for c in frame.columns]
        dup = sorted({c for c in frame.columns if list(frame.columns).count(c) > 1})
        if dup:
            raise JfdiInputError(f"<DataFrame>: column {dup[0]!r} appears more than once")
        return frame.reset_index(drop=True), "<DataFrame>", False
    path = Path(data)
    source = str(path)
    if not path.exists():
        raise JfdiInputError(f"{source}: no such file")
    if path.is_dir():
        raise JfdiInputError(f"{source}: is a folder, not a data file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _read_csv(path, source), source, True
    if suffix in (".parquet", ".pq"):
        return _read_parquet(path, source), source, False
    raise JfdiInputError(
        f"{source}: unknown data format {suffix or '(none)'!r} (want .csv or .parquet)"
    )


def _check_time(t: np.ndarray, source: str, csv_file: bool) -> float:
    """The mean spacing of a strictly increasing, uniformly spaced time column."""
    if t.size < MIN_SAMPLES:
        raise JfdiInputError(f"{source}: needs at least {MIN_SAMPLES} samples (got {t.size})")
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise JfdiInputError(
            f"{_where(source, 't', i + 1, csv_file)}: not strictly increasing "
            f"(t = {float(t[i])!r} after {float(t[i - 1])!r})"
        )
    dt = (t[-1] - t[0]) / (t.size - 1)
    off = np.flatnonzero(np.abs(d - dt) > SPACING_TOLERANCE * dt)
    if off.size:
        i = int(off[0]) + 1
        raise JfdiInputError(
            f"{_where(source, 't', i + 1, csv_file)}: not uniformly spaced (interval "
            f"{float(d[i - 1])!r} against the mean {float(dt)!r}, beyond {SPACING_TOLERANCE:g} "
            "relative)"
        )
    return float(dt)


def read_recording(model, data) -> Recording:
    """The checked :class:`Recording` of ``data`` (path or DataFrame) for ``model``."""
    frame, source, csv_file = read_table(data)
    cols = list(frame.columns)
    if frame.shape[0] == 0:
        raise JfdiInputError(f"{source}: no data rows")
    needed = ["t"] + channel_names(model)
    missing = [c for c in needed if c not in cols]
    if missing:
        raise JfdiInputError(
            f"{source}: no column {missing[0]!r} (model {model.name!r} needs t and the "
            f"measured channels {', '.join(needed[1:])})"
        )
    recorded = [s for s in model.input_names if f"u_{s}" in cols]
    used = set(needed) | {f"u_{s}" for s in recorded}
    values = {c: _numeric(frame[c].to_numpy(), c, source, csv_file) for c in needed}
    inputs = {s: _numeric(frame[f"u_{s}"].to_numpy(), f"u_{s}", source, csv_file) for s in recorded}
    t = values["t"]
    dt = _check_time(t, source, csv_file)
    chans = channel_names(model)
    if model.detector_names:
        readings = np.stack([values[c] for c in chans])
        empty = np.zeros((0, t.size))
        ignored = tuple(sorted(c for c in cols if c not in used))
        return Recording(t, dt, empty, empty, inputs, ignored, source, readings)
    n = model.n_states
    states = np.stack([values[c] for c in chans[:n]]) if n else np.zeros((0, t.size))
    outputs = np.stack([values[c] for c in chans[n:]]) if chans[n:] else np.zeros((0, t.size))
    ignored = tuple(sorted(c for c in cols if c not in used))
    return Recording(t, dt, states, outputs, inputs, ignored, source)
