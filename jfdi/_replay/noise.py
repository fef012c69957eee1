"""Measurement-noise σ of recorded channels, without a model: a robust difference-based
estimator.

The fourth-order difference d_k = (x_k − 4x_{k+1} + 6x_{k+2} − 4x_{k+3} + x_{k+4}) / √70 of
white noise of variance σ² has variance σ² (70 = 1 + 16 + 36 + 16 + 1), while a smooth signal
sampled every dt contributes about dt⁴·x⁗ to it. σ̂₄ = 1.4826 · median|d − median d| (the
MAD, consistent for Gaussian noise), so a few outliers or a jump (a source step, a fault)
do not inflate it. The sixth-order difference (binomial weights over √924) gives σ̂₆ the
same way: the same σ on white noise, but only dt⁶·x⁽⁶⁾ of a smooth signal. σ̂ is the smaller
of the two: a fast transient's curvature, which σ̂₄ reads as noise, no longer sets the noise
of a noise-free record, and on white noise the smaller of the two is as good as either (measured
in benchmarks/README.md, "Numbers behind design choices"). A σ̂ at the rounding level (≤
``ROUNDING`` × the channel's RMS) is noise-free data and reported as 0.
"""

from __future__ import annotations

import math

import numpy as np

ESTIMATOR = (
    "fourth-order differences (1, -4, 6, -4, 1)/sqrt(70) and sixth-order (binomial)/sqrt(924), "
    "robust scale 1.4826 x MAD, the smaller of the two, over the first 10 % of the samples "
    "(at least 50)"
)
_KERNELS = (
    np.array([1.0, -4.0, 6.0, -4.0, 1.0]) / math.sqrt(70.0),
    np.array([1.0, -6.0, 15.0, -20.0, 15.0, -6.0, 1.0]) / math.sqrt(924.0),
)
_MAD = 1.482602218505602  # 1 / Φ⁻¹(3/4)
ROUNDING = 1e-9
LEAD_FRACTION = 0.1
LEAD_MIN = 50


def lead_samples(n: int) -> int:
    """How many leading samples the estimate uses: 10 % of ``n``, at least 50 (or all)."""
    return min(n, max(LEAD_MIN, math.ceil(LEAD_FRACTION * n)))


def difference_sigma(values) -> np.ndarray:
    """σ̂ of each row of ``values`` (channel, sample) by the module's estimator; 0 for rows
    of fewer than 5 samples or at the rounding level (a row of 5 or 6 samples: the
    fourth-order estimate alone)."""
    x = np.atleast_2d(np.asarray(values, float))
    out = np.zeros(x.shape[0])
    kernels = [k for k in _KERNELS if k.size <= x.shape[1]]
    if not kernels:
        return out
    for c, row in enumerate(x):
        s = min(_mad_sigma(np.convolve(row, k[::-1], mode="valid")) for k in kernels)
        rms = float(np.sqrt(np.mean(row**2)))
        out[c] = 0.0 if s <= ROUNDING * rms else s
    return out


def _mad_sigma(d: np.ndarray) -> float:
    return _MAD * float(np.median(np.abs(d - np.median(d))))


def lead_sigma(channels) -> np.ndarray:
    """σ̂ per channel from the first :func:`lead_samples` samples of ``channels``."""
    x = np.atleast_2d(np.asarray(channels, float))
    return difference_sigma(x[:, : lead_samples(x.shape[1])])
