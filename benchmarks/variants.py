"""Side-by-side variants of one benchmark script, each in a subprocess of its own with the
compilation cache off (so each pays its own trace and compile): the script's ``--variant V
--frame F`` mode prints its timings as the last line of stdout (JSON) and writes its
per-fit results to the Parquet file F."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path


def run_variants(script: str, variants, extra: list[str]) -> tuple[dict, dict]:
    """(timings, frames) by variant; a variant that fails has ``{"error": line}`` as its
    timings (e.g. optimistix inside the lanes' shard_map) and no frame."""
    import pandas as pd

    env = dict(os.environ, JFDI_CACHE_DIR="off")
    timings, frames = {}, {}
    with tempfile.TemporaryDirectory() as d:
        for v in variants:
            frame = Path(d) / f"{v}.parquet"
            cmd = [sys.executable, script, "--variant", v, "--frame", str(frame), *extra]
            done = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if done.returncode:
                errors = [ln for ln in done.stderr.splitlines() if "Error" in ln]
                timings[v] = {"error": errors[-1] if errors else done.stderr[-300:]}
                continue
            timings[v] = json.loads(done.stdout.strip().splitlines()[-1])
            frames[v] = pd.read_parquet(frame)
    return timings, frames


def report(result: dict, out: str | None) -> None:
    """Print ``result`` as JSON, and write it to ``out`` where given."""
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        Path(out).write_text(text + "\n")
