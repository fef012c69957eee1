"""Programs traced once per model and settings, across processes.

A jitted function is traced (Python runs the model's code through JAX's transformations)
again in every process, even where the persistent compilation cache (:mod:`jfdi._cache`)
then supplies the compiled program: for the identification fit that trace is most of a warm
``jfdi detect``. :func:`persistent` wraps a function the way ``eqx.filter_jit`` does (array
leaves are arguments, every other leaf is static) and keeps each traced program as a
serialized :mod:`jax.export` artifact in the cache folder (``traced/``), named by a digest
of everything the trace depends on:

- the function (module and name) and jfdi's own source files;
- the versions of JAX and of the libraries a trace runs through;
- what changes a trace in JAX's configuration: 64-bit mode, matmul precision, dtype
  promotion, the platform, the device count;
- the arguments: their structure and static values (as text) and each array's shape and
  dtype.

A later process reads the artifact (milliseconds) instead of tracing; JAX's compilation
cache keys the program it lowers to like any other. Every call runs the exported program,
stored or read or only in memory (the cache off), so results do not depend on the cache.

A call whose static values print without identifying them (an object shown by its
address), or with a class from outside jfdi and those libraries among its arguments (a
model written in Python, whose code no digest here covers), is traced as plain
``eqx.filter_jit`` would, and nothing is stored. A damaged or unreadable artifact is traced
again and replaced; a folder that cannot be written only costs the trace.

The artifact holds the serialized program and the output's structure (a pickled skeleton:
the output with its arrays replaced by their indices; it is read only from the cache folder,
whose compiled programs JAX loads the same way).
"""

from __future__ import annotations

import functools
import hashlib
import pickle
import re
from pathlib import Path

from ._memo import Memo

FOLDER = "traced"
LIBRARIES = ("jax", "jaxlib", "equinox", "optimistix", "lineax", "numpy")
# Packages whose classes may appear in a stored call: jfdi (its source names the artifact),
# the standard containers and the annotations package (no code that a trace runs).
_OWN = ("jfdi", "builtins", "collections", "jaxtyping", "typing")
MAX_FILES = 512  # artifacts kept (a few hundred kB each); the oldest go first
MAX_MEMORY = 64  # programs a process keeps in memory, least recently used out
_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_memory = Memo(MAX_MEMORY)


@functools.cache
def _source_digest() -> str:
    """A digest of jfdi's Python source: any change to the code makes new artifacts."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


@functools.cache
def _versions() -> str:
    import importlib.metadata as md

    out = []
    for name in LIBRARIES:
        try:
            out.append(f"{name}={md.version(name)}")
        except md.PackageNotFoundError:
            out.append(f"{name}=-")
    return "|".join(out)


def _environment() -> str:
    import jax

    c = jax.config
    config = (
        f"x64={c.jax_enable_x64}|{c.jax_default_matmul_precision}|"
        f"{c.jax_numpy_dtype_promotion}|{jax.default_backend()}|{jax.device_count()}"
    )
    return f"{_versions()}|{config}"


def _folder() -> Path | None:
    from . import _cache

    status = _cache.status()
    return Path(status["dir"]) / FOLDER if status["enabled"] else None


def _types(tree, out: set) -> set:
    """The node types of a tree structure, recursively."""
    node = tree.node_data()
    if node is not None:
        out.add(node[0])
    for child in tree.children():
        _types(child, out)
    return out


def _known(types) -> bool:
    """Whether every class among ``types`` belongs to jfdi or a library whose version names
    the artifact. A class defined elsewhere (a model written in Python) may trace code that
    no digest here covers (its module's helpers, other modules it imports), so such a call
    is never stored."""
    return all(t.__module__.split(".")[0] in _OWN + LIBRARIES for t in types)


def _key(name: str, dyn_def, stat_def, stat_leaves, leaves) -> str | None:
    """The artifact's name, or ``None`` where a static value's text does not identify it
    or a class among the arguments is not jfdi's or a named library's."""
    static = f"{dyn_def!r}\n{stat_def!r}\n{stat_leaves!r}"
    if _ADDRESS.search(static):
        return None
    types = _types(dyn_def, set()) | _types(stat_def, set()) | {type(v) for v in stat_leaves}
    if not _known(types):
        return None
    arrays = ";".join(f"{a.shape}{a.dtype}{_weak(a)}" for a in leaves)
    text = "\n".join([name, _source_digest(), _environment(), static, arrays])
    return hashlib.sha256(text.encode()).hexdigest()[:40]


def _weak(a) -> bool:
    aval = getattr(a, "aval", None)
    return bool(getattr(aval, "weak_type", getattr(a, "weak_type", False)))


def _read(path: Path):
    """``(exported, output tree)`` stored at ``path``, or ``None``."""
    from jax import export

    try:
        blob, skeleton = pickle.loads(path.read_bytes())
        return export.deserialize(bytearray(blob)), _tree(skeleton)
    except Exception:  # missing, short (a killed writer), or from another JAX: trace again
        return None


def _tree(skeleton):
    """The tree structure of an output stored as a skeleton (its leaves replaced by their
    indices): pickling the structure itself loses equinox's field markers."""
    import jax

    leaves, tree = jax.tree.flatten(skeleton)
    if list(leaves) != list(range(len(leaves))):
        raise ValueError("not a skeleton")
    return tree


def _store(path: Path, blob: bytes, out_tree) -> None:
    """Write a serialized program and its output's structure to ``path``."""
    import jax

    skeleton = jax.tree.unflatten(out_tree, range(out_tree.num_leaves))
    _write(path, pickle.dumps((blob, skeleton)))


def _write(path: Path, blob: bytes) -> None:
    from ._io import atomic_write_bytes

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, blob)
        files = sorted(path.parent.glob("*.jax"), key=lambda p: p.stat().st_mtime)
        for old in files[: max(0, len(files) - MAX_FILES)]:
            old.unlink(missing_ok=True)
    except OSError:
        pass  # read-only or full: this process traced; the next one traces again


