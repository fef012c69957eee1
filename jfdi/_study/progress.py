"""Progress bars of long runs."""

from __future__ import annotations

import sys


def progress_bar(total: int, progress: bool | None):
    """A tqdm bar over ``total`` scenarios, or None (``progress`` None: on a terminal)."""
    if progress is None:
        progress = sys.stderr.isatty()
    if not progress or not total:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="scen", desc="scenarios", smoothing=0.1)
