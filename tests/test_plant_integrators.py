"""The plant's integrator interface (jfdi._plant: ``RK4Plant`` init / step / states, the
measurement step ``Sensors``), driven by hand with an event instant inside a sample interval.

Reference: the plant states ``simulate`` itself records for the same scenario (and, without
noise, the measurement equal to the state).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import jfdi
from jfdi._plant.dynamics import Dynamics
from jfdi._plant.events import event_instants
from jfdi._plant.measure import Sensors
from jfdi._plant.rk4 import RK4Plant


def test_rk4_plant_by_hand_matches_simulate():
    model = jfdi.load_model("dc_motor")
    scenario = jfdi.make_scenario(model, [jfdi.FaultSpec("Ra", 2.0, 0.01234)])
    config = jfdi.SimConfig.make(0.03, 1e-3, max_step=5e-4, noise=False)
    detector = jfdi.Detector(jnp.asarray(np.inf), jnp.zeros(0))
    _, traj = eqx.filter_jit(jfdi.simulate)(model, scenario, config, detector, record=("x",))
    assert set(traj) == {"x"}

    dt = jnp.asarray(config.dt)
    dyn = Dynamics(
        model,
        scenario.faults.profile(scenario.plant_params, model.parameter_names).at,
        jnp.dtype("float64"),
    )
    events = event_instants(model, scenario.faults, (), jnp.float64)
    plant = RK4Plant(dyn, events, dt, (), config.substeps, config.n_steps, config.t_end)
    state, flags, ok = plant.init(list(model.x0))
    assert ok is None and int(np.sum(flags)) >= 1
    step = eqx.filter_jit(plant.step)
    xs = [np.asarray(plant.states(state))]
    for k in range(1, config.n_steps + 1):
        state = step(state, jnp.asarray(k, jnp.int32), flags[k - 1])
        xs.append(np.asarray(plant.states(state)))
    np.testing.assert_allclose(np.stack(xs), traj["x"], rtol=1e-13, atol=1e-15)

    sensors = Sensors(dyn, [jnp.asarray(0.0)] * 3, [jnp.asarray(0.0)] * 2, scenario.key, dt, False)
    assert sensors.normals(jnp.asarray(1, jnp.int32)) == []
    xm, ym, u = sensors.measure(plant.states(state), jnp.asarray(config.n_steps), [])
    np.testing.assert_array_equal(np.asarray(xm), xs[-1])
    assert len(ym) == len(u) == model.n_inputs
