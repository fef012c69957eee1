"""`jfdi table` (jfdi.isolation_table) on random sensed bond graphs: how often it answers,
refuses with one line or fails, and how long it takes, by size (storages, detectors).

    python benchmarks/table_random.py [N] [MAX_JUNCTIONS] [MAX_DETECTORS]

Models from tests/strategies.py (random junction structures with TF/GY, modulation, default
and explicit state names, nonzero initial states, detectors on random junctions), at most 12
storages. Each table runs under a 60 s alarm; one over it counts as "no answer". Numbers go
in benchmarks/README.md.
"""

from __future__ import annotations

import collections
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from strategies import sensed_models  # noqa: E402

import jfdi  # noqa: E402


class _NoAnswer(Exception):
    pass


def _alarm(*_):
    raise _NoAnswer


def main(n: int, max_junctions: int, max_detectors: int) -> None:
    models = []

    @settings(
        max_examples=n,
        database=None,
        phases=[Phase.generate],
        derandomize=True,
        deadline=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(d=sensed_models(max_junctions=max_junctions, max_detectors=max_detectors))
    def draw(d):
        storages = sum(e["type"] in ("I", "C") for e in d["elements"].values())
        if storages <= 12:
            models.append(d)

    draw()
    signal.signal(signal.SIGALRM, _alarm)
    outcome = collections.Counter()
    times = []
    for d in models:
        try:
            model = jfdi.BondGraph.from_dict(d).to_model()
        except jfdi.JfdiInputError:
            outcome["not compiled (causality)"] += 1
            continue
        size = (model.n_states, len(model.detector_names))
        t0 = time.perf_counter()
        signal.alarm(60)
        try:
            jfdi.isolation_table(model)
            outcome["table"] += 1
        except jfdi.JfdiInputError:
            outcome["refused, one line"] += 1
        except _NoAnswer:
            outcome["no answer in 60 s"] += 1
        except Exception as e:  # noqa: BLE001
            outcome[f"failed: {type(e).__name__}"] += 1
        finally:
            signal.alarm(0)
        times.append((time.perf_counter() - t0, *size))
    print(dict(outcome))
    if times:
        ts = sorted(t for t, *_ in times)
        print(
            f"{len(ts)} tables: median {ts[len(ts) // 2]:.2f} s, "
            f"p90 {ts[int(0.9 * len(ts))]:.2f} s, max {ts[-1]:.2f} s"
        )
        big = [t for t, ns, nd in times if ns >= 8]
        if big:
            print(f"8-12 storages: {len(big)} tables, max {max(big):.2f} s")


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    main(*(args + [200, 8, 6][len(args) :]))
