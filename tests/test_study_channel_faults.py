"""Studies with sensor and actuator faults (issue 15): the [faults] keys and their refusals,
the draws (target, then name, then mode; stuck abrupt; bias relative to the channel's RMS),
and a small mixed study's outputs (target and mode columns, by_target / by_mode, a confusion
over every fault class).

References: the spec's rules (one-line errors naming file, section and field); the RMS of the
healthy noise-free run recomputed here from a single run; parametric studies' files as
before (the pinned columns unchanged, target/mode every fault a parameter)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi._scenario.faults import MODES
from jfdi._study.generate import channel_rms, generate_scenarios

BASE = dict(name="mixed", model="dc_motor_drive", t_end=2.0, dt=0.01, seed=3)
MIXED = dict(targets=["parameters", "sensors", "actuators"], sensor_modes=["bias", "stuck"])


def test_parametric_study_resolves_as_before():
    s = jfdi.Study(**BASE)
    assert s.targets == ("parameters",) and not s.channel_targets
    assert "targets" not in s.to_dict()["faults"]
    m = jfdi.Study(**BASE, **MIXED)
    assert m.to_dict()["faults"]["targets"] == list(MIXED["targets"])
    assert jfdi.Study.from_dict(m.to_dict()) == m.replace(source="<study>")


@pytest.mark.parametrize(
    "key, value, words",
    [
        ("targets", ["params"], "[faults] targets: "),
        ("sensor_modes", ["offset"], "[faults] sensor_modes: "),
        ("actuator_modes", ["bias"], "[faults] actuator_modes: "),
        ("sensors", "some", "[faults] sensors: "),
    ],
)
def test_bad_keys_one_line(key, value, words):
    with pytest.raises(jfdi.JfdiInputError) as e:
        jfdi.Study(**BASE, **{key: value})
    assert words in str(e.value) and "\n" not in str(e.value)


def test_unknown_sensor_refused(tmp_path):
    study = jfdi.Study(**BASE, **MIXED, sensors=["torque"], scenarios=10)
    with pytest.raises(jfdi.JfdiInputError, match="faults.sensors: unknown sensor 'torque'"):
        jfdi.run_study(study, tmp_path / "out", progress=False)
    assert not (tmp_path / "out" / "spec.json").exists()


def test_draws():
    model = jfdi.load_model("dc_motor_drive")
    study = jfdi.Study(**BASE, **MIXED, scenarios=600, healthy_fraction=0.2)
    t = generate_scenarios(study, model)
    again = generate_scenarios(study, model)
    assert all(
        np.array_equal(getattr(t, f), getattr(again, f), equal_nan=True)
        for f in ("target", "mode", "channel", "value")
    )
    assert set(np.unique(t.target)) == {-1, 0, 1, 2}
    assert np.all((t.param >= 0) == (t.target == 0))
    assert np.all(t.kind[t.mode == MODES["stuck"]] == 0)  # stuck is abrupt
    assert set(np.unique(t.mode[t.target == 1])) == {MODES["bias"], MODES["stuck"]}
    assert set(np.unique(t.mode[t.target == 2])) == {MODES["gain"], MODES["stuck"]}
    # The parametric draws are the parametric study's where the target is a parameter.
    p = generate_scenarios(jfdi.Study(**BASE, scenarios=600, healthy_fraction=0.2), model)
    np.testing.assert_array_equal(t.param[t.target == 0], p.param[t.target == 0])
    # Bias relative to the channel's RMS in the healthy noise-free run.
    run = jfdi.run_single(model, (), t_end=2.0, dt=0.01, threshold=np.inf, iso_thresholds=np.inf)
    rms = np.sqrt(np.mean(run.trajectory["readings"] ** 2, axis=0))
    np.testing.assert_allclose(channel_rms(study, model)["sensors"], rms, rtol=1e-12)
    b = (t.target == 1) & (t.mode == MODES["bias"])
    np.testing.assert_allclose(t.value[b], t.magnitude[b] * rms[t.channel[b]], rtol=1e-12)


def test_small_mixed_study(tmp_path):
    study = jfdi.Study(
        **BASE,
        **MIXED,
        scenarios=64,
        calibration=16,
        chunk=32,
        noise=[1e-3],
        onset=[0.5, 1.2],
        healthy_fraction=0.25,
    )
    summary = jfdi.run_study(study, tmp_path / "out", progress=False)
    df = pd.read_parquet(tmp_path / "out" / "scenarios.parquet")
    assert {"target", "mode"} <= set(df.columns)
    assert set(df.target) == {"none", "parameter", "sensor", "actuator"}
    sensors = df[df.target == "sensor"]
    assert set(sensors.fault) <= {"ia", "ie", "w"} and set(sensors["mode"]) <= {"bias", "stuck"}
    assert set(summary["by_target"]) == {"parameter", "sensor", "actuator"}
    assert {"n", "detection_rate", "median_delay"} <= set(summary["by_mode"]["stuck"])
    assert summary["by_target"]["sensor"]["n"] == len(sensors)
    labels = summary["confusion"]["labels"]
    assert "ie" in labels and any("w" in lab.split("|") for lab in labels)
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert on_disk["by_mode"] == summary["by_mode"]
    assert (tmp_path / "out" / "figures" / "targets.png").stat().st_size > 0
    # Every detected sensor fault's true class names its sensor.
    d = sensors[sensors.detected]
    assert all(f in c.split("|") for f, c in zip(d.fault, d.true_class, strict=True))
