"""Batched simulation (jfdi._simulate.loop): 1000 scenarios through vmap equal their single
runs and the states-major batched call, compiled once; a lane's plant does not depend on its
batch-mates (also with RK4 substeps and a batch-mate's fault instant inside an interval).

Reference: the same scenario run alone (one lane) through the same compiled function.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from helpers import (
    N_SCENARIOS,
    F,
    assert_summaries_close,
    lane,
    no_alarm_detector,
    random_scenarios,
    simulate_jit,
)

import jfdi


def test_vmap_equals_loop_and_batched(model, short):
    scenarios = random_scenarios(model, 0)
    assert scenarios.faults.param.shape == (1, N_SCENARIOS)
    out = short.vmapped(scenarios)
    assert out.score.shape == (N_SCENARIOS,) and out.r_max.shape == (N_SCENARIOS, 3)
    assert np.all(np.asarray(out.status) == 0)
    assert np.all(np.isfinite(np.asarray(out.score)))
    n_alarms = int(np.sum(~np.isnan(np.asarray(out.alarm))))
    assert 0 < n_alarms < N_SCENARIOS  # a mix of detected and undetected scenarios

    rng = np.random.default_rng(1)
    for i in rng.choice(N_SCENARIOS, 20, replace=False):
        alone, _ = short.single(lane(scenarios, i))
        assert alone.score.shape == ()
        assert_summaries_close(jax.tree.map(lambda a, i=i: a[i], out), alone)

    # The states-major batched call (trailing batch axis, no vmap) gives the same numbers.
    states_major, _ = short.single(scenarios)
    assert states_major.r_max.shape == (3, N_SCENARIOS)
    assert_summaries_close(jax.tree.map(lambda a: jnp.moveaxis(a, 0, -1), out), states_major)

    # A second batch of the same shape reuses the compiled function (assert_max_traces).
    other = short.vmapped(random_scenarios(model, 7))
    assert not np.allclose(np.asarray(other.score), np.asarray(out.score))
    assert eqx.debug.get_num_traces(short.counted) == 1


SUBSTEP_CONFIG = dict(t_end=1.0, dt=1e-2, max_step=5e-3, noise=False)  # 2 RK4 substeps


def plant_alone_and_in_batch(model, neighbour):
    """A healthy lane's plant trajectory alone and batched (states-major) with ``neighbour``."""
    config = jfdi.SimConfig.make(**SUBSTEP_CONFIG)
    assert config.substeps == 2
    det = no_alarm_detector()
    healthy = jfdi.make_scenario(model)
    _, alone = simulate_jit(model, healthy, config, det, True)
    _, batch = simulate_jit(model, jfdi.stack_scenarios([healthy, neighbour]), config, det, True)
    return np.asarray(alone["x"]), np.asarray(batch["x"])[..., 0]


def test_batched_lane_equals_alone_with_substeps(model):
    # Neighbour with a fault instant on the sample grid (no interval is split).
    alone, batched = plant_alone_and_in_batch(model, jfdi.make_scenario(model, [F("b", 0.8, 0.5)]))
    np.testing.assert_allclose(batched, alone, rtol=1e-13, atol=0)


def test_batch_composition_does_not_change_a_lane(model):
    """A batch-mate's fault instant inside a sample interval splits that interval for the
    batch-mate only: this lane keeps its plain substeps (regression: the split used to be
    taken for the whole batch, changing other lanes at the 1e-10 level)."""
    alone, batched = plant_alone_and_in_batch(
        model, jfdi.make_scenario(model, [F("b", 0.8, 0.505)])
    )
    np.testing.assert_allclose(batched, alone, rtol=1e-13, atol=0)
