"""The chunk kernel: one chunk of scenarios as one compiled batch program, split over the local
devices and, on CPU, run on each device in passes of one fixed lane count; and the runner that
pads chunks to that layout and feeds them to the kernel.

Layout of a chunk of n scenarios on D devices (:func:`lane_layout`): on CPU, each device gets
P = ceil(ceil(n / D) / L) passes of exactly L = ``CPU_LANES`` lanes; elsewhere one pass of
ceil(n / D) lanes. The chunk is padded with healthy noise-free lanes to D · P · lanes and the
padding sliced off the results. Every chunk of a study has one layout, so the kernel compiles
once per study, for any scenario count, chunk size and device count.

Why a fixed lane count on CPU: XLA compiles the time loop for the lane count it is given,
and lanes outside the vectorised body of that program (the remainder of a count that is not
a multiple of the vector block, or a one-lane pass) round differently (measured:
benchmarks/README.md). With every
pass at L lanes, every scenario of every study runs in the same compiled pass, whatever the
chunk size and device count: the results are bit-identical across them on one machine.
"""

from __future__ import annotations

import dataclasses
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._detect.families import family_detector, part_options
from .._detect.grid import grid_factors
from .._exported import persistent
from .._host import device_array
from .._registry import CHANNEL_TARGETS, REGISTRY, TARGET_REGISTRY
from .._scenario.faults import ChannelFaults, Faults, Scenario
from .._scenario.noise import scenario_keys
from .._simulate.config import Detector, SimConfig
from .._simulate.defaults import default_max_step, default_window
from .._simulate.families import available_families, family_sizes
from .._simulate.loop import simulate
from .generate import ScenarioTable
from .spec import Study

CALIBRATION_OFFSET = 1 << 31  # calibration scenarios use indices no study scenario uses

# Lanes of every pass of the time loop on CPU (padded): one compiled pass for every chunk size
# and device count (see the module docstring), and a working set (a few dozen per-lane arrays)
# that stays in the core's cache; 64 lanes per pass ran as fast as 256 per lane
# (benchmarks/README.md), and pad a small chunk less. GPUs run all of a device's lanes in
# one pass.
CPU_LANES = 64


@dataclasses.dataclass(frozen=True)
class LaneLayout:
    """How a chunk's lanes run: ``devices`` × ``passes`` (in sequence) × ``lanes``."""

    devices: int
    passes: int
    lanes: int

    @property
    def size(self) -> int:
        """The padded chunk size (a whole number of passes on every device)."""
        return self.devices * self.passes * self.lanes


