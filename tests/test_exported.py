"""Traced programs kept across processes (jfdi/_exported.py): a stored program is read, not
traced again, and gives the plain jit's numbers bit for bit; what changes a trace changes its
name; an unreadable artifact is traced again; static values printed by address are never
stored; the cache off keeps programs in memory only."""

import pickle

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from jfdi import _exported


class Box(eqx.Module):
    a: jnp.ndarray
    scale: float = eqx.field(static=True)


class Pair(eqx.Module):
    total: jnp.ndarray
    rows: list


TRACES = []


def _body(box: Box, x, n: int):
    TRACES.append(n)  # runs once per trace
    y = x
    for _ in range(n):
        y = jnp.sin(y) * box.scale + box.a
    return Pair(jnp.sum(y), [y, {"twice": 2 * y}])


@pytest.fixture
def own(monkeypatch):
    """This file's classes stand in for jfdi's (a foreign class is never stored: last test)."""
    monkeypatch.setattr(_exported, "_OWN", (*_exported._OWN, __name__.split(".")[0]))


@pytest.fixture
def folder(tmp_path, monkeypatch, own):
    monkeypatch.setattr(_exported, "_folder", lambda: tmp_path)
    _exported.clear_memory()
    TRACES.clear()
    yield tmp_path
    _exported.clear_memory()


def _same(a, b):
    import jax

    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.asarray(u).tobytes() == np.asarray(v).tobytes() for u, v in zip(la, lb, strict=True)
    )


def test_stored_program_is_read_not_traced(folder):
    f = _exported.persistent(_body)
    box, x = Box(jnp.arange(3.0), 0.5), jnp.linspace(0, 1, 3)
    first = f(box, x, 3)
    assert TRACES == [3] and len(list(folder.glob("*.jax"))) == 1
    _exported.clear_memory()  # a new process: only the folder is left
    again = f(box, x, 3)
    assert TRACES == [3]  # read from the folder
    assert isinstance(again, Pair) and isinstance(again.rows[1], dict)
    assert _same(first, again)
    assert _same(first, eqx.filter_jit(_body)(box, x, 3))  # the plain jit's numbers


def test_what_changes_a_trace_changes_its_name(folder):
    f = _exported.persistent(_body)
    x = jnp.linspace(0, 1, 3)
    f(Box(jnp.zeros(3), 0.5), x, 2)
    f(Box(jnp.zeros(3), 0.25), x, 2)  # a static field
    f(Box(jnp.zeros(3), 0.5), x, 3)  # a static argument
    f(Box(jnp.zeros(4), 0.5), jnp.zeros(4), 2)  # a shape
    f(Box(jnp.zeros(3, jnp.float32), 0.5), x.astype(jnp.float32), 2)  # a dtype
    assert len(TRACES) == 5 and len(list(folder.glob("*.jax"))) == 5
    f(Box(jnp.ones(3), 0.5), 2 * x, 2)  # new values only: the first program
    assert len(TRACES) == 5


def test_damaged_artifact_is_traced_again(folder):
    f = _exported.persistent(_body)
    box, x = Box(jnp.arange(3.0), 0.5), jnp.ones(3)
    want = f(box, x, 2)
    (path,) = folder.glob("*.jax")
    path.write_bytes(path.read_bytes()[:100])  # a killed writer's short file
    _exported.clear_memory()
    assert _same(f(box, x, 2), want) and TRACES == [2, 2]
    assert pickle.loads(path.read_bytes())  # replaced by a whole one


def test_address_printed_static_is_not_stored(folder):
    class Opaque:  # equal to itself only; prints as <... object at 0x...>
        pass

    class Holder(eqx.Module):
        a: jnp.ndarray
        tag: object = eqx.field(static=True)

    def g(h, x):
        return {"y": h.a + x}

    out = _exported.persistent(g)(Holder(jnp.ones(2), Opaque()), jnp.ones(2))
    assert np.asarray(out["y"]).tolist() == [2.0, 2.0]
    assert not list(folder.glob("*.jax"))


def test_cache_off_keeps_programs_in_memory(monkeypatch, own):
    monkeypatch.setattr(_exported, "_folder", lambda: None)
    _exported.clear_memory()
    TRACES.clear()
    f = _exported.persistent(_body)
    box, x = Box(jnp.arange(3.0), 0.5), jnp.ones(3)
    a, b = f(box, x, 2), f(box, x, 2)
    assert TRACES == [2] and _same(a, b)
    _exported.clear_memory()


def test_unwritable_folder_costs_only_the_trace(monkeypatch, tmp_path, own):
    blocked = tmp_path / "file"
    blocked.write_text("")
    monkeypatch.setattr(_exported, "_folder", lambda: blocked / "traced")  # under a file
    _exported.clear_memory()
    TRACES.clear()
    f = _exported.persistent(_body)
    assert float(f(Box(jnp.ones(2), 1.0), jnp.ones(2), 1).total) == pytest.approx(
        2 * (np.sin(1.0) + 1.0)
    )
    assert TRACES == [1] and blocked.read_text() == ""  # traced; the file in the way kept
    f(Box(jnp.ones(2), 1.0), 2 * jnp.ones(2), 1)  # kept in memory: not traced again
    assert TRACES == [1]
    _exported.clear_memory()


def test_a_class_from_outside_jfdi_is_never_stored(tmp_path, monkeypatch):
    """A class defined outside jfdi and the named libraries (a model written in Python) may
    trace code no digest covers: the call is the plain jit's, with nothing stored."""
    monkeypatch.setattr(_exported, "_folder", lambda: tmp_path)
    _exported.clear_memory()

    def g(m, x):
        return {"y": m.a * x}

    out = _exported.persistent(g)(Box(2 * jnp.ones(2), 1.0), jnp.ones(2))
    assert np.asarray(out["y"]).tolist() == [2.0, 2.0]
    assert not list(tmp_path.glob("*.jax"))
    _exported.clear_memory()