def _export(fn, leaves):
    """``(exported program, its serialized bytes or None)`` of ``fn`` at ``leaves``' shapes."""
    import jax
    from jax import export

    specs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=_weak(a)) for a in leaves]
    checks: list = []
    for _ in range(8):  # custom calls (LAPACK) without a stability promise: same JAX reads it
        try:
            exp = export.export(jax.jit(fn), disabled_checks=checks)(*specs)
        except ValueError as e:
            names = set(re.findall(r"custom_call @([A-Za-z0-9_]+)", str(e)))
            if not names:
                raise
            checks += [export.DisabledSafetyCheck.custom_call(n) for n in sorted(names)]
            continue
        # Run what a later process reads: the program after a round trip through its
        # serialized form (the same compiled program, and the same numbers, cold or warm).
        try:
            blob = bytes(exp.serialize())
        except ImportError:  # no flatbuffers: kept in memory only
            return exp, None
        return export.deserialize(bytearray(blob)), blob
    raise RuntimeError(f"could not export {fn!r}")


def persistent(fn):
    """``fn`` jitted like ``eqx.filter_jit``, its traced program kept across processes (see
    the module)."""
    import equinox as eqx

    plain = eqx.filter_jit(fn)
    name = f"{fn.__module__}.{fn.__qualname__}"

    @functools.wraps(fn)
    def call(*args, **kwargs):
        import jax
        import jax.numpy as jnp

        dyn, stat = eqx.partition((args, kwargs), eqx.is_array)
        leaves, dyn_def = jax.tree.flatten(dyn)
        stat_leaves, stat_def = jax.tree.flatten(stat)
        leaves = [a if isinstance(a, jax.core.Tracer) else jnp.asarray(a) for a in leaves]
        key = _key(name, dyn_def, stat_def, stat_leaves, leaves)
        if key is None:
            return plain(*args, **kwargs)
        entry = _memory.get(key)
        if entry is None:
            folder = _folder()
            path = None if folder is None else folder / f"{key}.jax"
            entry = None if path is None else _read(path)
            if entry is None:
                tree = []

                def flat(*arrays):
                    a, k = eqx.combine(jax.tree.unflatten(dyn_def, arrays), stat)
                    out, out_tree = jax.tree.flatten(fn(*a, **k))
                    tree.append(out_tree)
                    return out

                exp, blob = _export(flat, leaves)
                entry = (exp, tree[0])
                if path is not None and blob is not None:
                    _store(path, blob, tree[0])
            exp, out_tree = entry
            entry = (jax.jit(exp.call), out_tree)  # one dispatch path per program
            _memory.put(key, entry)
        run, out_tree = entry
        return jax.tree.unflatten(out_tree, run(*leaves))

    return call


def clear_memory() -> None:
    """Forget this process's artifacts (tests: the next call reads or traces again)."""
    _memory.clear()


__all__ = ["persistent", "clear_memory"]
