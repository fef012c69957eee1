"""The executor: a chunk of any size on any device count runs as whole passes of one lane
count (the layout and its split/join, for every count 1..600 on 1..3 devices), and real
studies run at any scenario count and chunk size with one compile, their results not
depending on the chunking or the device count."""

from __future__ import annotations

import inspect
import subprocess
import sys

import equinox as eqx
import numpy as np
import pandas as pd
import pytest
from helpers import CLI_ENV, quiet

import jfdi
from jfdi._study import executors, kernel
from jfdi._study.kernel import join_passes, lane_layout, split_passes

# -- the layout ---------------------------------------------------------------------------------


@pytest.mark.parametrize("devices", [1, 2, 3])
@pytest.mark.parametrize("max_lanes", [256, 12, 1, None])
def test_layout_covers_every_count(devices, max_lanes):
    for n in range(1, 601):
        lay = lane_layout(n, devices, max_lanes)
        assert lay.devices == devices
        assert lay.size >= n, n
        assert max_lanes is None and lay.passes == 1 or lay.lanes <= max_lanes, n
        # Minimal: one pass less would not hold the device's share (passes have a fixed
        # width when max_lanes is given; one pass of the share otherwise).
        per_device = -(-n // devices)
        assert lay.passes * lay.lanes >= per_device > (lay.passes - 1) * lay.lanes, n
        if max_lanes is not None:
            assert lay.lanes == max_lanes, n
        if max_lanes is not None:
            assert lay.passes == -(-per_device // max_lanes), n
        # A padded chunk keeps its layout: the kernel derives it from the padded size.
        assert lane_layout(lay.size, devices, max_lanes) == lay, n


def test_default_chunks_are_a_few_programs():
    """The default chunk of any study size is a power of two of passes: a sweep of sizes
    shares a handful of compiled programs, and a chunk still holds an eighth of the study
    (at least 256 lanes and at most 2048 here, where memory allows)."""
    model = jfdi.load_model("dc_motor")
    base = jfdi.Study(name="x", model="dc_motor", t_end=1.0, dt=0.01, scenarios=1)
    sizes = set()
    for n in [*range(1, 300), *range(300, 40_000, 97)]:
        size = kernel.chunk_size(base.replace(scenarios=n), model)
        lay = lane_layout(size)
        assert lay.size == size and lay.passes & (lay.passes - 1) == 0, n
        assert size >= min(n, 256) and size <= 2048, n
        assert size >= min(-(-n // 8), 2048) or size >= n, n
        sizes.add(size)
    assert len(sizes) <= 6, sorted(sizes)


def _run_laid_out(fn, a: np.ndarray, devices: int, max_lanes):
    """``fn`` over ``a``'s lanes the way the kernel runs them: padded, split into contiguous
    device blocks, each block into passes, joined back and the padding sliced off."""
    n = a.shape[-1]
    lay = lane_layout(n, devices, max_lanes)
    padded = np.concatenate([a, np.full((*a.shape[:-1], lay.size - n), -1)], axis=-1)
    per = lay.passes * lay.lanes
    out = []
    for d in range(devices):
        block = padded[..., d * per : (d + 1) * per]
        passes = split_passes(block, lay.passes)
        assert passes.shape == (lay.passes, *a.shape[:-1], lay.lanes)
        out.append(join_passes(np.stack([fn(p) for p in passes])))
    return np.concatenate(out, axis=-1)[..., :n]


@pytest.mark.parametrize("devices", [1, 2, 3])
def test_split_and_join_give_every_lane_back(devices):
    for n in range(1, 601):
        lanes = np.arange(n)
        a = np.stack([lanes, 10 * lanes])  # (channel, lane), like the kernel's arrays
        for max_lanes in (256, 7):
            got = _run_laid_out(lambda p: p * 2 + 1, a, devices, max_lanes)
            np.testing.assert_array_equal(got, a * 2 + 1, err_msg=f"n={n}")
            scalar = _run_laid_out(lambda p: p + 1, lanes, devices, max_lanes)
            np.testing.assert_array_equal(scalar, lanes + 1, err_msg=f"n={n}")


def test_split_and_join_keep_empty_axes():
    a = np.zeros((0, 12))  # e.g. the crossings of an empty threshold grid
    assert split_passes(a, 3).shape == (3, 0, 4)
    assert join_passes(split_passes(a, 3)).shape == (0, 12)


def test_kernel_refuses_an_unpadded_chunk():
    model = jfdi.load_model("dc_motor")
    study = jfdi.Study(name="x", model="dc_motor", t_end=0.01, dt=0.001, scenarios=4)
    runner = kernel.make_runner(study, model, 1.0, 4)
    with pytest.raises(ValueError, match="1 to 4 scenarios"):
        runner.run(jfdi.generate_scenarios(study, model, 8), 0, 5)


# -- real studies -------------------------------------------------------------------------------

FAST = """\
name = "fast"
model = "dc_motor"
t_end = 0.02
dt = 0.001
scenarios = 600
seed = 3
healthy_fraction = 0.5
{chunk}

[faults]
kinds = ["abrupt", "drift"]
magnitude = {{ low = 0.05, high = 0.5, symmetric = true }}
onset = [0.005, 0.015]
drift_duration = [0.002, 0.01]

[noise]
sigma = [0.0, 0.001]

[detector]
calibration = 16
window = 0.005
"""


def fast_study(path, chunk: int = 0):
    path.write_text(FAST.format(chunk=f"chunk = {chunk}" if chunk else ""))
    return path


def run_counting(study, out, scenarios=None):
    """``run_study`` with the real kernel wrapped to count its traces."""
    traces = []

    def counting(*args):
        traces.append(args[1]["param"].shape)
        return kernel._sharded_chunk_kernel(*args)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(kernel, "_kernel", eqx.filter_jit(counting))
        jfdi.run_study(study, out, scenarios=scenarios, progress=False, log=quiet)
    return pd.read_parquet(out / "scenarios.parquet"), traces


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The fast study at 600 scenarios in one chunk (passes of CPU_LANES on one device)."""
    tmp = tmp_path_factory.mktemp("ref")
    df, traces = run_counting(fast_study(tmp / "fast.toml", 600), tmp / "out")
    assert traces == [(lane_layout(600).size,)]  # one compile, at the padded layout
    return df


@pytest.mark.parametrize("chunk", [1, 7, 255, 257])
def test_odd_chunk_sizes(chunk, reference, tmp_path):
    # Chunks of one or seven: fewer scenarios, same study (each chunk is a whole pass of
    # CPU_LANES lanes; a dozen chunks of one test the chunking as well as sixty).
    n = 600 if chunk > 7 else {1: 12, 7: 60}[chunk]
    df, traces = run_counting(fast_study(tmp_path / "fast.toml", chunk), tmp_path / "out", n)
    assert traces == [(lane_layout(chunk).size,)]  # one compile, calibration included
    assert len(df) == n and (df["scenario"].to_numpy() == np.arange(n)).all()
    assert (df["status"] == "ok").all()
    if n == len(reference):
        pd.testing.assert_frame_equal(df, reference, check_exact=True)


@pytest.mark.parametrize("scenarios", [2049, 3000, 4097])
def test_scenario_counts_beyond_one_pass(scenarios, tmp_path):
    """Chunks of an eighth of the study: several passes per device, not a whole number of
    default passes (the counts that used to crash in the pass split)."""
    df, traces = run_counting(fast_study(tmp_path / "fast.toml"), tmp_path / "out", scenarios)
    assert len(traces) == 1
    assert len(df) == scenarios and (df["scenario"].to_numpy() == np.arange(scenarios)).all()
    assert (df["status"] == "ok").all()


def test_three_devices_give_the_one_device_results(reference, tmp_path):
    """``jfdi run`` with three XLA host devices and a chunk that is a whole number of passes on
    none of them gives the in-process, one-device results bit for bit."""
    study = fast_study(tmp_path / "fast.toml", 257)
    env = {**CLI_ENV, "XLA_FLAGS": "--xla_force_host_platform_device_count=3"}
    cmd = [sys.executable, "-m", "jfdi._cli", "run", str(study), "--out", str(tmp_path / "out")]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    df = pd.read_parquet(tmp_path / "out" / "scenarios.parquet")
    pd.testing.assert_frame_equal(df, reference, check_exact=True)


def test_executors_share_one_interface():
    local = inspect.signature(executors.LocalExecutor.run)
    assert inspect.signature(executors.DaskExecutor.run) == local
    assert list(local.parameters) == ["self", "todo", "store"]
