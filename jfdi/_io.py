"""Writing files: atomic writes (a temporary file in the same folder, fsync'd, then renamed
into place, so a crash never leaves a partial file under the final name) and TOML."""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path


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


def atomic_write_bytes(path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


class atomic_file:  # noqa: N801 (used like a function: ``with atomic_file(path) as tmp``)
    """A temporary path in ``path``'s folder for any writer (e.g. a streaming one) to write
    to; on success it is fsync'd and renamed to ``path``, on failure removed."""

    def __init__(self, path):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent
        )
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                with open(self.tmp, "rb+") as fh:
                    os.fsync(fh.fileno())
                os.replace(self.tmp, self.path)
        finally:
            self.tmp.unlink(missing_ok=True)  # gone after the rename; removed on failure
