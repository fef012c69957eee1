"""Built-in models and the model loader (a built-in name or a model file path)."""

from __future__ import annotations

import tomllib
from pathlib import Path

from .._errors import ModelError
from .._resources import builtin_names, looks_like_path, read_builtin
from .graph import BondGraph


def builtin_models() -> list[str]:
    """Names of the built-in models."""
    return builtin_names("jfdi.models")


def load_bond_graph(model: str | Path) -> BondGraph:
    """The bond graph of a built-in model name or of a TOML model file."""
    if looks_like_path(model):
        return BondGraph.from_file(Path(model))
    if str(model) in builtin_models():
        source = f"<built-in model {model}>"
        try:
            data = tomllib.loads(read_builtin("jfdi.models", str(model)))
        except tomllib.TOMLDecodeError as e:  # a broken package, not user input
            raise RuntimeError(f"{source}: {e}") from None
        return BondGraph.from_dict(data, source=source)
    raise ModelError(
        f"{model}: no such model file or built-in model (built-ins: {', '.join(builtin_models())})"
    )


def load_model(model):
    """A built-in model name, a model file path, a :class:`BondGraph`, or an already built
    model (returned as is) → the port-Hamiltonian model."""
    from .._model.ph import AbstractPortHamiltonian

    if isinstance(model, AbstractPortHamiltonian):
        return model
    if isinstance(model, BondGraph):
        return model.to_model()
    return load_bond_graph(model).to_model()
