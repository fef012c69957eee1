"""Residual families in studies (jfdi._study: calibrate, store, spec): the family columns, the
detect rule of several families (OR of their alarms; score max_f score_f / threshold_f), the
joint calibration against fresh healthy runs, process-noise draws, and the spec's refusals.

References: the rule written out on the stored per-family columns with the resolved
thresholds of study.toml / resolved.json; the combined false-alarm rate of a second, all-healthy
study (another seed, the first study's thresholds given) whose Wilson 95 % interval must hold
the target; the gyrator modulus k conserves power, so the energy residual R_d does not see a
k fault while the state residuals do; the scenario draws of the same study without process
noise. The studies share one compiled kernel (same horizon, chunk, noise and process noise).
"""

from __future__ import annotations

import json
import re
import tomllib

import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi._errors import JfdiInputError
from jfdi._stats.metrics import rate
from jfdi._study.run import prepare

TARGET = 0.05
FAMILIES = ("energy", "state")  # the ones that run on dc_motor (no detectors: no ARRs)

# Half a second at 10 ms; k and Ra faults of ±50 % from 0.1-0.2 s; process noise on half
# the scenarios (a static part of the loop: every study here has it, so one compile).
BASE = """\
name = "{name}"
model = "dc_motor"
t_end = 0.5
dt = 0.01
scenarios = {scenarios}
seed = {seed}
healthy_fraction = {healthy}
chunk = 256

[faults]
parameters = ["k", "Ra"]
kinds = ["abrupt"]
magnitude = [-0.5, 0.5]
onset = [0.1, 0.2]

[noise]
sigma = [0.001]
process = [0.0, 0.01]

[detector]
calibration = {calibration}
target_false_alarm = 0.05
{detector}
"""


def quiet(*args, **kw):
    pass


def study_text(name, *, scenarios=128, seed=5, healthy=0.5, calibration=256, detector=""):
    return BASE.format(
        name=name,
        scenarios=scenarios,
        seed=seed,
        healthy=healthy,
        calibration=calibration,
        detector=detector,
    )


def run(tmp, name, text):
    path = tmp / f"{name}.toml"
    path.write_text(text)
    out = tmp / name
    jfdi.run_study(path, out, progress=False, log=quiet)
    resolved = json.loads((out / "resolved.json").read_text())
    toml = tomllib.loads((out / "study.toml").read_text())
    return pd.read_parquet(out / "scenarios.parquet"), resolved, toml, path


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    """``joint``: detect = energy and state; ``fresh``: 1000 healthy runs, another seed,
    the joint study's resolved thresholds given; ``default``: the joint study with the
    default detect rule."""
    tmp = tmp_path_factory.mktemp("families")
    # 8000 calibration runs against 1000 fresh ones: the calibrated thresholds' own error is
    # small beside the fresh rate's interval.
    text = study_text("joint", calibration=8000, detector='detect = ["energy", "state"]')
    joint = run(tmp, "joint", text)
    _, res, _, _ = joint
    fam = res["families"]
    given = (
        'detect = ["energy", "state"]\n'
        f"threshold = {res['threshold']!r}\n"
        f"isolation_thresholds = {res['isolation_thresholds']!r}\n\n"
        "[detector.state]\n"
        f"threshold = {fam['state']['threshold']!r}\n"
        f"spread = {fam['state']['spread']!r}\n"
    )
    fresh = run(
        tmp,
        "fresh",
        study_text("fresh", scenarios=1000, seed=23, healthy=1.0, calibration=16, detector=given),
    )
    default = run(tmp, "default", study_text("default"))
    return {"joint": joint, "fresh": fresh, "default": default}


def thresholds(resolved) -> dict:
    return {f: resolved["families"][f]["threshold"] for f in FAMILIES}


def test_columns_for_every_available_family(studies):
    df, resolved, toml, _ = studies["joint"]
    assert set(resolved["families"]) == set(FAMILIES)
    for f in FAMILIES:
        for col in ("score", "alarm", "detected", "delay"):
            assert f"{col}_{f}" in df.columns
    assert not any(c.endswith("_arr") for c in df.columns)
    # study.toml and resolved.json hold the same thresholds; the energy family's is the
    # [detector] threshold.
    assert toml["detector"]["threshold"] == resolved["threshold"] == thresholds(resolved)["energy"]
    assert toml["detector"]["state"]["threshold"] == thresholds(resolved)["state"]
    assert toml["detector"]["state"]["spread"] == resolved["families"]["state"]["spread"]


def test_detect_rule_is_the_or_of_the_families(studies):
    df, resolved, _, _ = studies["joint"]
    ok = df["status"] == "ok"
    assert ok.all()
    either = df["detected_energy"] | df["detected_state"]
    np.testing.assert_array_equal(df["detected"][ok], either[ok])
    thr = thresholds(resolved)
    want = np.maximum(df["score_energy"] / thr["energy"], df["score_state"] / thr["state"])
    np.testing.assert_allclose(df["score"], want, rtol=1e-12)
    np.testing.assert_allclose(df["alarm"], np.fmin(df["alarm_energy"], df["alarm_state"]))
    # A family's detection is its score over its threshold.
    for f in FAMILIES:
        np.testing.assert_array_equal(df[f"detected_{f}"], df[f"score_{f}"] > thr[f])


