"""The residual families' registry (jfdi._registry): every stage reads a family's facts from
its descriptor, so the facts must be what the time loop and the study do."""

import numpy as np
import pytest

import jfdi
from jfdi._detect.families import FamilySettings, family_detector
from jfdi._detect.rule import joint_families
from jfdi._registry import (
    CHANNEL_TARGETS,
    DIRECTED_FAMILIES,
    FAMILIES,
    ISOLATING,
    PATTERN_ORDER,
    REGISTRY,
    TARGET_LABELS,
    TARGET_REGISTRY,
    target_names,
)
from jfdi._simulate.families import component_names, family_availability, family_sizes


def test_orders_and_derived_constants():
    assert FAMILIES[:3] == ("energy", "state", "arr")  # the pinned output order
    assert FAMILIES == ("energy", "state", "arr", "kalman")
    assert sorted(PATTERN_ORDER) == sorted(FAMILIES)
    assert PATTERN_ORDER[0] == ISOLATING == "state"
    assert DIRECTED_FAMILIES == ("arr",)
    assert all(f.name == n for n, f in REGISTRY.items())
    assert {f.pattern for f in REGISTRY.values()} <= {"isolation", "components", "alarm"}


@pytest.mark.parametrize("family", FAMILIES)
def test_restart_and_lag_reach_the_loop_part(family):
    det = family_detector(family, FamilySettings("cusum"), 1.0, (1.0, 1.0), 0.01)
    monitor = det.monitor(0.01, np.float64, restart=50)
    if REGISTRY[family].white:  # its value is its own increment: from zero every sample
        assert (monitor.restart, monitor.lag) == (1, 0)
        return
    assert monitor.restart == (50 if REGISTRY[family].restarts else 0)
    assert monitor.lag == REGISTRY[family].lag


@pytest.mark.parametrize("family", FAMILIES)
def test_max_is_normalised_unless_in_joules(family):
    assert FamilySettings("max").normalised(family) is not REGISTRY[family].joules
    assert FamilySettings("cusum").normalised(family)
    assert REGISTRY[family].symbol in FamilySettings("max").units(family)


@pytest.mark.parametrize("name", ["dc_motor", "dc_motor_sensed", "three_tank_sensed"])
def test_availability_and_components_follow_the_needs(name):
    model = jfdi.load_model(name)
    avail, sizes = family_availability(model), family_sizes(model)
    for f in FAMILIES:
        assert (avail[f] is None) == (sizes[f] > 0)
        if avail[f] is None:
            assert len(component_names(model, f)) == sizes[f]
    assert avail["energy"] == avail["state"]  # both need the measured states
    assert (avail["arr"] is None) == bool(model.detector_names)


def test_joint_pattern_order():
    runs = FAMILIES
    assert joint_families(("energy",), runs) == ()  # the paper's rule
    assert joint_families(("arr", "energy"), runs) == ("arr", "energy")
    assert joint_families(("energy", "state"), runs) == ("state", "energy")
    # only an alarm bit: the state residuals isolate beside it
    assert joint_families(("energy", "arr"), ("energy", "state")) == ("state", "energy")


@pytest.mark.parametrize("family", FAMILIES)
def test_each_family_names_its_part_builder(family):
    from jfdi._registry import part_builder

    assert callable(part_builder(family))
    assert REGISTRY[family].part.startswith("jfdi._residuals.")


@pytest.mark.parametrize("name", ["max", "mean", "cusum", "directed"])
def test_each_statistic_is_built_from_its_registry_entry(name):
    from jfdi._detect.statistics import make_statistic
    from jfdi._registry import STATISTIC_REGISTRY, STATISTICS, statistic_builder

    assert name in STATISTICS and callable(statistic_builder(name))
    stat = make_statistic(name, 1.0, 0.01, window=0.05, scale=2.0, drift=0.5)
    if STATISTIC_REGISTRY[name].window:
        assert stat.window == 5
        with pytest.raises(ValueError, match="needs a window"):
            make_statistic(name, 1.0, 0.01)
    settings = FamilySettings(
        name,
        window=0.05,
        parameter="b" if STATISTIC_REGISTRY[name].designed else None,
        magnitude=0.5 if STATISTIC_REGISTRY[name].designed else None,
    )
    assert settings.increments is STATISTIC_REGISTRY[name].increments
    assert ("CUSUM" in settings.units("state")) is STATISTIC_REGISTRY[name].accumulates


@pytest.mark.parametrize("name", ["dc_motor", "dc_motor_sensed", "three_tank_sensed"])
def test_each_family_signature_has_the_loop_parts_components(name):
    # The joint pattern's features are the signatures' components, and its values the loop
    # parts' components: the two must be the same residuals in the same order.
    from jfdi._bondgraph.fault_signatures import family_signature
    from jfdi._model.ph import sensor_names

    model = jfdi.load_model(name)
    table = jfdi.isolation_table(model)
    avail = family_availability(model)
    for f in FAMILIES:
        sig = family_signature(f, model, table)
        assert set(sig.parameters) == set(table.parameters)
        assert list(sig.channels) == list(CHANNEL_TARGETS)
        assert list(sig.channels["sensor"]) == list(sensor_names(model))
        assert list(sig.channels["actuator"]) == list(model.input_names)
        channel_hits = [h for faults in sig.channels.values() for h in faults.values()]
        hits = [*sig.parameters.values(), *channel_hits]
        assert all(h <= set(sig.components) for h in hits)
        if avail[f] is None:
            names = component_names(model, f)
            prefix = REGISTRY[f].column if REGISTRY[f].components == "states" else ""
            assert sig.components == tuple(prefix + c for c in names)
        else:  # a family that does not run is reached by no channel fault
            assert not any(channel_hits)


def test_fault_targets_are_described_once():
    # The target codes index TARGET_LABELS; every mode a target takes, draws or identifies is
    # a Mode; the names each target hits are the model's own; the study file's targets and
    # drawn modes are the registry's.
    import dataclasses

    from jfdi._model.ph import sensor_names
    from jfdi._scenario.faults import MODES, TargetKind
    from jfdi._study.spec import TARGETS, Study

    assert [TARGET_REGISTRY[t].code for t in TARGET_LABELS] == list(range(len(TARGET_LABELS)))
    assert {k.value for k in TargetKind} == set(TARGET_LABELS)
    assert CHANNEL_TARGETS == ("sensor", "actuator")
    for t in TARGET_REGISTRY.values():
        assert set(t.drawn) <= set(t.modes) <= set(MODES)
        assert set(t.identified) <= set(t.modes)
        assert t.channel == (t.name in CHANNEL_TARGETS)
    for name in ("dc_motor", "dc_motor_sensed", "three_tank_sensed"):
        model = jfdi.load_model(name)
        assert target_names("parameter", model) == tuple(model.parameter_names)
        assert target_names("sensor", model) == sensor_names(model)
        assert target_names("actuator", model) == tuple(model.input_names)
    assert TARGETS == tuple(TARGET_REGISTRY[t].key for t in TARGET_LABELS)
    defaults = {f.name: f.default for f in dataclasses.fields(Study)}
    for t in CHANNEL_TARGETS:
        assert defaults[TARGET_REGISTRY[t].modes_key] == TARGET_REGISTRY[t].drawn