def lane_layout(n: int, devices: int | None = None, pass_lanes: int | None = -1) -> LaneLayout:
    """The layout of a chunk of ``n`` scenarios on ``devices`` (default: the local devices)
    in passes of exactly ``pass_lanes`` lanes (``None``: one pass of each device's share;
    default: ``CPU_LANES`` on CPU, one pass elsewhere). A padded chunk has the layout of the
    chunk it was padded from."""
    if devices is None:
        devices = len(jax.devices())
    if pass_lanes == -1:
        pass_lanes = CPU_LANES if jax.default_backend() == "cpu" else None
    per_device = -(-max(n, 1) // devices)
    if pass_lanes is None:
        return LaneLayout(devices, 1, per_device)
    return LaneLayout(devices, -(-per_device // pass_lanes), pass_lanes)


def _xp(a):
    return jnp if isinstance(a, jax.Array) else np


def split_passes(a, passes: int):
    """(..., passes · lanes) → (passes, ..., lanes): pass p holds lanes [p·lanes, (p+1)·lanes)."""
    lanes = a.shape[-1] // passes
    return _xp(a).moveaxis(a.reshape(*a.shape[:-1], passes, lanes), -2, 0)


def join_passes(a):
    """The inverse of :func:`split_passes`."""
    return _xp(a).moveaxis(a, 0, -2).reshape(*a.shape[1:-1], a.shape[0] * a.shape[-1])


def chunk_size(study: Study, model) -> int:
    """Lanes per chunk: the study's ``chunk``, else about an eighth of the study (so progress,
    resume and distribution have several chunks), at least 256 lanes and at most 2048 or what
    2 % of free memory holds (the kernel keeps O(states + grid) numbers per lane, nothing per
    step), and at most the study, rounded up to its padded layout with a power of two of
    passes (no lane of a chunk is padding but the last chunk's). The pass count is the
    program's shape: studies of other sizes share a few programs (1, 2, 4, … passes)
    instead of one per count."""
    if study.chunk:
        return int(study.chunk)
    per_lane = 8 * (40 * model.n_states + 8 * model.n_inputs + 2 * study.grid + 64)
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        avail = 1 << 30
    cap = int(max(256, min(2048, avail * 0.02 // per_lane)))
    layout = lane_layout(min(cap, max(256, -(-study.scenarios // 8)), max(study.scenarios, 1)))
    passes = 1 << (layout.passes - 1).bit_length()  # the next power of two
    while passes > 1 and layout.devices * passes * layout.lanes > cap:
        passes //= 2  # within the memory bound
    return layout.devices * passes * layout.lanes


def _chunk_kernel(model, arrays, config, detector):
    """One pass of lanes, states-major: every array has the lanes as its last axis."""
    names = model.parameter_names
    dtype = jnp.dtype(config.dtype)
    plant = {p: model.params[p].astype(dtype) * arrays["scale"][i] for i, p in enumerate(names)}
    stacked = jnp.stack([plant[p] for p in names])
    faults = _joined(
        [
            Faults.relative(
                stacked,
                arrays[f"param{x}"],
                arrays[f"kind{x}"],
                arrays[f"magnitude{x}"],
                arrays[f"onset{x}"],
                arrays[f"t1{x}"],
            )
            for x in _slots(arrays)
        ]
    )
    level = arrays["noise"].astype(dtype)
    if model.detector_names:  # a sensed model: σ per detector, its factor
        sigma = jnp.asarray(model.detector_noise, dtype)[:, None] * level[None, :]
    else:
        nch = model.n_states + model.n_inputs
        sigma = jnp.broadcast_to(level, (nch, level.shape[0]))
    process = arrays["process"].astype(dtype) if "process" in arrays else None
    scenario = Scenario(plant, faults, sigma, arrays["key"], process, *_channel_faults(arrays))
    summary, _ = simulate(model, scenario, config, detector)
    return summary


def _slots(arrays) -> list[str]:
    """The key suffixes of a pass's fault slots: ``""`` (the first fault), then ``"_2"``, …
    for the second and further simultaneous faults (a static choice: a study of one fault
    per scenario runs one slot)."""
    out = [""]
    while f"param_{len(out) + 1}" in arrays:
        out.append(f"_{len(out) + 1}")
    return out


def _joined(parts: list):
    """Fault slots (each one slot per lane) as one fault axis (one part: itself)."""
    if len(parts) == 1:
        return parts[0]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *parts)


def _channel_faults(arrays) -> tuple:
    """The channel faults of a pass's scenario, one per channel target (``(sensor,
    actuator)``): the faults where the chunk's arrays carry them (a static choice: a study
    without such targets runs the parametric kernel), one slot per lane and fault slot."""
    out = []
    for key in CHANNEL_TARGETS:
        code = TARGET_REGISTRY[key].code
        if f"{key}_target" not in arrays:
            out.append(None)
            continue
        parts = [
            ChannelFaults.lanes(
                arrays[f"channel{x}"],
                arrays[f"mode{x}"],
                arrays[f"kind{x}"],
                arrays[f"value{x}"],
                arrays[f"onset{x}"],
                arrays[f"t1{x}"],
                arrays[f"{key}_target{x}"] == code,
            )
            for x in _slots(arrays)
        ]
        out.append(_joined(parts))
    return tuple(out)


# Traced once per model and study settings across processes (jfdi._exported): one device's
# program, so one artifact serves every device count with the same lanes per device (the
# shard_map around it is cheap to trace).
@persistent
def _device_kernel(model, arrays, config, detector, passes: int):
    """One device's lanes in ``passes`` sequential passes: one compiled loop at one lane
    count, run over the passes by ``lax.map``."""
    if passes == 1:
        return _chunk_kernel(model, arrays, config, detector)
    split = jax.tree.map(lambda a: split_passes(a, passes), arrays)
    out = jax.lax.map(lambda a: _chunk_kernel(model, a, config, detector), split)
    return jax.tree.map(join_passes, out)


def _sharded_chunk_kernel(model, arrays, config, detector):
    """The chunk kernel on its padded layout: split over the local devices (CPU host devices,
    or GPUs) along the lanes, each device running its own lanes' passes with no
    communication."""
    n = arrays["param"].shape[-1]
    layout = lane_layout(n)
    if layout.size != n:
        raise ValueError(f"a chunk of {n} lanes is not padded to its layout {layout}")
    if layout.devices == 1:
        return _device_kernel(model, arrays, config, detector, layout.passes)
    P = jax.sharding.PartitionSpec

    # The detector's arrays cross the shard_map; its other leaves (an int window) stay
    # static, as in one device's program.
    det_arrays, det_static = eqx.partition(detector, eqx.is_array)

    def local(m, a, d):
        return _device_kernel(m, a, config, eqx.combine(d, det_static), layout.passes)

    # The output's structure from one device's program (its artifact, not a second trace).
    local_arrays = jax.tree.map(
        lambda a: jax.ShapeDtypeStruct((*a.shape[:-1], a.shape[-1] // layout.devices), a.dtype),
        arrays,
    )
    shapes = jax.eval_shape(local, model, local_arrays, det_arrays)
    f = jax.shard_map(
        local,
        mesh=_mesh(),
        in_specs=(P(), jax.tree.map(lambda a: _lane_spec(a.ndim), arrays), P()),
        out_specs=jax.tree.map(lambda a: _lane_spec(a.ndim), shapes),
        check_vma=False,
    )
    return f(model, arrays, det_arrays)


_kernel = eqx.filter_jit(_sharded_chunk_kernel)


def _mesh():
    return jax.sharding.Mesh(np.array(jax.devices()), ("lanes",))


def _lane_spec(ndim: int) -> jax.sharding.PartitionSpec:
    """An array of ``ndim`` axes split along its last (lane) axis."""
    return jax.sharding.PartitionSpec(*([None] * (ndim - 1)), "lanes")


def lane_sharding(ndim: int) -> jax.sharding.NamedSharding:
    """How a chunk's array of ``ndim`` axes lies on the local devices: the split
    :func:`_sharded_chunk_kernel`'s ``shard_map`` takes."""
    return jax.sharding.NamedSharding(_mesh(), _lane_spec(ndim))


@dataclasses.dataclass
class Runner:
    """A compiled kernel for one study: model, config, detector; runs chunks of at most
    ``size`` scenarios, each padded to ``size``'s layout (one compile)."""

    model: object
    config: SimConfig
    detector: Detector
    size: int
    seed: int
    targets: tuple[str, ...] = ("parameters",)  # the study's: which fault parts compile
    process: bool = False  # whether the study has process noise (a static part of the loop)

    def run(self, table: ScenarioTable, lo: int, hi: int, index_offset: int = 0):
        """Scenarios [lo, hi) of ``table`` (at most ``size``), waiting for the result."""
        return self.fetch(self.launch(table, lo, hi, index_offset), hi - lo)

    @staticmethod
    def fetch(out, n: int):
        """The numpy summary of a :meth:`launch` (waits for it), without the padding."""
        return jax.tree.map(lambda a: np.asarray(a)[..., :n], out)

    def launch(self, table: ScenarioTable, lo: int, hi: int, index_offset: int = 0):
        """Start scenarios [lo, hi) on the devices and return at once (JAX dispatches
        asynchronously): the host can store the previous chunk meanwhile."""
        n = hi - lo
        if not 0 < n <= self.size:
            raise ValueError(f"chunk [{lo}, {hi}) is not 1 to {self.size} scenarios")
        layout = lane_layout(self.size)
        pad = layout.size - n

        def place(v):
            # Host to device only, each device its own lanes: no program per shape (neither
            # the staging of an array nor its split over the devices).
            v = np.asarray(v)
            return jax.device_put(v, lane_sharding(v.ndim) if layout.devices > 1 else None)

        def take(a, fill, dtype=self.config.dtype):
            v = np.asarray(a[..., lo:hi], dtype)  # padded and cast here, not on the device
            if pad:
                widths = [(0, 0)] * (v.ndim - 1) + [(0, pad)]
                v = np.pad(v, widths, constant_values=fill)
            return place(v)

        arrays = {
            **self._fault_arrays(table.fault(0), take, ""),
            "noise": take(table.noise, 0.0),
            "scale": take(table.plant_scale, 1.0),
            **({"process": take(table.process, 0.0)} if self.process else {}),
            # Keys outside the kernel: the seed is data, not part of what is compiled.
            "key": place(
                scenario_keys(
                    self.seed, np.arange(lo, lo + layout.size, dtype=np.int64) + index_offset
                )
            ),
        }
        for j in range(1, 1 + table.extra.shape[0]):  # the second and further faults
            arrays |= self._fault_arrays(table.fault(j), take, f"_{j + 1}")
        return _kernel(self.model, arrays, self.config, self.detector)

    def _fault_arrays(self, fault: dict, take, suffix: str) -> dict:
        """One fault slot's arrays (keys with ``suffix``): its parameter fault, and its
        sensor or actuator fault where the study has such targets."""
        out = {
            "param": take(fault["param"], -1, np.int32),
            "kind": take(fault["kind"], -1, np.int32),
            "magnitude": take(fault["magnitude"], 0.0),
            "onset": take(fault["onset"], np.nan),
            "t1": take(fault["t1"], np.nan),
            **self._channel_arrays(fault, take),
        }
        return {f"{k}{suffix}": v for k, v in out.items()}

    def _channel_arrays(self, fault: dict, take) -> dict:
        """A fault slot's sensor and actuator arrays in a study with such targets (else
        none)."""
        parts = [t for t in CHANNEL_TARGETS if TARGET_REGISTRY[t].key in self.targets]
        if not parts:
            return {}
        out = {
            "channel": take(fault["channel"], -1, np.int32),
            "mode": take(fault["mode"], -1, np.int32),
            "value": take(fault["value"], 0.0),
        }
        for k in parts:  # the same target codes; the key says which part compiles
            out[f"{k}_target"] = take(fault["target"], -1, np.int32)
        return out


def study_families(study: Study, model, threshold: float) -> tuple:
    """The study's residual families that run on ``model``, as loop parts: each at its
    resolved threshold and healthy spreads (``"auto"``: no alarm, spreads of 1, as while
    calibrating); the energy family's threshold is ``threshold`` (the monitor's)."""
    sizes = family_sizes(model)
    nominal = {k: float(v) for k, v in model.params.items()}
    out = []
    for name in available_families(model, study.detect):
        f = study.family(name)
        thr = f.threshold if REGISTRY[name].own_threshold else threshold
        thr = np.inf if isinstance(thr, str) else float(thr)
        spread = f.spread if f.spread is not None else (1.0,) * sizes[name]
        out.append(family_detector(name, f, thr, spread, study.dt, study.dtype, nominal))
    return tuple(out)


def make_runner(study: Study, model, threshold: float, size: int) -> Runner:
    """The runner of ``study`` on ``model`` with detection threshold ``threshold`` (the grid
    around it) for chunks of at most ``size`` scenarios: the study's horizon, steps, noise,
    process noise, dtype, detector settings and residual families (:func:`study_families`),
    with the defaults of ``jfdi._simulate.config``."""
    process = any(p > 0 for p in study.process)
    config = SimConfig.make(
        study.t_end,
        study.dt,
        max_step=study.max_step if study.max_step is not None else default_max_step(study.dt),
        noise=any(s > 0 for s in study.noise),
        dtype=study.dtype,
        process=process,
    )
    window = study.window if study.window is not None else default_window(study.t_end)
    detector = Detector(
        device_array(threshold, study.dtype),
        device_array(threshold * grid_factors(study.grid), study.dtype),
        window=int(round(window / study.dt)),
        form=study.form,
        bias_correction=study.bias_correction,
        families=study_families(study, model, threshold),
        options=part_options({n: study.family(n) for n in available_families(model, study.detect)}),
    )
    if study.dtype == "float32":
        model = jax.tree.map(
            lambda a: a.astype(jnp.float32) if eqx.is_inexact_array(a) else a, model
        )
    return Runner(model, config, detector, size, study.seed, study.targets, process)
