"""The fault vocabulary: targets, profiles, fault specs, the one conversion from a study's
relative magnitude to an absolute value, and scenarios built from specs."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import jfdi
from jfdi._scenario import faults as fv
from jfdi._scenario.faults import (
    ABRUPT,
    DRIFT,
    KINDS,
    PROFILE_LABELS,
    Faults,
    FaultSpec,
    Profile,
    Target,
    TargetKind,
    absolute_value,
    check_faults,
)


def test_public_names_live_in_scenario():
    assert jfdi.FaultSpec is FaultSpec
    assert jfdi.make_faults is fv.make_faults
    from jfdi._scenario import scenario
    from jfdi._simulate import single

    assert jfdi.make_scenario is scenario.make_scenario
    assert jfdi.stack_scenarios is scenario.stack_scenarios
    # The old import path still works (re-exported).
    assert single.FaultSpec is FaultSpec and single.check_faults is check_faults


def test_profiles_and_codes():
    assert (ABRUPT, DRIFT) == (0, 1) and type(ABRUPT) is int
    assert KINDS == {"abrupt": ABRUPT, "drift": DRIFT}
    assert PROFILE_LABELS[ABRUPT] == "abrupt" and PROFILE_LABELS[DRIFT] == "drift"
    assert Profile(DRIFT).label == "drift"


@pytest.mark.parametrize(
    "text, spec",
    [
        ("b=1.0@3.5", FaultSpec("b", 1.0, 3.5)),
        (" Ra = 1.5 @0.5:1.5 ", FaultSpec("Ra", 1.5, 0.5, 1.5)),
    ],
)
def test_fault_spec(text, spec, model):
    got = FaultSpec.parse(text)
    assert got == spec
    assert FaultSpec.parse(str(got)) == got
    assert got.target == Target(TargetKind.PARAMETER, spec.param)
    assert got.target.index(model) == model.parameter_names.index(spec.param)
    assert got.profile == (Profile.ABRUPT if spec.t1 is None else Profile.DRIFT)
    assert got.kind == got.profile.label


@pytest.mark.parametrize(
    "text, message",
    [
        ("b=1.0", "expected PARAM=VALUE@T0"),
        ("b=x@1", "must be numbers"),
    ],
)
def test_fault_spec_errors(text, message):
    with pytest.raises(jfdi.JfdiInputError, match=message):
        FaultSpec.parse(text)


@pytest.mark.parametrize(
    "spec, message",
    [
        (FaultSpec("nope", 1.0, 1.0), "unknown parameter 'nope'"),
        (FaultSpec("b", float("nan"), 1.0), "value must be finite"),
        (FaultSpec("b", -1.0, 1.0), "must stay positive"),
        (FaultSpec("b", 1.0, 3.0), r"outside \[0, 2.0\]"),
        (FaultSpec("b", 1.0, 1.0, 0.5), "must be after"),
    ],
)
def test_check_faults(spec, message, model):
    with pytest.raises(jfdi.JfdiInputError, match=message):
        check_faults(model, [spec], 2.0)


def test_relative_and_absolute_faults_agree(model):
    """A study's relative fault and a single run's absolute one, through the one conversion,
    are the same fault arrays."""
    names = model.parameter_names
    b = names.index("b")
    plant = jnp.stack([model.params[p] for p in names])[:, None]  # (parameter, 1 lane)
    rel = Faults.relative(
        plant,
        jnp.array([b]),
        jnp.array([DRIFT]),
        jnp.array([0.5]),
        jnp.array([1.0]),
        jnp.array([2.0]),
    )
    value = float(absolute_value(model.params["b"], 0.5))
    assert value == float(model.params["b"]) * 1.5
    spec = fv.make_faults(model, [FaultSpec("b", value, 1.0, 2.0)])
    for field in ("param", "kind", "value", "t0", "t1", "active"):
        np.testing.assert_array_equal(getattr(rel, field)[:, 0], getattr(spec, field), field)


def test_healthy_lanes_are_inactive(model):
    plant = jnp.stack([model.params[p] for p in model.parameter_names])[:, None]
    nan = jnp.array([jnp.nan])
    f = Faults.relative(plant, jnp.array([-1]), jnp.array([-1]), jnp.array([0.0]), nan, nan)
    assert not bool(f.active[0, 0]) and float(f.t0[0, 0]) == 0.0 and int(f.kind[0, 0]) == ABRUPT


def test_make_scenario(model):
    s = jfdi.make_scenario(model, [FaultSpec("b", 1.0, 0.5)], noise=1e-3, seed=2, index=4)
    assert s.sigma.shape == (model.n_states + model.n_inputs,)
    assert bool(s.faults.active[0])
    batch = jfdi.stack_scenarios([s, jfdi.make_scenario(model, [FaultSpec("b", 1.0, 0.7)])])
    assert batch.faults.t0.shape == (1, 2)
    with pytest.raises(jfdi.JfdiInputError, match="noise"):
        jfdi.make_scenario(model, noise=-1.0)
