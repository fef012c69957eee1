"""Records of any length share compiled programs (``jfdi._replay.padding``): the time loop's
``end`` (its state stops at that sample) against the shorter loop itself, the restart window
as data against the window as a constant of the program, and ``jfdi.detect`` of a second
record of another length compiling nothing.

References: the loop over exactly the record's samples (the same function at the shorter
horizon), and the window held by the program (an int, as studies compile it).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.monitoring
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi._errors import JfdiInputError
from jfdi._replay.padding import padded_length
from jfdi._scenario.scenario import make_scenario, stack_scenarios
from jfdi._simulate.config import Detector, SimConfig
from jfdi._simulate.loop import simulate

DT = 0.01
_simulate = eqx.filter_jit(simulate)


@pytest.fixture(scope="module")
def batch(model):
    """Three noisy scenarios of a damper fault at 0.5 s (one healthy-looking lane each seed)."""
    faults = [jfdi.FaultSpec("b", 1.0, 0.5)]
    return stack_scenarios([make_scenario(model, faults, noise=1e-3, seed=s) for s in range(3)])


def _run(model, batch, t_end, window, end=None):
    config = SimConfig.make(t_end, DT, noise=True)
    detector = Detector(jnp.asarray(0.05), jnp.zeros((0,)), window=window)
    return _simulate(model, batch, config, detector, True, None, end)


def _leaves(tree):
    return [np.asarray(a) for a in jax.tree.leaves(tree)]


def _same(a, b, n=None):
    """Two runs' summaries (or trajectories, their first ``n`` rows) to rounding: the
    programs differ (XLA fuses them apart), so the last bits may; statuses and alarm times
    (sample times) exactly."""
    for x, y in zip(_leaves(a), _leaves(b), strict=True):
        y = y if n is None else y[:n]
        if x.dtype.kind in "iub":
            np.testing.assert_array_equal(x, y)
        else:
            scale = max(float(np.nanmax(np.abs(x), initial=0.0)), 1.0)
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-15 * scale)


@pytest.fixture(scope="module")
def reference(model, batch):
    """One second (100 steps), the window a constant of the program."""
    return _run(model, batch, 1.0, 10)


def test_a_loop_with_an_end_is_the_shorter_loop(model, batch, reference):
    ref, ref_traj = reference
    # 147 steps, stopped at sample 100: the reductions are the 100-step loop's.
    got, traj = _run(model, batch, 1.47, 10, jnp.asarray(100, jnp.int32))
    _same(ref, got)
    np.testing.assert_array_equal(np.asarray(ref.alarm), np.asarray(got.alarm))
    assert int(np.asarray(ref.status).max()) == 0 and np.isfinite(np.asarray(ref.alarm)).any()
    # The samples up to the end are the shorter loop's; the padding's rows are cut by the
    # callers.
    assert all(np.asarray(v).shape[0] == 148 for v in traj.values())
    _same(ref_traj, traj, 101)


@pytest.mark.parametrize("window", [0, 10, 33])
def test_the_window_as_data_is_the_window_as_a_constant(model, batch, window):
    const, const_traj = _run(model, batch, 1.0, window)
    data, data_traj = _run(model, batch, 1.0, jnp.asarray(window, jnp.int32))
    _same((const, const_traj), (data, data_traj))
    np.testing.assert_array_equal(np.asarray(const.alarm), np.asarray(data.alarm))


@pytest.mark.parametrize("bad", [jnp.asarray(-1, jnp.int32), jnp.asarray(2.0), True, 2.5, -3])
def test_a_bad_window_is_refused(bad):
    with pytest.raises(JfdiInputError, match="Detector.window"):
        Detector(jnp.asarray(1.0), jnp.zeros((0,)), window=bad)


def test_numpy_integer_window_is_a_constant():
    d = Detector(jnp.asarray(1.0), jnp.zeros((0,)), window=np.int64(7))
    assert type(d.window) is int and d.window == 7


@pytest.fixture(scope="module")
def logs(model, tmp_path_factory):
    """A 2-second log of the damper fault (2 001 samples) and its first 1 700 samples: two
    records of one rig, of other lengths in one padded length."""
    d = tmp_path_factory.mktemp("lengths")
    run = jfdi.run_single(
        model, [jfdi.FaultSpec("b", 1.0, 1.2)], t_end=2.0, dt=1e-3, noise=1e-3, seed=5
    )
    long, short = d / "long.csv", d / "short.csv"
    run.to_csv(long)
    pd.read_csv(long).iloc[:1700].to_csv(short, index=False)
    assert padded_length(2001) == padded_length(1700)
    return long, short


def test_a_record_of_another_length_compiles_nothing(model, logs):
    """The second record's calibration runs and replay are the first one's programs."""
    long, short = logs
    compiles = []

    def count(event, secs, **kw):
        if event.endswith("backend_compile_duration"):
            compiles.append(secs)

    first = jfdi.detect(model, long, identify=False)
    jax.monitoring.register_event_duration_secs_listener(count)
    try:
        second = jfdi.detect(model, short, identify=False)
    finally:
        jax.monitoring.unregister_event_duration_listener(count)
    assert compiles == []
    # The same rig, the same fault before the cut: the same R_d up to it, and the same class
    # (each record calibrated on its own horizon and window: close alarms).
    assert first.detected and second.detected
    assert first.isolated == second.isolated == "b"
    assert abs(first.alarm - second.alarm) < 0.05
    assert len(second.residuals) == 1700
    np.testing.assert_array_equal(
        first.residuals["R_d"].to_numpy()[:1700], second.residuals["R_d"].to_numpy()
    )
