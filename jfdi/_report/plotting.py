"""Matplotlib for the report's figures: the headless backend unless a program chose one, and
PNGs written atomically."""

from __future__ import annotations

import io

from .._io import atomic_write_bytes


def _plt():
    import os
    import sys

    import matplotlib

    # Headless by default (the CLI, servers). A program that imported pyplot first, chose a
    # backend (MPLBACKEND), or runs in a Jupyter kernel keeps its own: a notebook that runs
    # a study before importing pyplot still shows its figures inline. Study figures are saved
    # and closed either way.
    chosen = "matplotlib.pyplot" in sys.modules or os.environ.get("MPLBACKEND")
    if not chosen and "ipykernel" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> None:
    buf = io.BytesIO()
    # A figure laid out by its layout engine (constrained) already fits its canvas: the tight
    # bounding box would draw it once more to measure it.
    tight = None if fig.get_layout_engine() is not None else "tight"
    fig.savefig(buf, format="png", dpi=110, bbox_inches=tight)
    _plt().close(fig)
    atomic_write_bytes(path, buf.getvalue())
