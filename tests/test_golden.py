"""Golden tests: small float64 runs of the paper study, the three-tank study and ``jfdi
simulate`` give exactly (bit for bit) the pinned outputs in ``tests/golden/``. A change that
alters them regenerates them (``python tests/golden/make_golden.py``) and says why."""

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from golden_cases import (
    REPLAY,
    SIMULATE,
    STUDIES,
    run_replay_case,
    run_simulate_case,
    run_study_case,
)

from jfdi._registry import FAMILIES

GOLDEN = Path(__file__).parent / "golden"


def assert_frames_identical(got: pd.DataFrame, want: pd.DataFrame):
    # Every pinned column, in its order; columns added since (target, mode; the residual
    # families' and process_noise) may sit between or after.
    assert [c for c in got.columns if c in set(want.columns)] == list(want.columns)
    families = {f"{c}_{f}" for c in ("score", "alarm", "detected", "delay") for f in FAMILIES}
    assert set(got.columns) - set(want.columns) <= {"target", "mode", "process_noise"} | families
    assert len(got) == len(want)
    for c in want.columns:
        a, b = got[c].to_numpy(), want[c].to_numpy()
        if a.dtype == object and len(a) and isinstance(b[0], np.ndarray):
            a, b = np.stack(a), np.stack(b)
        if a.dtype.kind == "f":
            # bit for bit, NaNs included
            assert a.dtype == b.dtype, c
            assert np.array_equal(a.view(np.uint8), b.view(np.uint8)), f"column {c} differs"
        else:
            assert np.array_equal(a, b), f"column {c} differs"


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_study_golden(name, tmp_path):
    out = run_study_case(name, tmp_path / name)
    got = pd.read_parquet(out / "scenarios.parquet")
    assert_frames_identical(got, pd.read_parquet(GOLDEN / f"{name}.parquet"))
    resolved = tomllib.loads((out / "study.toml").read_text())
    want = tomllib.loads((GOLDEN / f"{name}.study.toml").read_text())
    assert resolved["detector"]["threshold"] == want["detector"]["threshold"]
    iso = resolved["detector"]["isolation_thresholds"]
    assert iso == want["detector"]["isolation_thresholds"]


@pytest.mark.parametrize("name", sorted(SIMULATE))
def test_simulate_golden(name, tmp_path):
    path = run_simulate_case(name, tmp_path / f"{name}.csv")
    assert path.read_text() == (GOLDEN / f"{name}.csv").read_text()


@pytest.mark.parametrize("name", sorted(REPLAY))
def test_replay_golden(name):
    """The replay of recorded samples (``jfdi detect``'s residuals) bit for bit, on data
    stored beside the outputs (so only the replay is pinned)."""
    pinned = np.load(GOLDEN / f"{name}.npz")
    data = {k[3:]: pinned[k] for k in pinned.files if k.startswith("in_")}
    got = run_replay_case(name, data)
    assert sorted(got) == sorted(k for k in pinned.files if not k.startswith("in_"))
    for k, v in got.items():
        want = pinned[k]
        assert v.dtype == want.dtype and v.shape == want.shape, k
        assert np.array_equal(v.reshape(-1).view(np.uint8), want.reshape(-1).view(np.uint8)), k
