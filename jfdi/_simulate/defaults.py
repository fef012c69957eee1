"""The defaults single runs and studies share (plain Python: the study spec reads them without
importing JAX)."""

from __future__ import annotations

# The plant's default step bound: one sample, at most 1 ms.
DEFAULT_MAX_STEP_S = 1e-3


def default_max_step(dt: float) -> float:
    """The plant's step bound when none is given: ``min(dt, 1 ms)``."""
    return min(dt, DEFAULT_MAX_STEP_S)


def default_window(t_end: float) -> float:
    """The state residuals' restart window when none is given: a tenth of the horizon."""
    return t_end / 10
