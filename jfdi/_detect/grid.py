"""The threshold-sweep grid: thresholds whose first crossings a study records besides its own."""

from __future__ import annotations

import numpy as np


def grid_factors(g: int) -> np.ndarray:
    """Threshold-sweep grid, relative to the study threshold: 10^-2 … 10^2 (``g`` points)."""
    return np.logspace(-2, 2, g) if g > 1 else np.ones(max(g, 0))
