"""Sensor and actuator faults as identification candidates (jfdi._identify.recorded,
jfdi._recorded.identification.channel_candidates): a sensor's bias or gain and a source's
gain or offset fitted like a parameter's value, and chosen by cost against the parameters of
the same residual pattern.

References: the faults' true sizes and onsets (exact to the fit's tolerance noise-free,
within a few sd at σ = 10⁻³); the candidates' residual signatures, derived by hand from the
model's equations (a bias on the measured p enters r_p directly and r_φa through the nominal
vector field on the measured state; the source Va enters dφa/dt alone).
"""

from __future__ import annotations

import pandas as pd
import pytest

import jfdi
from jfdi._errors import JfdiInputError
from jfdi._recorded.identification import channel_candidates

DT = 1e-3


@pytest.fixture(scope="module")
def model():
    return jfdi.load_model("dc_motor")


def record(model, spec: str, noise: float = 0.0):
    run = jfdi.run_single(
        model,
        [jfdi.FaultSpec.parse(spec)],
        t_end=4.0,
        dt=DT,
        noise=noise,
        seed=3,
        threshold=1.0,
        iso_thresholds=[1.0] * 3,
    )
    return pd.DataFrame(run.columns())


def fit(model, frame, candidates):
    # A short window around the known onset: every call here shares one compiled fit.
    return jfdi.identify(model, frame, candidates, alarm=3.0, onset_window=0.05, fit_window=0.3)


def test_actuator_offset_noise_free(model):
    est = fit(model, record(model, "Va:offset=1.0@3.0"), ["Ra", "Va:offset"])
    best = est[0]
    assert best.parameter == "Va:offset" and best.nominal == 0.0
    assert best.value == pytest.approx(1.0, rel=1e-6)
    assert abs(best.onset - 3.0) <= 2 * DT
    assert best.reduced_cost < 1e-6 * est[1].reduced_cost


def test_candidates_of_a_pattern(model):
    # A bias on the measured momentum shows in r_p and, through the nominal vector field on
    # the measured state (dφa/dt = Va − Ra·φa/La − k·p/J), in r_φa.
    got = channel_candidates(model, ("phi_a", "p"))
    assert {"p:bias", "p:gain"} <= set(got)
    assert all(c.split(":")[1] in ("bias", "gain", "offset") for c in got)
    assert channel_candidates(model, ()) == []
    # The source Va enters dφa/dt alone.
    assert {"Va:gain", "Va:offset"} <= set(channel_candidates(model, ("phi_a",)))


@pytest.fixture(scope="module")
def bias_record(model):
    return record(model, "p:bias=0.05@3.0", noise=1e-3)


def test_sensor_bias_wins_over_the_parameters(model, bias_record):
    est = fit(model, bias_record, ["J", "p:bias"])
    best = est[0]
    assert best.parameter == "p:bias" and best.nominal == 0.0
    assert best.value == pytest.approx(0.05, rel=0.05)
    assert abs(best.value - 0.05) < 4 * best.sd  # σ = 10⁻³: the error is of the size sd says
    assert best.ci95[1] - best.ci95[0] == pytest.approx(2 * 1.959963984540054 * best.sd)
    assert abs(best.onset - 3.0) <= 2 * DT
    assert best.reduced_cost < 2 < est[1].reduced_cost


@pytest.mark.parametrize(
    "name, match",
    [
        ("q:bias", "no sensor or source 'q'"),
        ("p:stuck", "mode 'stuck' is not fitted"),
        ("Va:bias", "mode 'bias' is not fitted"),
        ("Jx", "unknown parameter 'Jx'"),
    ],
)
def test_bad_candidates_are_one_line_errors(model, bias_record, name, match):
    with pytest.raises(JfdiInputError, match=match) as e:
        fit(model, bias_record, [name])
    assert "\n" not in str(e.value)
