"""Writing files: atomic writes (a temporary file in the same folder, fsync'd, then renamed
into place, so a crash never leaves a partial file under the final name, with the mode the
umask gives), the results folder's lock, stale temporary files, and TOML. A file that cannot
be written is a one-line :class:`JfdiInputError` naming it."""

from __future__ import annotations

import json
import math
import os
import tempfile
import tomllib
from pathlib import Path

from ._errors import JfdiInputError

TMP_SUFFIX = ".tmp"


def read_toml(path, what: str, error=JfdiInputError) -> dict:
    """A TOML file's contents; a missing, unreadable or malformed file is a one-line
    ``error`` naming it (``what``: "model", "study", "candidates")."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{path}: cannot read {what} file ({e})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: malformed TOML: {e}") from None


def to_toml(d: dict) -> str:
    """``d`` as TOML text (with ``tomli-w``). NaN and infinities are refused (``ValueError``):
    a written study or model must read back as the same, valid, input."""

    def check(v, where):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"TOML writer: {where} is {v} (non-finite values are never written)")
        if isinstance(v, dict):
            for k, x in v.items():
                check(x, f"{where}.{k}" if where else str(k))
        elif isinstance(v, list | tuple):
            for i, x in enumerate(v):
                check(x, f"{where}[{i}]")

    check(d, "")
    import tomli_w

    return tomli_w.dumps(d)


def umask() -> int:
    """The process's umask (read from /proc where there is one: setting it to read it back
    is not thread-safe)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def os_problem(e: OSError) -> str:
    """An OSError's reason in a few words (``Permission denied``, ``Not a directory``)."""
    return e.strerror or type(e).__name__


def writable_folder(path, what: str = "") -> None:
    """Refuse (one-line error) a ``path`` that cannot be made a folder jfdi writes into: an
    existing non-folder, a file among its parents, or a read-only nearest existing folder."""
    path = Path(path)
    label = f"{what} {path}" if what else str(path)
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        if probe == path:
            raise JfdiInputError(f"{label}: exists and is not a folder")
        raise JfdiInputError(f"{label}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise JfdiInputError(f"{label}: {probe} is not writable")


class atomic_file:  # noqa: N801 (used like a function: ``with atomic_file(path) as tmp``)
    """A temporary path ``.NAME.XXXX.tmp`` in ``path``'s folder for any writer (e.g. a
    streaming one) to write to; on success it is fsync'd and renamed to ``path``, on failure
    removed. The file gets the mode a plain ``open`` would (0666 less the umask), not
    ``mkstemp``'s 0600. An OSError (a read-only folder, a full disk) is a one-line
    :class:`JfdiInputError` naming ``path``."""

    def __init__(self, path):
        self.path = Path(path)
        self.tmp = None

    def __enter__(self) -> Path:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(
                prefix=f".{self.path.name}.", suffix=TMP_SUFFIX, dir=self.path.parent
            )
            self.tmp = Path(tmp)
            try:
                os.fchmod(fd, 0o666 & ~umask())
            finally:
                os.close(fd)
        except OSError as e:
            raise JfdiInputError(f"{self.path}: cannot write ({os_problem(e)})") from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        problem = exc if isinstance(exc, OSError) else None
        try:
            if exc_type is None:
                with open(self.tmp, "rb+") as fh:
                    os.fsync(fh.fileno())
                os.replace(self.tmp, self.path)
        except OSError as e:
            problem = e
        finally:
            self.tmp.unlink(missing_ok=True)  # gone after the rename; removed on failure
        if problem is not None:
            raise JfdiInputError(f"{self.path}: cannot write ({os_problem(problem)})") from None


def read_json(path) -> dict:
    """A JSON object jfdi wrote (spec.json, resolved.json), or a one-line error naming it."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JfdiInputError(f"{path}: unreadable or corrupted ({why})") from None
    if not isinstance(d, dict):
        raise JfdiInputError(f"{path}: corrupted (not a JSON object)")
    return d


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:class:`atomic_file`)."""
    with atomic_file(path) as tmp, open(tmp, "wb") as f:
        f.write(data)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def remove_stale_temporaries(folder) -> list[Path]:
    """Remove the temporary files (``.*.tmp``) that killed writers left in ``folder``; only
    for a caller holding the folder's :class:`Lock` (no live writer then). Returns them."""
    gone = []
    for p in Path(folder).glob(f".*{TMP_SUFFIX}"):
        if p.is_file():
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


class Lock:
    """An exclusive ``flock`` on ``path`` (DIR/.lock) held while a run writes DIR: released
    by the kernel when the process ends however it ends, so a crashed run never blocks the
    next one. Holding it, a run may clean up after dead ones."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.fd = None

    def __enter__(self):
        import fcntl

        try:
            fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o666)
        except OSError as e:
            raise JfdiInputError(f"{self.path.parent}: cannot write ({os_problem(e)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            other = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise JfdiInputError(
                f"{self.path.parent}: another jfdi run (pid {other}) is writing here"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self.fd = fd
        return self

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)
        os.close(self.fd)
