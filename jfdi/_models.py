"""Built-in models and the model loader (a built-in name or a model file path)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ._bondgraph import BondGraph
from ._errors import ModelError


def builtin_models() -> list[str]:
    """Names of the built-in models."""
    files = resources.files("jfdi.models").iterdir()
    return sorted(f.name.removesuffix(".toml") for f in files if f.name.endswith(".toml"))


def load_bond_graph(model: str | Path) -> BondGraph:
    """The bond graph of a built-in model name or of a TOML model file."""
    path = Path(model)
    if path.suffix == ".toml" or path.exists() or "/" in str(model):
        return BondGraph.from_file(path)
    if str(model) in builtin_models():
        res = resources.files("jfdi.models") / f"{model}.toml"
        with resources.as_file(res) as p:
            bg = BondGraph.from_file(p)
        bg.source = f"<built-in model {model}>"
        return bg
    raise ModelError(
        f"{model}: no such model file or built-in model (built-ins: {', '.join(builtin_models())})"
    )


def load_model(model):
    """A built-in model name, a model file path, a :class:`BondGraph`, or an already built
    model (returned as is) → the port-Hamiltonian model."""
    from ._ph import AbstractPortHamiltonian

    if isinstance(model, AbstractPortHamiltonian):
        return model
    if isinstance(model, BondGraph):
        return model.to_model()
    return load_bond_graph(model).to_model()
