"""Lengths a record's arrays are padded to in compiled programs.

A record's length is a shape of every program that reads it (the recorded inputs, a fit
window): padded to one of a few lengths per doubling, the logs of one rig, whose lengths and
alarms differ, share a few programs instead of one per length (a compile is seconds to tens
of seconds; the padding costs at most ×√2 of the samples where they are computed on).
"""

from __future__ import annotations

import math

BUCKET = 128  # padded lengths are multiples of this many samples
BUCKETS_PER_OCTAVE = 2  # ... one of two lengths per doubling (×√2 apart)


def padded_length(n: int) -> int:
    """``n`` samples padded to the next of ``BUCKETS_PER_OCTAVE`` lengths per doubling, each
    a multiple of ``BUCKET``."""
    size = BUCKET
    k = 0
    while size < n:
        k += 1
        size = BUCKET * math.ceil(2 ** (k / BUCKETS_PER_OCTAVE))
    return size


def padded_grid(n: int) -> tuple[int, int]:
    """``(steps, end)`` of a loop over a record of ``n`` samples in its padded program: the
    padded length's steps (the loop's shape) and the record's last sample (``run_loop``'s
    ``end``, data)."""
    return padded_length(n) - 1, n - 1
