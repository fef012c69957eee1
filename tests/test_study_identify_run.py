"""``[identify] enabled = true`` in a study run end to end (jfdi.run_study): every detected
abrupt parametric fault identified in the batch, the estimate columns in scenarios.parquet,
summary.json's ``identification`` and figures/identification.png.

Reference: the true faulty value of each scenario (its plant value times 1 + magnitude), from
the scenario columns alone; the 95 % intervals' coverage over ≥ 500 noisy scenarios must lie
in 0.90–0.98 (the issue's band; binomial sd ≈ 0.01 at 0.95), recomputed here from the columns
and compared with the summary's.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import jfdi

STUDY = """\
name = "identify_run"
model = "dc_motor"
t_end = 1.0
dt = 0.001
scenarios = {n}
seed = 11
healthy_fraction = {healthy}
chunk = 512

[faults]
parameters = ["b", "Re", "Ra"]
kinds = ["abrupt"]
magnitude = {{ low = 0.1, high = 0.5, symmetric = true }}
onset = [0.3, 0.6]

[noise]
sigma = [0.001]

[detector]
calibration = 128
target_false_alarm = 0.01

[identify]
enabled = {enabled}
"""


def quiet(*args, **kw):
    pass


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("identify_run")
    path = tmp / "study.toml"
    path.write_text(STUDY.format(n=640, healthy=0.0, enabled="true"))
    out = tmp / "out"
    jfdi.run_study(path, out, progress=False, log=quiet)
    frame = pd.read_parquet(out / "scenarios.parquet")
    summary = json.loads((out / "summary.json").read_text())
    return out, frame, summary


def test_columns_and_truth(results):
    out, df, _ = results
    for c in ("estimate_value", "estimate_sd", "estimate_rel_error", "estimate_onset"):
        assert df[c].dtype == float
    assert df["estimate_ok"].dtype == bool
    found = np.isfinite(df["estimate_value"].to_numpy())
    # Exactly the detected rows whose alarm is not before the onset are identified.
    want = df["detected"].to_numpy() & (df["alarm"].to_numpy() >= df["onset"].to_numpy())
    np.testing.assert_array_equal(found, want)
    assert found.sum() >= 500
    model = jfdi.load_model("dc_motor")
    nominal = df["fault"].map({k: float(v) for k, v in model.params.items()}).to_numpy(float)
    true = nominal * (1 + df["magnitude"].to_numpy(float))
    rel = (df["estimate_value"] - true) / (true - nominal)
    np.testing.assert_allclose(df["estimate_rel_error"][found], rel[found], rtol=1e-9)
    ok = np.abs(df["estimate_value"] - true) <= 1.959963984540054 * df["estimate_sd"]
    np.testing.assert_array_equal(df["estimate_ok"][found], ok[found])
    # Onsets to a fraction of a sample (σ = 10⁻³; the alarm within the search window).
    err = np.abs(df["estimate_onset"] - df["onset"])[found]
    assert np.median(err) < 0.5e-3
    assert (out / "figures" / "identification.png").stat().st_size > 10_000


def test_coverage_in_band(results):
    _, df, s = results
    ident = s["identification"]
    found = np.isfinite(df["estimate_value"].to_numpy())
    cover = float(df["estimate_ok"][found].mean())
    assert ident["identified"] == found.sum() >= 500
    assert ident["coverage"] == pytest.approx(cover)
    assert 0.90 <= cover <= 0.98
    assert set(ident["by_fault"]) == {"b", "Re", "Ra"}
    e = np.abs(df["estimate_rel_error"][found])
    assert ident["median_abs_rel_error"] == pytest.approx(float(np.median(e)))
    assert ident["median_abs_rel_error"] < 0.05 and ident["failed"] == 0


def test_disabled_writes_no_estimates(tmp_path):
    """The default (``enabled = false``) adds no columns and no summary key (earlier
    consumers of scenarios.parquet and summary.json see what they saw)."""
    path = tmp_path / "study.toml"
    path.write_text(STUDY.format(n=16, healthy=0.5, enabled="false"))
    out = tmp_path / "out"
    jfdi.run_study(path, out, progress=False, log=quiet)
    df = pd.read_parquet(out / "scenarios.parquet")
    assert not any(c.startswith("estimate_") for c in df.columns)
    assert "identification" not in json.loads((out / "summary.json").read_text())
    assert not (out / "figures" / "identification.png").exists()
