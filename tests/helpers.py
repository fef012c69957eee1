"""Shared test helpers (imported by the test modules; ``conftest.py`` puts this folder on the
path the usual pytest way)."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import numpy as np
import tomli_w


def tree_allclose(x, y, rtol: float = 1e-10, atol: float = 1e-12) -> bool:
    """Same PyTree structure and every pair of leaves allclose (shapes must match)."""
    xs, xt = jax.tree.flatten(x)
    ys, yt = jax.tree.flatten(y)
    if xt != yt:
        return False
    for a, b in zip(xs, ys, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or not np.allclose(a, b, rtol=rtol, atol=atol):
            return False
    return True


def to_toml(data: dict) -> str:
    """A model-file dict (``name``, ``description``, ``bonds``, ``elements``) as TOML text
    (NaN and infinities included: bad-input tests write them on purpose)."""
    return tomli_w.dumps(data)


def bond_graph_data(bg) -> dict:
    """A :class:`jfdi.BondGraph` built in Python, as a model-file dict (for ``note()`` and for
    reproducing a failing generated graph as a file)."""
    elements = {}
    for e in bg.elements.values():
        spec: dict = {"type": e.type}
        if e.signal is not None:
            spec["value"] = e.signal.value
        elif e.value is not None:
            spec["value"] = e.value
        if e.state is not None and e.state != e.name:
            spec["state"] = e.state
        if e.modulated_by is not None:
            spec["modulated_by"] = e.modulated_by
        elements[e.name] = spec
    return {
        "name": bg.name,
        "bonds": [[b.source, b.target] for b in bg.bonds],
        "elements": elements,
    }


CLI_ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}


def run_cli(*args: str, timeout: float = 300):
    """``jfdi ARGS`` in a fresh interpreter (exit code and output as a user sees them)."""
    return subprocess.run(
        [sys.executable, "-m", "jfdi._cli", *map(str, args)],
        capture_output=True,
        text=True,
        env=CLI_ENV,
        timeout=timeout,
    )
