"""``jfdi simulate`` (jfdi._cli.simulate): bad flags refused with exit 2, one stderr line and no
file (every case in process, a few as real processes), and a valid run's report and CSV.

References: the expected error shape, and the CSV against the run's known sample grid and the
onset of its fault (R_d at its floor before, clearly above after).
"""

from __future__ import annotations

import concurrent.futures
import csv

import numpy as np
import pytest
from helpers import run_cli

CLI_BASE = ["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01"]


BAD_CLI = {
    "unknown_parameter": ["--fault", "x=1@0.5"],
    "onset_after_horizon": ["--fault", "b=1@1.5"],
    "onset_negative": ["--fault", "b=1@-0.1"],
    "drift_t1_equals_t0": ["--fault", "b=1@0.5:0.5"],
    "drift_t1_before_t0": ["--fault", "b=1@0.5:0.3"],
    "dt_zero": ["--dt", "0"],
    "dt_negative": ["--dt=-0.01"],
    "dt_above_horizon": ["--dt", "2"],
    "negative_noise": ["--noise=-0.1"],
    "nan_fault_value": ["--fault", "b=nan@0.5"],
    "inf_horizon": ["--t-end", "inf"],
    "nan_onset": ["--fault", "b=1@nan"],
}


# Each subprocess pays for importing JAX: every case in-process through ``main`` (which is all
# the process runs), and a representative few as real processes, in parallel with a valid run.
SUBPROCESS_CASES = ["unknown_parameter", "nan_fault_value"]


def bad_args(case, tmp_path):
    # A later --dt/--t-end overrides the base one (argparse keeps the last).
    return [*CLI_BASE, *BAD_CLI[case], "--out", str(tmp_path / f"{case}.csv")]


@pytest.mark.parametrize("case", list(BAD_CLI))
def test_cli_bad_input_in_process(case, tmp_path, capsys):
    from jfdi._cli import main

    assert main(bad_args(case, tmp_path)) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jfdi: error:"), err
    assert out == ""
    assert list(tmp_path.iterdir()) == []


def test_cli_subprocess(tmp_path):
    """The real ``jfdi simulate`` process: bad input → exit 2, one stderr line, no traceback,
    no file; a valid run's CSV and report."""
    good = tmp_path / "good.csv"
    # 101 samples at dt = 1 ms (not 1 s at 10 ms: with the default max_step of 1 ms that is
    # 10 RK4 substeps per sample, whose compile currently takes minutes).
    valid = ["simulate", "dc_motor", "--t-end", "0.1", "--dt", "0.001", "--fault", "Ra=1.3@0.05"]
    jobs = {"good": [*valid, "--out", str(good)]}
    jobs.update({case: bad_args(case, tmp_path) for case in SUBPROCESS_CASES})
    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        futures = {c: pool.submit(run_cli, *a) for c, a in jobs.items()}
        results = {c: f.result() for c, f in futures.items()}

    for case in SUBPROCESS_CASES:
        r = results[case]
        assert r.returncode == 2, (case, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("jfdi: error:"), (case, r.stderr)
        assert "Traceback" not in r.stderr + r.stdout, case
        assert list(tmp_path.glob(f"{case}*")) == [], case

    r = results["good"]
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert "alarm at t =" in r.stdout
    assert "isolated class: {Ra}" in r.stdout
    with good.open() as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], np.array(rows[1:], float)
    assert header[:8] == ["t", "phi_a", "p", "phi_e", "R_d", "r_phi_a", "r_p", "r_phi_e"]
    assert len(set(header)) == len(header)
    assert data.shape == (101, len(header))
    np.testing.assert_allclose(data[:, 0], np.arange(101) * 0.001, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(data))
    rd = data[:, header.index("R_d")]
    before = data[:, 0] < 0.05
    assert np.max(np.abs(rd[before])) < 1e-5 < 1e-2 < rd[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.csv"]  # no temporary left
