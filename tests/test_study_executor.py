"""The executor: a chunk of any size on any device count runs as whole passes of one lane
count (the layout for every count 1..600 on 1..3 devices, the passes of one program giving
every lane back), and real
studies run at any scenario count and chunk size with one compile, their results not
depending on the chunking or the device count."""

from __future__ import annotations

import inspect
import subprocess
import sys
import types

import equinox as eqx
import numpy as np
import pandas as pd
import pytest
from helpers import CLI_ENV, quiet

import jfdi
from jfdi._study import executors, kernel
from jfdi._study.kernel import lane_layout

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


def _lane_table(n: int):
    """A stand-in scenario table whose arrays name their lane (one fault slot)."""
    lanes = np.arange(n)
    fault = {"param": lanes, "kind": lanes % 3, "magnitude": lanes + 0.5, "onset": lanes * 0.1}
    fault["t1"] = fault["onset"] + 1
    return types.SimpleNamespace(
        fault=lambda j: fault,
        noise=np.stack([lanes * 1.0, -lanes * 1.0]),
        plant_scale=np.ones((2, n)),
        process=None,
        extra=np.zeros((0, n)),
    )


@pytest.mark.parametrize("devices", [1, 2, 3])
def test_passes_give_every_lane_back(devices, monkeypatch):
    """A chunk runs as passes of one program, each padded to whole lanes on every device:
    every lane comes back in its place, padding sliced off (a kernel that echoes its
    arrays)."""
    calls = []

    def echo(model, arrays, config, detector):
        calls.append(arrays["param"].shape[-1])
        out = {k: arrays[k] for k in ("param", "noise", "onset")}
        # e.g. the crossings of an empty threshold grid: joined with its empty axis kept
        return out | {"empty": np.zeros((0, arrays["param"].shape[-1]))}

    monkeypatch.setattr(kernel, "_kernel", echo)
    monkeypatch.setattr(kernel, "lane_layout", lambda n: lane_layout(n, devices, 7))
    config = jfdi.SimConfig.make(1.0, 0.1)
    for size in (1, 7, 20, 64):
        n = 3 * size + 1
        table = _lane_table(n)
        runner = kernel.Runner(None, config, None, size, seed=0)
        for lo in range(0, n, size):
            hi = min(n, lo + size)
            calls.clear()
            got = runner.fetch(runner.launch(table, lo, hi), hi - lo)
            np.testing.assert_array_equal(got["param"], np.arange(lo, hi))
            np.testing.assert_array_equal(got["noise"], table.noise[:, lo:hi])
            np.testing.assert_array_equal(got["onset"], table.fault(0)["onset"][lo:hi])
            assert got["empty"].shape == (0, hi - lo)
            assert set(calls) == {devices * 7}  # one program: a pass on every device
            assert len(calls) == -(-(hi - lo) // (devices * 7))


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
    assert traces == [(lane_layout(600).pass_size,)]  # one compile: one pass of the layout
    return df


@pytest.mark.parametrize("chunk", [1, 7, 255, 257])
def test_odd_chunk_sizes(chunk, reference, tmp_path):
    # Chunks of one or seven: fewer scenarios, same study (each chunk is a whole pass of
    # CPU_LANES lanes; a dozen chunks of one test the chunking as well as sixty).
    n = 600 if chunk > 7 else {1: 12, 7: 60}[chunk]
    df, traces = run_counting(fast_study(tmp_path / "fast.toml", chunk), tmp_path / "out", n)
    assert traces == [(lane_layout(chunk).pass_size,)]  # one compile, calibration included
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
