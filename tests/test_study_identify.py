"""Batch identification for studies (jfdi._study.identify): the ``[identify]`` section's
parser, the vmapped fits on re-simulated scenarios, and the summary's statistics.

References: the faults that generated the scenarios (noise-free, onsets on the sample grid:
the fit must return them to rounding), and hand-computed medians, quantiles and coverage.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi._errors import JfdiInputError
from jfdi._scenario.scenario import make_scenario, stack_scenarios
from jfdi._simulate.config import Detector, SimConfig
from jfdi._study.identify import (
    IdentifySettings,
    estimate_columns,
    identification_summary,
    identify_scenarios,
    measure_scenarios,
    parse_identify,
)


def test_parse_identify():
    assert parse_identify(None) == IdentifySettings(False, None, 8)
    assert parse_identify({"enabled": True, "window": 0.5, "iterations": 4}) == (
        IdentifySettings(True, 0.5, 4)
    )
    for table, msg in (
        ({"enable": True}, "no key 'enable'"),
        ({"enabled": 1}, "enabled must be true or false"),
        ({"window": -1.0}, "window must be a positive"),
        ({"window": float("nan")}, "window must be a positive"),
        ({"iterations": 0}, "iterations must be a whole number"),
        ({"iterations": 2.5}, "iterations must be a whole number"),
    ):
        with pytest.raises(JfdiInputError, match=msg):
            parse_identify(table, "s.toml")


def test_batch_fit_recovers_the_faults():
    model = jfdi.load_model("dc_motor")
    dt, t_end = 1e-3, 2.0
    faults = [("b", 0.8, 1.2), ("Re", 12.0, 1.0), ("Ra", 1.5, 1.4)]
    batch = stack_scenarios(
        [make_scenario(model, [jfdi.FaultSpec(p, v, t)], noise=0.0) for p, v, t in faults]
    )
    config = SimConfig.make(t_end, dt, noise=False)
    det = Detector(jnp.asarray(1e-3), jnp.zeros((0,)), window=200)
    summary, meas = measure_scenarios(model, batch, config, det)
    alarm = np.asarray(summary.alarm)
    assert meas.shape == (3, model.n_states + model.n_inputs, 2001) and np.all(np.isfinite(alarm))
    param = np.array([model.parameter_names.index(p) for p, _, _ in faults])
    sigma = np.zeros((3, meas.shape[1]))
    est = identify_scenarios(model, meas, alarm, param, sigma, dt, IdentifySettings(True, 0.1, 8))
    true = np.array([v for _, v, _ in faults])
    nominal = np.array([float(model.params[p]) for p, _, _ in faults])
    np.testing.assert_allclose(est["value"], true, rtol=1e-7)
    np.testing.assert_allclose(est["onset"], [t for _, _, t in faults], atol=1e-9)
    cols = estimate_columns(est, true, nominal)
    assert np.all(np.abs(cols["estimate_rel_error"]) < 1e-6)
    # A wrong "true" value far outside the interval is not covered.
    assert not np.any(estimate_columns(est, true * 1.1, nominal)["estimate_ok"])


def test_identification_summary():
    frame = pd.DataFrame(
        {
            "fault": ["b", "b", "Re", "Re"],
            "estimate_rel_error": [0.1, -0.3, 0.2, np.nan],
            "estimate_ok": [True, False, True, True],
        }
    )
    s = identification_summary(frame)
    assert s["median_abs_rel_error"] == pytest.approx(0.2)
    assert s["p90_abs_rel_error"] == pytest.approx(np.quantile([0.1, 0.2, 0.3], 0.9))
    assert s["coverage"] == pytest.approx(0.75)
    assert s["by_fault"]["b"]["coverage"] == 0.5 and s["by_fault"]["Re"]["identified"] == 2
    assert s["by_fault"]["Re"]["median_abs_rel_error"] == pytest.approx(0.2)
