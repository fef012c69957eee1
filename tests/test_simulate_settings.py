"""The simulation settings (jfdi._simulate.config: ``SimConfig``, ``Detector``) and what
``simulate`` records: unknown plants, dtypes, forms and quadratures, booleans as numbers,
bad counts and windows, unknown record names; each a one-line ``JfdiInputError`` naming the
field (and the allowed values).

Reference: the expected words per case; good settings accepted.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import jfdi


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(plant="rk5"), ["plant", "rk4, diffrax"]),
        (dict(dtype="float16"), ["dtype", "float32, float64"]),
        (dict(substeps=0), ["substeps"]),
        (dict(substeps=True), ["substeps"]),
        (dict(noise=1), ["noise"]),
        (dict(rtol=True), ["rtol"]),
    ],
)
def test_simconfig_rejects_bad_settings(kw, words):
    with pytest.raises(jfdi.JfdiInputError) as info:
        jfdi.SimConfig.make(1.0, 1e-2, **kw)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


@pytest.mark.parametrize("t_end, dt", [(True, 0.1), (1.0, True)])
def test_simconfig_rejects_boolean_times(t_end, dt):
    with pytest.raises(jfdi.JfdiInputError):
        jfdi.SimConfig.make(t_end, dt)
    with pytest.raises(jfdi.JfdiInputError):
        jfdi.SimConfig(t_end, dt)


def test_simulate_rejects_unknown_record_name():
    model = jfdi.load_model("dc_motor")
    config = jfdi.SimConfig.make(0.01, 1e-3, noise=False)
    detector = jfdi.Detector(jnp.asarray(np.inf), jnp.zeros(0))
    with pytest.raises(jfdi.JfdiInputError, match="R_d"):
        jfdi.simulate(model, jfdi.make_scenario(model), config, detector, record=("Rd",))


# -- the detector ------------------------------------------------------------------------------


def detector(**kw):
    return jfdi.Detector(jnp.asarray(1.0), jnp.zeros(0), **kw)


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(form="measurd"), ["form", "measurd", "measured, parallel"]),
        (dict(quadrature="simpson"), ["quadrature", "auto, corrected, trapezoid"]),
        (dict(window=-1), ["window", ">= 0"]),
        (dict(window=True), ["window"]),
        (dict(window=2.5), ["window"]),
        (dict(bias_correction=1), ["bias_correction"]),
    ],
)
def test_detector_rejects_bad_settings(kw, words):
    with pytest.raises(jfdi.JfdiInputError) as info:
        detector(**kw)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_detector_rejects_boolean_threshold():
    with pytest.raises(jfdi.JfdiInputError, match="threshold"):
        jfdi.Detector(True, jnp.zeros(0))


def test_detector_accepts_good_settings():
    for form in ("measured", "parallel"):
        for q in ("auto", "corrected", "trapezoid"):
            assert detector(form=form, quadrature=q, window=10).form == form


def test_run_single_refuses_a_window_shorter_than_a_sample():
    """A restart window under one sample would silently mean "never restart" (issue 12): the
    Python entry point refuses it like the study file and the CLI."""
    import pytest

    import jfdi

    model = jfdi.load_model("dc_motor")
    for window in (0.5e-3, 2.0):
        with pytest.raises(jfdi.JfdiInputError, match="window"):
            jfdi.run_single(model, (), t_end=1.0, dt=1e-3, window=window)
