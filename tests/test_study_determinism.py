"""Determinism of a study (jfdi._study.generate, jfdi._study.kernel): scenario generation depends
on the seed only, and results depend neither on the chunk size, nor on the passes a device
runs, nor on a scenario's chunk-mates.

Reference: the session's ``base_run`` (chunks of 16, one pass each), compared exactly.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from helpers import BASE_STUDY, N_BASE, quiet

import jfdi
from jfdi._study import kernel


def test_scenario_generation_is_deterministic(studies):
    study = jfdi.load_study(studies / "base.toml")
    model = jfdi.load_model("dc_motor")
    a = jfdi.generate_scenarios(study, model)
    for other in (study, study.replace(chunk=32), study.replace(chunk=0)):
        b = jfdi.generate_scenarios(other, model)
        for field in ("param", "kind", "magnitude", "onset", "t1", "noise", "plant_scale"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert len(a) == N_BASE
    c = jfdi.generate_scenarios(study.replace(seed=12), model)
    assert not np.array_equal(a.onset, c.onset, equal_nan=True)


def test_results_do_not_depend_on_chunk_size(studies, base_run, tmp_path):
    (studies / "chunk32.toml").write_text(BASE_STUDY.replace("chunk = 16", "chunk = 32"))
    out = tmp_path / "c32"
    summary = jfdi.run_study(studies / "chunk32.toml", out, log=quiet)
    ref_dir, ref = base_run
    assert json.loads((out / "resolved.json").read_text())["threshold"] == ref["threshold"]
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"),
        pd.read_parquet(ref_dir / "scenarios.parquet"),
        check_exact=True,
    )
    assert summary == ref


def test_results_do_not_depend_on_passes(studies, base_run, tmp_path, monkeypatch):
    # On CPU a device runs its lanes in passes of CPU_LANES (256); shrunk here so that a
    # chunk of 24 runs as two passes of 12 (the reference runs each chunk in one pass).
    monkeypatch.setattr(kernel, "CPU_LANES", 12)
    (studies / "chunk24.toml").write_text(BASE_STUDY.replace("chunk = 16", "chunk = 24"))
    out = tmp_path / "c24"
    summary = jfdi.run_study(studies / "chunk24.toml", out, log=quiet)
    ref_dir, ref = base_run
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"),
        pd.read_parquet(ref_dir / "scenarios.parquet"),
        check_exact=True,
    )
    assert summary == ref


def test_scenario_does_not_depend_on_its_chunk_mates():
    """Lane 0 is the same healthy scenario in both chunks; only its chunk-mates differ
    (healthy, or abrupt faults on b at onsets spread over the horizon)."""
    from jfdi import ScenarioTable

    model = jfdi.load_model("dc_motor")
    study = jfdi.Study(
        name="mates",
        model="dc_motor",
        t_end=1.0,
        dt=0.002,
        max_step=0.001,  # two RK4 substeps per sample
        scenarios=8,
        noise=(0.0,),
        threshold=1.0,
        isolation_thresholds=(1.0, 1.0, 1.0),
    )
    n, b = 8, model.parameter_names.index("b")

    def table(mates_faulty: bool) -> ScenarioTable:
        p = np.where((np.arange(n) > 0) & mates_faulty, b, -1)
        onset = np.where(p >= 0, np.linspace(0.2, 0.8, n), np.nan)
        kind, mag = np.where(p >= 0, 0, -1), np.where(p >= 0, 0.5, 0.0)
        return ScenarioTable(p, kind, mag, onset, onset.copy(), np.zeros(n), np.ones((7, n)))

    runner = kernel.make_runner(study, model, 1.0, n)
    quiet_mates, faulty_mates = runner.run(table(False), 0, n), runner.run(table(True), 0, n)
    for field in ("score", "rd_final", "energy_in", "x_max", "r_max"):
        a, c = getattr(quiet_mates, field), getattr(faulty_mates, field)
        np.testing.assert_array_equal(a[..., 0], c[..., 0], err_msg=field)
