"""Host data onto the device without a program (jfdi/_host.py): the helpers give what
``jnp.asarray``/``jnp.stack`` give (values, dtype, weak type), and building a study's model,
runner and chunk, or a single run's scenarios and detector, lowers no program but the run's
own (outside a trace JAX stages each ``jnp`` call as a small program of its own)."""

from __future__ import annotations

import jax
import jax.monitoring
import jax.numpy as jnp
import numpy as np
import pytest

import jfdi
from jfdi._host import device_array, device_stack
from jfdi._scenario.faults import FaultSpec
from jfdi._scenario.scenario import make_scenario, stack_scenarios
from jfdi._study.generate import generate_scenarios
from jfdi._study.kernel import make_runner
from jfdi._study.spec import load_study

LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"


@pytest.mark.parametrize(
    "x, dtype",
    [
        (1.5, None),
        (3, None),
        (True, None),
        (2.0, float),
        ([1, 2], None),
        ([], None),
        ([0.1, 0.2], "float32"),
        (np.arange(3), None),
        (np.float64(2.0), None),
        (np.inf, None),
    ],
)
def test_device_array_is_asarray(x, dtype):
    got, want = device_array(x, dtype), jnp.asarray(x, dtype)
    assert isinstance(got, jax.Array)
    assert (got.dtype, got.weak_type, got.shape) == (want.dtype, want.weak_type, want.shape)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


@pytest.mark.parametrize(
    "xs", [[jnp.ones(2), jnp.zeros(2)], [jnp.asarray(1.0), jnp.asarray(2.0)], [np.ones(3)] * 2]
)
@pytest.mark.parametrize("axis", [0, -1])
def test_device_stack_is_stack(xs, axis):
    got, want = device_stack(xs, axis), jnp.stack(xs, axis)
    assert (got.dtype, got.weak_type, got.shape) == (want.dtype, want.weak_type, want.shape)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def lowered(fn):
    """The programs ``fn`` lowers a second time, JAX's in-process caches cleared: what a
    warm process lowers (each a cache lookup at least; the first call may also trace and
    keep programs that ``jfdi._exported`` lacks)."""
    fn()
    jax.clear_caches()
    seen = []

    def count(event, secs, **kw):
        if event == LOWER:
            seen.append(secs)

    jax.monitoring.register_event_duration_secs_listener(count)
    try:
        out = fn()
    finally:
        jax.monitoring.unregister_event_duration_listener(count)
    return out, len(seen)


def test_a_study_chunk_lowers_its_kernel_and_keys(studies):
    study = load_study(studies / "base.toml")

    def chunk():
        model = jfdi.load_model(study.model)
        runner = make_runner(study, model, 1.0, 16)
        table = generate_scenarios(study, model, 16)
        return runner.run(table, 0, 16)

    out, n = lowered(chunk)
    assert n == 2  # the chunk kernel and the noise keys' hash
    assert np.asarray(out.status).shape == (16,)


def test_building_single_runs_lowers_only_the_keys():
    model = jfdi.load_model("dc_motor")
    spec = FaultSpec.parse("Ra=1.2@1.0")

    def build():
        lanes = [make_scenario(model, [spec], noise=1e-3, seed=s) for s in range(3)]
        return stack_scenarios(lanes)

    batch, n = lowered(build)
    assert n == 1  # the noise keys' hash (noise._keys), compiled once per shape on purpose
    assert batch.sigma.shape[-1] == batch.process.shape[-1] == 3
