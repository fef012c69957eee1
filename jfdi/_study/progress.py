"""Progress of long runs: a bar on a terminal, else one log line per chunk."""

from __future__ import annotations

import sys
import time


def progress_bar(total: int, progress: bool | None):
    """A tqdm bar over ``total`` scenarios, or None (``progress`` None: on a terminal)."""
    if progress is None:
        progress = sys.stderr.isatty()
    if not progress or not total:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="scen", desc="scenarios", smoothing=0.1)


class ChunkProgress:
    """Counts finished scenarios: updates the bar, or logs a line per finished chunk.

    - ``total``: scenarios to run; ``n_chunks``: the study's chunks (for "chunk c/N").
    - ``progress``: bar or not (None: on a terminal); ``log``: where lines go.
    - ``suffix``: a callable giving text appended to each line (e.g. the worker count).
    """

    def __init__(self, total: int, n_chunks: int | None, progress, log, suffix=None):
        self.total, self.n_chunks, self.log, self.suffix = total, n_chunks, log, suffix
        self.bar = progress_bar(total, progress)
        self.done = 0
        self.t0 = time.perf_counter()

    def chunk_done(self, c: int, n: int) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)
            return
        rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
        of = f"/{self.n_chunks}" if self.n_chunks is not None else ""
        extra = f" ({self.suffix()})" if self.suffix is not None else ""
        self.log(
            f"chunk {c + 1}{of}: {self.done}/{self.total} scenarios, {rate:.0f} scenarios/s{extra}"
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
