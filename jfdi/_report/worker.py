"""A second process for the figures a summary alone draws (:data:`~.figures.SUMMARY_FIGURES`):
a command that ends by drawing starts it first, so that its imports overlap the compile, sends
it those figures when the summary is known and draws the others meanwhile. Whatever the helper
did not write (it failed to start, died, erred or ran out of time) is drawn here instead: the
figures are the same bytes either way."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

from .._cache import OFF

ENV = "JFDI_FIGURE_WORKER"  # off (the cache's words): every figure here; on: a helper even so
ON = ("on", "1", "true", "yes")
TIMEOUT_S = 300.0  # for the helper's figures, after this process drew its own


def _wanted() -> bool:
    """A helper when asked for, or by default where it can pay: a spare core, and a program
    that has not imported matplotlib (its styles and backend are then the helper's too)."""
    choice = os.environ.get(ENV, "").strip().lower()
    if choice in OFF:
        return False
    if choice in ON:
        return True
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return cores > 1 and "matplotlib" not in sys.modules and "ipykernel" not in sys.modules


class FigureWorker:
    """The helper process: :meth:`start`, then :meth:`submit` once, then :meth:`finish`;
    :meth:`close` ends it whatever happened."""

    def __init__(self, proc: subprocess.Popen):
        self._proc = proc
        self._job: tuple[dict, dict[str, Path]] | None = None
        self._writer: threading.Thread | None = None

    @classmethod
    def start(cls) -> FigureWorker | None:
        """A started helper, or None where none is wanted (:func:`_wanted`) or none starts."""
        if not _wanted():
            return None
        root = str(Path(__file__).resolve().parents[2])  # this jfdi, whatever sys.path says
        path = os.environ.get("PYTHONPATH")
        env = {
            **os.environ,
            "MPLBACKEND": "Agg",
            "PYTHONPATH": os.pathsep.join([root, path] if path else [root]),
        }
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "jfdi._report.worker"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,  # its failures are redrawn here, with their errors
                env=env,
                text=True,
            )
        except OSError:
            return None
        return cls(proc)

    def submit(self, summary: dict, figures: dict[str, Path]) -> None:
        """Send the figures (name → path) to draw from ``summary``; returns at once."""
        self._job = (summary, figures)
        line = json.dumps(
            {"summary": summary, "figures": [[k, str(p)] for k, p in figures.items()]}
        )
        # From a thread: a summary larger than the pipe's buffer waits until the helper reads
        # it (it may still be starting), and this process draws its own figures meanwhile.
        self._writer = threading.Thread(target=self._write, args=(line + "\n",), daemon=True)
        self._writer.start()

    def _write(self, line: str) -> None:
        try:
            self._proc.stdin.write(line)
            self._proc.stdin.flush()
        except (OSError, ValueError):  # the helper is gone: finish draws them here
            pass

    def finish(self) -> list[Path]:
        """Wait for the helper, draw here what it did not write, and return the paths of the
        submitted figures that exist (the sensitivity grid may have none to draw)."""
        if self._job is None:
            self.close()
            return []
        summary, figures = self._job
        self._job = None
        replies = {}
        deadline = time.monotonic() + TIMEOUT_S
        self._writer.join(TIMEOUT_S)
        if self._writer.is_alive():  # the helper never read its job: end it (the pipe breaks)
            self._proc.kill()
            self._writer.join()
        try:
            out, _ = self._proc.communicate(timeout=max(0.0, deadline - time.monotonic()))
        except (subprocess.TimeoutExpired, OSError, ValueError):
            out = ""
        self.close()
        for line in out.splitlines():
            try:
                reply = json.loads(line)
                replies[reply["figure"]] = reply
            except (ValueError, KeyError, TypeError):
                continue
        return [
            p
            for p in (self._result(n, p, summary, replies.get(n)) for n, p in figures.items())
            if p
        ]

    @staticmethod
    def _result(name: str, path: Path, summary: dict, reply: dict | None) -> Path | None:
        from .figures import SUMMARY_FIGURES
        from .plotting import _plt

        if reply is None or "error" in reply:
            return SUMMARY_FIGURES[name](_plt(), path, _round_trip(summary))
        for message in reply.get("warnings", ()):
            warnings.warn(message, stacklevel=3)
        return path if reply.get("written") else None

    def close(self) -> None:
        """End the helper (at once if it is still running)."""
        if self._proc.poll() is None:
            self._proc.kill()
        try:
            self._proc.communicate(timeout=10)
        except (subprocess.TimeoutExpired, OSError, ValueError):
            pass


def _round_trip(summary: dict) -> dict:
    """The summary as the helper reads it (JSON): the figures are drawn from the same data
    here as there."""
    return json.loads(json.dumps(summary))


def _warm(plt) -> None:
    """Draw one throwaway figure with the parts the study figures use (text, an image, a
    hatch), so that fonts and the renderer are loaded before the first job arrives."""
    import io

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.imshow([[0.0, 1.0]], cmap="viridis")
    ax.bar([0], [1], hatch="///")
    ax.text(0, 0, "0.5\nn=1", fontsize=7)
    ax.set_title("warm")
    fig.savefig(io.BytesIO(), format="png", dpi=20)
    plt.close(fig)


def _serve() -> None:
    """The helper's loop: one JSON job a line on stdin, one JSON reply a figure on stdout."""
    from .figures import SUMMARY_FIGURES
    from .plotting import _plt

    plt = _plt()
    _warm(plt)
    for line in sys.stdin:
        job = json.loads(line)
        for name, path in job["figures"]:
            with warnings.catch_warnings(record=True) as caught:
                try:
                    drawn = SUMMARY_FIGURES[name](plt, Path(path), job["summary"])
                    reply = {"figure": name, "written": drawn is not None}
                except Exception as e:  # redrawn by the command, which reports it
                    reply = {"figure": name, "error": f"{type(e).__name__}: {e}"}
            reply["warnings"] = [str(w.message) for w in caught]
            print(json.dumps(reply), flush=True)


if __name__ == "__main__":
    _serve()
