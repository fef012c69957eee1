"""The golden cases: small float64 runs of the paper study, the three-tank study and
``jfdi simulate`` on the DC motor, whose outputs are pinned in ``tests/golden/``."""

from __future__ import annotations

from pathlib import Path

from helpers import run_cli

import jfdi

# name -> (built-in study, overrides): small sizes, every code path of the study kernel.
STUDIES = {
    "paper_dc_motor": ("paper_dc_motor", dict(scenarios=48, calibration=32, examples=())),
    "three_tank": ("three_tank", dict(scenarios=40, calibration=24)),
    "paper_bias_parallel": (
        "paper_dc_motor",
        dict(
            scenarios=24,
            calibration=16,
            examples=(),
            t_end=4.0,
            onset=(1.0, 3.0),
            bias_correction=True,
            form="parallel",
        ),
    ),
}

# name -> jfdi simulate arguments
SIMULATE = {
    "simulate_dc_motor_noisy": "dc_motor --t-end 2 --dt 0.01 --fault b=1.0@1.0 --noise 0.001 "
    "--seed 7".split(),
    "simulate_dc_motor_drift_parallel": "dc_motor --t-end 2 --dt 0.005 --fault Ra=1.5@0.5:1.5 "
    "--parallel".split(),
}


def run_study_case(name: str, out: Path) -> Path:
    study, overrides = STUDIES[name]
    s = jfdi.load_study(study).replace(**overrides)
    jfdi.run_study(s, out, progress=False, log=lambda *a: None)
    return out


def run_simulate_case(name: str, out: Path) -> Path:
    p = run_cli("simulate", *SIMULATE[name], "--out", str(out))
    assert p.returncode == 0, p.stderr
    return out
