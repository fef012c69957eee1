"""Built-in files shipped in the package (models, studies) and how a name refers to them."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def builtin_names(package: str) -> list[str]:
    """The ``*.toml`` files of ``package``, without the suffix, sorted."""
    files = resources.files(package).iterdir()
    return sorted(f.name.removesuffix(".toml") for f in files if f.name.endswith(".toml"))


def looks_like_path(spec) -> bool:
    """A file path rather than a built-in name: ends in .toml, is a file, or has a slash (a
    folder named like a built-in, such as a results folder, does not count)."""
    p = Path(spec)
    return p.suffix == ".toml" or p.is_file() or "/" in str(spec) or "\\" in str(spec)


def read_builtin(package: str, name: str) -> str:
    return (resources.files(package) / f"{name}.toml").read_text(encoding="utf-8")