def test_k_fault_is_seen_by_the_state_family_only(studies):
    df, _, _, _ = studies["joint"]
    k = df[df["fault"] == "k"]
    assert len(k) >= 20 and set(np.sign(k["magnitude"])) == {-1.0, 1.0}
    assert k["detected_state"].all()
    assert k["detected"].all()
    # k is a gyrator modulus: power-conserving, R_d stays healthy (alarms at about the
    # healthy rate, never the rule).
    assert k["detected_energy"].mean() <= 0.2
    ra = df[df["fault"] == "Ra"]  # a dissipation fault: the energy family sees it
    assert ra["detected_energy"].mean() >= 0.9


def test_default_detect_is_the_energy_family(studies):
    df, resolved, toml, _ = studies["default"]
    assert "detect" not in toml["detector"]
    np.testing.assert_allclose(df["score"], df["score_energy"], rtol=1e-12, atol=0)
    np.testing.assert_array_equal(df["detected"], df["detected_energy"])
    np.testing.assert_array_equal(df["alarm"], df["alarm_energy"])
    assert "score_state" in df.columns  # every available family still runs
    # The energy family's own threshold (no common factor) is lower than the joint one.
    assert resolved["threshold"] < studies["joint"][1]["threshold"]


def test_joint_calibration_meets_target_on_fresh_runs(studies):
    df, resolved, _, _ = studies["fresh"]
    joint = studies["joint"][1]
    assert thresholds(resolved) == thresholds(joint)  # given thresholds are kept
    assert resolved["families"]["state"]["spread"] == joint["families"]["state"]["spread"]
    assert (df["fault"] == "none").all() and (df["status"] == "ok").all()
    far = rate(df["detected"])
    lo, hi = far["ci95"]
    assert lo <= TARGET <= hi, far
    # Neither family alone takes the whole target (both thresholds are raised together).
    assert rate(df["detected_energy"])["rate"] < TARGET
    assert rate(df["detected_state"])["rate"] < TARGET


def test_process_noise_levels_drawn_on_their_own(studies):
    df, _, _, path = studies["joint"]
    assert set(df["process_noise"]) == {0.0, 0.01}
    for part in (df[df["fault"] == "none"], df[df["fault"] != "none"]):
        assert set(part["process_noise"]) == {0.0, 0.01}
    # The same study without process noise draws the same scenarios.
    study, model = prepare(path)
    table = jfdi.generate_scenarios(study.replace(process=(0.0,)), model, len(df), seed=study.seed)
    np.testing.assert_array_equal(table.process, 0.0)
    np.testing.assert_array_equal(df["magnitude"], table.magnitude)
    np.testing.assert_array_equal(df["onset"], table.onset)
    np.testing.assert_array_equal(df["noise"], table.noise)
    names = np.asarray(model.parameter_names, object)[np.maximum(table.param, 0)]
    np.testing.assert_array_equal(df["fault"], np.where(table.healthy, "none", names))
    with_process = jfdi.generate_scenarios(study, model, len(df), seed=study.seed)
    np.testing.assert_array_equal(df["process_noise"], with_process.process)


# -- spec refusals -------------------------------------------------------------------------------

SMALL = study_text("refused", scenarios=4, calibration=4).replace("process = [0.0, 0.01]\n", "")


@pytest.mark.parametrize(
    ("model", "extra", "where"),
    [
        ("dc_motor", 'detect = ["energy", "bogus"]', r"\[detector\] detect: .*'bogus'"),
        ("dc_motor", 'detect = ["arr"]', r"\[detector\] detect: the arr family .*detectors"),
        ("dc_motor_sensed", '[detector.arr]\nstatistic = "mean"', r"\[detector\.arr\] .*window"),
        ("dc_motor", "[detector.state]\nspread = [1.0, 2.0]", r"\[detector\.state\] spread: .*3"),
        (
            "dc_motor",
            '[detector.state]\nstatistic = "cusum"\ndrift = true',
            r"\[detector\.state\] drift: .*True",
        ),
        (
            "dc_motor",
            '[detector.state]\nstatistic = "median"',
            r"\[detector\.state\] statistic: .*median",
        ),
    ],
    ids=[
        "unknown-family",
        "arr-without-detectors",
        "mean-without-window",
        "spread-length",
        "boolean-drift",
        "unknown-statistic",
    ],
)
def test_spec_errors_are_one_line(tmp_path, model, extra, where):
    text = SMALL.replace('model = "dc_motor"', f'model = "{model}"')
    if extra.startswith("["):
        text += "\n" + extra + "\n"
    else:
        text = text.replace("[detector]\n", f"[detector]\n{extra}\n")
    path = tmp_path / "refused.toml"
    path.write_text(text)
    with pytest.raises(JfdiInputError) as e:
        prepare(path)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    assert re.search(where, msg), msg
