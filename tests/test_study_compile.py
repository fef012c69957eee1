"""One compile per study (jfdi._study.kernel): calibration and the study's chunks, partial
chunks included, share one traced kernel.

Reference: the traces counted by a wrapped kernel (the session's ``failing_run``).
"""

from __future__ import annotations

import json

from helpers import CHUNK

from jfdi._study.kernel import lane_layout


def test_one_trace_per_study(failing_run):
    out, summary, traces = failing_run
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["chunks"] == 3 and manifest["chunk_size"] == CHUNK
    # Calibration (16 + 8) and the study (16 + 16 + 8) share one compiled kernel.
    assert traces == [(lane_layout(CHUNK).size,)]  # one compile, at the padded layout
