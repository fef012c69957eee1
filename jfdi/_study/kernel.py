"""The chunk kernel: one chunk of scenarios as one compiled batch program, split over the local
devices and, on CPU, run in cache-sized passes; and the runner that feeds it chunks."""

from __future__ import annotations

import dataclasses
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._detect.grid import grid_factors
from .._scenario.faults import Faults, Scenario
from .._scenario.noise import scenario_keys
from .._simulate.config import Detector, SimConfig
from .._simulate.loop import simulate
from .generate import ScenarioTable
from .spec import Study

CALIBRATION_OFFSET = 1 << 31  # calibration scenarios use indices no study scenario uses


def chunk_size(study: Study, model) -> int:
    """Lanes per chunk: the study's ``chunk``, else about an eighth of the study (so progress,
    resume and distribution have several chunks), at least 256 lanes and at most 2048 or what
    2 % of free memory holds (the kernel keeps O(states + grid) numbers per lane, nothing per
    step); a whole number of lanes per local device. On CPU a device runs its lanes in passes
    of ``CPU_LANES`` anyway, so a larger chunk only amortises the per-chunk host work."""
    nd = len(jax.devices())
    if study.chunk:
        return int(study.chunk)
    per_lane = 8 * (40 * model.n_states + 8 * model.n_inputs + 2 * study.grid + 64)
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        avail = 1 << 30
    cap = int(max(256, min(2048, avail * 0.02 // per_lane)))
    size = min(cap, max(256, -(-study.scenarios // 8)), max(study.scenarios, 1))
    # Whole passes per device where the chunk spans several (the last chunk is padded).
    unit = nd * (CPU_LANES if size > nd * CPU_LANES else 1)
    return -(-size // unit) * unit


def _chunk_kernel(model, arrays, config, detector):
    """One chunk, states-major: every array has the lanes as its last axis."""
    names = model.parameter_names
    dtype = jnp.dtype(config.dtype)
    plant = {p: model.params[p].astype(dtype) * arrays["scale"][i] for i, p in enumerate(names)}
    stacked = jnp.stack([plant[p] for p in names])
    idx = jnp.maximum(arrays["param"], 0)
    base = jnp.take_along_axis(stacked, idx[None], axis=0)[0]
    faults = Faults(
        param=idx[None],
        kind=jnp.maximum(arrays["kind"], 0)[None],
        value=(base * (1 + arrays["magnitude"]))[None],
        t0=jnp.nan_to_num(arrays["onset"])[None],
        t1=jnp.nan_to_num(arrays["t1"])[None],
        active=(arrays["param"] >= 0)[None],
    )
    nch = model.n_states + model.n_inputs
    sigma = jnp.broadcast_to(arrays["noise"].astype(dtype), (nch, arrays["noise"].shape[0]))
    scenario = Scenario(plant, faults, sigma, arrays["key"])
    summary, _ = simulate(model, scenario, config, detector)
    return summary


# Lanes per pass of the time loop on CPU: the loop's working set (a few dozen per-lane
# arrays) then stays in the core's cache. Measured on the DC-motor workload, per lane:
# 256 lanes 1.5× faster than 1024, 2× faster than 2048; 64 lanes no faster than 256.
CPU_LANES = 256


def _in_passes(fn, arrays, lanes: int):
    """``fn(arrays)`` in sequential passes of ``lanes`` lanes (the last axis of every array):
    one compiled loop, run over the passes by ``lax.map``."""
    n = arrays["param"].shape[-1]
    # The fewest passes of equal size at most `lanes` (chunks of whole passes have k = n/lanes).
    k = next(k for k in range(-(-n // lanes), n + 1) if n % k == 0)
    if k == 1 or n // k < lanes // 4:  # no split, or only a tiny one: one pass
        return fn(arrays)

    def split(a):
        return jnp.moveaxis(a.reshape(*a.shape[:-1], k, lanes), -2, 0)

    def join(a):
        return jnp.moveaxis(a, 0, -2).reshape(*a.shape[1:-1], n)

    return jax.tree.map(join, jax.lax.map(fn, jax.tree.map(split, arrays)))


def _local_kernel(model, arrays, config, detector):
    """One device's lanes: on CPU in cache-sized passes; on GPUs all at once."""
    if jax.default_backend() != "cpu":
        return _chunk_kernel(model, arrays, config, detector)
    return _in_passes(lambda a: _chunk_kernel(model, a, config, detector), arrays, CPU_LANES)


def _sharded_chunk_kernel(model, arrays, config, detector):
    """The chunk kernel split over the local devices (CPU host devices, or GPUs) along the
    lanes: each device runs its own lanes' loop, with no communication."""
    devices = jax.devices()
    nd = len(devices)
    if nd == 1 or arrays["param"].shape[-1] % nd:
        return _local_kernel(model, arrays, config, detector)
    P = jax.sharding.PartitionSpec
    mesh = jax.sharding.Mesh(np.array(devices), ("lanes",))

    def spec(a):
        return P(*([None] * (a.ndim - 1)), "lanes")

    def local(m, a, d):
        return _local_kernel(m, a, config, d)

    out_specs = jax.tree.map(spec, jax.eval_shape(local, model, arrays, detector))
    f = jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(P(), jax.tree.map(spec, arrays), P()),
        out_specs=out_specs,
        check_vma=False,
    )
    return f(model, arrays, detector)


_kernel = eqx.filter_jit(_sharded_chunk_kernel)


@dataclasses.dataclass
class Runner:
    """A compiled kernel for one study: model, config, detector; runs chunks of ``size``."""

    model: object
    config: SimConfig
    detector: Detector
    size: int
    seed: int

    def run(self, table: ScenarioTable, lo: int, hi: int, index_offset: int = 0):
        """Scenarios [lo, hi) of ``table``, padded to the chunk size (one compile)."""
        return self.fetch(self.launch(table, lo, hi, index_offset), hi - lo)

    @staticmethod
    def fetch(out, n: int):
        """The numpy summary of a :meth:`launch` (waits for it), without the padding."""
        return jax.tree.map(lambda a: np.asarray(a)[..., :n], out)

    def launch(self, table: ScenarioTable, lo: int, hi: int, index_offset: int = 0):
        """Start scenarios [lo, hi) on the devices and return at once (JAX dispatches
        asynchronously): the host can store the previous chunk meanwhile."""
        n = hi - lo
        pad = self.size - n

        def take(a, fill):
            v = a[..., lo:hi]
            if pad:
                widths = [(0, 0)] * (v.ndim - 1) + [(0, pad)]
                v = np.pad(v, widths, constant_values=fill)
            return v

        dt = self.config.dtype
        arrays = {
            "param": jnp.asarray(take(table.param, -1), jnp.int32),
            "kind": jnp.asarray(take(table.kind, -1), jnp.int32),
            "magnitude": jnp.asarray(take(table.magnitude, 0.0), dt),
            "onset": jnp.asarray(take(table.onset, np.nan), dt),
            "t1": jnp.asarray(take(table.t1, np.nan), dt),
            "noise": jnp.asarray(take(table.noise, 0.0), dt),
            "scale": jnp.asarray(take(table.plant_scale, 1.0), dt),
            # Keys outside the kernel: the seed is data, not part of what is compiled.
            "key": scenario_keys(
                self.seed, np.arange(lo, lo + self.size, dtype=np.int64) + index_offset
            ),
        }
        return _kernel(self.model, arrays, self.config, self.detector)


def make_runner(study: Study, model, threshold: float, size: int) -> Runner:
    config = SimConfig.make(
        study.t_end,
        study.dt,
        max_step=study.max_step if study.max_step is not None else min(study.dt, 1e-3),
        noise=any(s > 0 for s in study.noise),
        dtype=study.dtype,
    )
    window = study.window if study.window is not None else study.t_end / 10
    detector = Detector(
        jnp.asarray(threshold, study.dtype),
        jnp.asarray(threshold * grid_factors(study.grid), study.dtype),
        window=int(round(window / study.dt)),
        form=study.form,
        bias_correction=study.bias_correction,
    )
    if study.dtype == "float32":
        model = jax.tree.map(
            lambda a: a.astype(jnp.float32) if eqx.is_inexact_array(a) else a, model
        )
    return Runner(model, config, detector, size, study.seed)
