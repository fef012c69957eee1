"""Event flags of the fixed-step plant (jfdi._plant.events): every sample interval that holds a
fault instant is flagged for splitting, also instants next to samples, in float32 and float64.

Reference: the exact in-loop test (e > t) & (e < t + dt) evaluated for every interval.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import jfdi


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_event_flags_cover_every_interval_with_an_instant(dtype):
    # The loop branches on precomputed flags; every interval the exact in-loop test
    # (e > t) & (e < t + dt) finds an instant in must be flagged, also next to samples.
    from jfdi._plant.events import event_steps as _event_steps

    config = jfdi.SimConfig.make(2.0, 1e-3, dtype=dtype)
    rng = np.random.default_rng(0)
    k = rng.integers(1, 2000, 300)
    e = np.concatenate([rng.uniform(0, 2.0, 700), k * 1e-3, k * 1e-3 + 1e-12, k * 1e-3 - 1e-12])
    e = np.concatenate([e, [-1.0, 0.0, 2.0, 5.0]]).reshape(2, -1)  # inactive, edges
    events = jnp.asarray(e, dtype)
    dt = jnp.asarray(config.dt, dtype)
    flags = np.asarray(_event_steps(events, dt, config))
    t = (jnp.arange(1, config.n_steps + 1) - 1).astype(dtype) * dt
    inside = np.asarray(
        jnp.any(
            (events.reshape(-1)[None] > t[:, None])
            & (events.reshape(-1)[None] < (t + dt)[:, None]),
            axis=1,
        )
    )
    assert np.all(flags[inside])
    assert flags.sum() <= 2 * inside.sum() + 10  # and not much more
