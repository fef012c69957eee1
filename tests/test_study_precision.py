"""The float32 fast path: on the benchmark workload its ROC AUC stays within 0.005 of
float64 on the same scenarios, and its fault-free R_d floor is small against the supplied
energy."""

import jax.numpy as jnp
import pytest

import jfdi


@pytest.fixture(scope="module")
def summaries(tmp_path_factory):
    study = jfdi.load_study("bench_dc_motor").replace(calibration=64, chunk=128)
    out = {}
    for dtype in ("float64", "float32"):
        d = tmp_path_factory.mktemp(dtype) / "out"
        out[dtype] = jfdi.run_study(
            study.replace(dtype=dtype), d, scenarios=256, progress=False, log=lambda *a: None
        )
        out[dtype + "_df"] = jfdi.load_results(d)
    return out


def test_float32_auc_matches_float64(summaries):
    a64, a32 = summaries["float64"]["roc_auc"], summaries["float32"]["roc_auc"]
    assert abs(a32 - a64) <= 0.005, (a32, a64)


def test_float32_scores_track_float64(summaries):
    s64 = summaries["float64_df"]["score"].to_numpy()
    s32 = summaries["float32_df"]["score"].to_numpy()
    # Under σ = 1e-3 noise the scores are dominated by the noise, identical in both.
    assert abs(s32 - s64).max() <= 1e-3 * abs(s64).max() + 1e-3


def test_float32_fault_free_floor():
    model = jfdi.load_model("dc_motor")
    det = jfdi.Detector(jnp.asarray(1.0), jnp.zeros(0), window=1000)
    floors = {}
    for dtype in ("float64", "float32"):
        cfg = jfdi.SimConfig.make(10.0, 1e-3, noise=False, dtype=dtype)
        s, _ = jfdi.simulate(model, jfdi.make_scenario(model), cfg, det)
        floors[dtype] = float(s.score) / float(s.energy_in)
    assert floors["float64"] < 1e-6
    assert floors["float32"] < 1e-4  # documented in the README
