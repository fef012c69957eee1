"""Matplotlib for the report's figures: the headless backend unless a program chose one, and
PNGs written atomically."""

from __future__ import annotations

import io

from .._io import atomic_write_bytes


def _plt():
    import sys

    import matplotlib

    # Headless by default (the CLI, servers); a program that imported pyplot first (a notebook
    # with inline figures) keeps its backend: study figures are saved and closed either way.
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    atomic_write_bytes(path, buf.getvalue())
