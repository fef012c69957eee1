"""The persistent compilation cache: JAX's on-disk store of compiled XLA programs, so that a
second run of the same model and settings loads its programs instead of compiling them.

- **Where:** ``JFDI_CACHE_DIR``; else the user's cache folder by the platform's convention
  (``platformdirs``: ``~/.cache/jfdi/xla`` on Linux, ``~/Library/Caches/jfdi/xla`` on macOS,
  ``%LOCALAPPDATA%\\jfdi\\Cache\\xla`` on Windows). ``JFDI_CACHE_DIR=off`` disables it.
- **What:** every program, however quick its compile (the many small programs of a run add
  up); entries are keyed by JAX on the program, the XLA flags, the backend and the versions,
  so a stale entry is never used, only left for eviction.
- **Bounded:** ``MAX_BYTES``, least recently used first out (JAX's
  ``jax_compilation_cache_max_size``). With a bound, JAX takes a file lock (``filelock``) in
  the folder around each read and write: concurrent runs and Dask workers on one machine
  share it safely (without the bound, JAX writes entries unlocked and not atomically).
- **Never fatal:** a folder that cannot be created or written (read-only, a file in the
  way), or a missing ``filelock``, leaves the cache off, with the reason in
  :func:`status` (and the run's ``manifest.json``). A damaged entry (JAX writes entries in
  place: a process killed while writing one leaves it short) is JAX's warning and a recompile
  of that program in every run until the folder is removed.

:func:`configure` runs before JAX starts (``jfdi.use_cpu_flags``, the ``jfdi`` command):
it sets JAX's environment variables, which JAX reads when it is imported and which child
processes (Dask's local workers) inherit, and JAX's config where JAX is already imported.
"""

from __future__ import annotations

import os
import sys
import uuid
from pathlib import Path

ENV = "JFDI_CACHE_DIR"
OFF = ("off", "0", "false", "no", "none")
MAX_BYTES = 1 << 30  # 1 GiB; a study run stores about 1 MB, a detect run a few MB
_SETTINGS = {  # JAX's option: value (its environment variable is the name upper-cased)
    "jax_persistent_cache_min_compile_time_secs": 0.0,
    "jax_persistent_cache_min_entry_size_bytes": 0,
    "jax_compilation_cache_max_size": MAX_BYTES,
}
_state: dict = {}  # what configure() decided: {"dir": str | None, "reason": str | None}


def default_dir() -> Path:
    """The platform's user cache folder for jfdi's compiled programs."""
    import platformdirs

    return Path(platformdirs.user_cache_dir("jfdi", appauthor=False)) / "xla"


def resolve(environ=None) -> tuple[Path | None, str | None]:
    """``(folder, None)`` where the cache can live, or ``(None, reason)`` where it is off:
    ``JFDI_CACHE_DIR`` (``off`` disables), else :func:`default_dir`; the folder is created
    and a probe file written and removed (with the lock file JAX's bound needs)."""
    environ = os.environ if environ is None else environ
    given = environ.get(ENV, "").strip()
    if given.lower() in OFF:
        return None, f"{ENV}={given}"
    try:
        import filelock  # noqa: F401  (JAX's size bound needs it)
    except ImportError:
        return None, "the filelock package is not installed (the size bound needs it)"
    path = Path(given).expanduser().absolute() if given else default_dir()  # workers: any cwd
    problem = probe(path)
    if problem:
        return None, f"{path}: not writable ({problem}); running without it"
    return path, None


def probe(path: Path) -> str | None:
    """``None`` where ``path`` is (or can be made) a folder this process writes files into,
    else the reason in a few words. The probe file's name is unique to this call, so
    concurrent runs probing one folder do not meet."""
    name = path / f".probe-{os.getpid()}-{uuid.uuid4().hex}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        name.write_bytes(b"")
        name.unlink()
        (path / ".lockfile").touch()  # JAX's file lock; must be creatable
    except OSError as e:
        return e.strerror or type(e).__name__
    return None


def configure(environ=None) -> dict:
    """Turn the cache on in the folder :func:`resolve` gives, or off (with the reason);
    returns :func:`status`. Call before the first compile: JAX opens its cache once per
    process."""
    path, reason = resolve(environ)
    if path is None:
        values = {"jax_enable_compilation_cache": False}
    else:
        values = {"jax_enable_compilation_cache": True, "jax_compilation_cache_dir": str(path)}
        values |= _SETTINGS
    for k, v in values.items():
        os.environ[k.upper()] = str(v).lower() if isinstance(v, bool) else str(v)
    if "jax" in sys.modules:  # already imported: its config read the environment already
        import jax

        for k, v in values.items():
            jax.config.update(k, v)
    _state.update(dir=None if path is None else str(path), reason=reason)
    return status()


def status() -> dict:
    """``{"enabled", "dir", "reason"}``: whether JAX's persistent cache is on (as JAX's
    config says, however it was set), its folder, and why it is off (``None`` when on)."""
    import jax

    on = bool(jax.config.jax_enable_compilation_cache and jax.config.jax_compilation_cache_dir)
    reason = None if on else (_state.get("reason") or "not configured")
    return {
        "enabled": on,
        "dir": str(jax.config.jax_compilation_cache_dir) if on else None,
        "reason": reason,
    }
