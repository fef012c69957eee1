"""XLA:CPU settings the batch kernel is designed for, applied before JAX starts its backend.

- One XLA host device per core (``--xla_force_host_platform_device_count``): a study's chunk
  is split over them, each device running its own lanes' loop on one core.
- The time loop compiled as one function (``xla_cpu_small_while_loop_byte_threshold``):
  by default XLA:CPU runs a large loop body as a sequence of separately dispatched kernels;
  above the byte threshold it hoists the whole loop into one call instead, which saves the
  dispatch of every kernel at every step (measured gain: benchmarks/README.md).

Both are ignored by other backends (GPU runs are unchanged). :func:`use_cpu_flags` also turns
on the persistent compilation cache (``jfdi._cache``).
"""

from __future__ import annotations

import os

SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold=1000000000000000"


def cpu_flags(devices: int | None = None, flags: str | None = None) -> str:
    """``flags`` (default: the current ``XLA_FLAGS``) with the settings above added where
    they are not already given; ``devices`` defaults to the number of cores."""
    flags = os.environ.get("XLA_FLAGS", "") if flags is None else flags
    out = flags.split()
    if not any(f.startswith("--xla_force_host_platform_device_count") for f in out):
        out.append(f"--xla_force_host_platform_device_count={devices or os.cpu_count() or 1}")
    if "xla_cpu_small_while_loop_byte_threshold" not in flags:
        extra = [f for f in out if f.startswith("--xla_backend_extra_options=")]
        if extra:
            out[out.index(extra[0])] = f"{extra[0]},{SMALL_LOOP_OPTION}"
        else:
            out.append(f"--xla_backend_extra_options={SMALL_LOOP_OPTION}")
    return " ".join(out)


def use_cpu_flags(devices: int | None = None, cache: bool = True) -> None:
    """Set ``XLA_FLAGS`` to :func:`cpu_flags` and, with ``cache``, turn on JAX's persistent
    compilation cache (``JFDI_CACHE_DIR``, else the user's cache folder; ``JFDI_CACHE_DIR=off``
    leaves it off; see ``jfdi._cache``). Call before JAX initialises its backend."""
    os.environ["XLA_FLAGS"] = cpu_flags(devices)
    if cache:
        from ._cache import configure

        configure()
