"""Regenerate the golden files (run from the project root: ``python tests/golden/make_golden.py``).

The golden files pin the engine's float64 results bit for bit: a change that alters them must
say why in its commit. They were first made with the pre-redesign engine (commit 86e5130).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import golden_cases  # noqa: E402


def main() -> None:
    tmp = Path(tempfile.mkdtemp())
    for name in golden_cases.STUDIES:
        out = golden_cases.run_study_case(name, tmp / name)
        shutil.copy(out / "scenarios.parquet", HERE / f"{name}.parquet")
        shutil.copy(out / "study.toml", HERE / f"{name}.study.toml")
    for name in golden_cases.SIMULATE:
        path = golden_cases.run_simulate_case(name, tmp / f"{name}.csv")
        shutil.copy(path, HERE / f"{name}.csv")
    shutil.rmtree(tmp)
    import numpy as np

    for name in golden_cases.REPLAY:
        data = golden_cases.replay_inputs(name)
        out = golden_cases.run_replay_case(name, data)
        np.savez(HERE / f"{name}.npz", **{f"in_{k}": v for k, v in data.items()}, **out)


if __name__ == "__main__":
    import os

    from jfdi import cpu_flags

    os.environ["XLA_FLAGS"] = cpu_flags(devices=1)
    main()
