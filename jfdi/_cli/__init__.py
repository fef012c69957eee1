"""The ``jfdi`` command line (``jfdi._cli:main``)."""

from .main import main

__all__ = ["main"]
