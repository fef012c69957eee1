"""What ``jfdi detect`` found and writes: :class:`Detection` (the content of
``detection.json``, the residuals and the figure's series) and its three files
(``residuals.parquet``, ``detection.json``, ``figures/detection.png``), each built in memory
first and then written atomically."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np

from .._errors import JfdiInputError
from .._io import atomic_write_bytes, atomic_write_text, writable_folder
from .._timings import Clock, cache_report

PHASES = ("calibration", "replay", "identification", "report")  # detection.json's timings


@dataclasses.dataclass
class Detection:
    """What :func:`detect` found (the content of ``detection.json``, plus the residuals).

    - ``detected``, ``alarm`` (s, the data's time, ``None`` without an alarm), ``isolated``
      (class label as in a study's ``isolated`` column, ``"unknown"``, or ``None`` without an
      alarm), ``pattern`` (the states whose state residual crossed its threshold).
    - ``families``: per family (``energy``: R_d; ``state``: the state residuals), its
      ``alarm``, ``score`` and ``threshold``.
    - ``estimate``: identified candidates (:class:`~jfdi._identify.recorded.Estimate`),
      ordered by cost; ``identification``: how (window, onsets searched) or why not.
    - ``calibration``: how the thresholds were obtained; ``noise``: σ̂ per channel.
    - ``inputs``: per source, ``"recorded"`` or ``"model"``; ``ignored_columns``.
    - ``residuals``: DataFrame of t, R_d, r_<state>, x_H_<state>, score (running max|R_d|),
      r_max_<state> (running max|r_i|); ``measured``: t and the measured states.
    """

    model: str
    source: str
    detected: bool
    alarm: float | None
    isolated: str | None
    pattern: tuple[str, ...]
    families: dict
    estimate: dict
    identification: dict
    calibration: dict
    noise: dict
    inputs: dict
    ignored_columns: tuple[str, ...]
    settings: dict
    residuals: object = dataclasses.field(repr=False)
    measured: dict = dataclasses.field(repr=False)
    fitted: dict | None = dataclasses.field(default=None, repr=False)
    units: dict = dataclasses.field(default_factory=dict, repr=False)  # state -> its unit

    def to_json(self) -> dict:
        """The ``detection.json`` object (NaN as ``null``)."""
        d = {
            "model": self.model,
            "data": self.source,
            "detected": self.detected,
            "alarm": self.alarm,
            "isolated": self.isolated,
            "pattern": list(self.pattern),
            "families": self.families,
            "estimate": {k: e.to_json() for k, e in self.estimate.items()},
            "estimates": [{"parameter": k, **e.to_json()} for k, e in self.estimate.items()],
            "identification": self.identification,
            "calibration": self.calibration,
            "noise": self.noise,
            "inputs": self.inputs,
            "ignored_columns": list(self.ignored_columns),
            "settings": self.settings,
        }
        return _finite(d)


def _finite(v):
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def check_out(out) -> None:
    """Refuse an output folder that cannot be written (before anything is computed)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise JfdiInputError(f"--out {out}: exists and is not a folder")
    writable_folder(out, "--out")


def write_outputs(det: Detection, out, clock: Clock | None = None) -> None:
    """The three files, each built in memory first and then written atomically;
    ``detection.json`` with the run's ``compilation_cache`` and ``timings`` where a ``clock``
    timed it (see ``jfdi._timings``)."""
    from .._report.detection import detection_png

    out = Path(out)
    with contextlib.nullcontext() if clock is None else clock.phase("report"):
        buf = io.BytesIO()
        det.residuals.to_parquet(buf, index=False)
        png = detection_png(det)
    d = det.to_json()
    if clock is not None:
        d["compilation_cache"] = cache_report(clock)
        d["timings"] = clock.timings(PHASES)
    text = json.dumps(d, indent=2, allow_nan=False) + "\n"
    atomic_write_bytes(out / "residuals.parquet", buf.getvalue())
    atomic_write_text(out / "detection.json", text)
    atomic_write_bytes(out / "figures" / "detection.png", png)
