"""Identification in a study's batch (``jfdi._study.identify.identify_chunk``): the 95 %
interval's coverage and the estimates' accuracy over many noisy scenarios, and the study's
cost with identification against the same study without it; and the cost of identifying one
recorded file (``jfdi.identify``) beside it.

Workload: a study of the DC motor, 6 s at 1 ms, σ = 10⁻³ on every channel, half the
scenarios healthy (``--healthy``), abrupt faults of b, Re and Ra (``--parameters``, or
``all``) of relative size ±U(0.1, 0.5), onsets U(1.5, 4.5) s (anywhere: not on the sample
grid), the detector calibrated as ``jfdi run`` calibrates it. The chunks run as the local
executor runs them (the kernel, then the chunk's rows); with identification, then
``identify_chunk`` on the chunk. The two alternate in one process, ``--repeat`` times each,
the fastest kept (wall and CPU time); compile is timed apart (the first chunk of each).

    python benchmarks/identify_study.py [--n 10000] [--parameters b,Re,Ra] [--healthy 0.5]
        [--iterations 4] [--window S] [--repeat 2] [--no-recorded] [--figure PNG]
        [--out benchmarks/identify_study.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

import jfdi


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def study_of(args):
    from jfdi._study.spec import Study

    params = None if args.parameters == "all" else tuple(args.parameters.split(","))
    return Study(
        name="identify_bench",
        model="dc_motor",
        t_end=6.0,
        dt=1e-3,
        scenarios=args.n,
        seed=11,
        healthy_fraction=args.healthy,
        parameters=params,
        kinds=("abrupt",),
        magnitude={"low": 0.1, "high": 0.5, "symmetric": True},
        onset=(1.5, 4.5),
        noise=(args.sigma,),
    )


def run_study(runner, isolator, model, table, size, iso, settings=None):
    """Every chunk as the local executor runs it; with ``settings``, identified too."""
    from jfdi._study.identify import identify_chunk
    from jfdi._study.store import chunk_frame

    frames = []
    for lo in range(0, len(table), size):
        hi = min(lo + size, len(table))
        summary = runner.run(table, lo, hi)
        df = chunk_frame(model, isolator, table, lo, hi, summary, iso)
        if settings is not None:
            for k, v in identify_chunk(runner, table, lo, hi, summary, settings).items():
                df[k] = v
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


def study_bench(args) -> tuple[dict, object]:
    from jfdi._study.executors import _isolator
    from jfdi._study.generate import generate_scenarios
    from jfdi._study.identify import IdentifySettings, identification_summary
    from jfdi._study.kernel import chunk_size, make_runner
    from jfdi._study.run import calibrate

    study = study_of(args)
    model = jfdi.load_model(study.model)
    size = chunk_size(study, model)
    (thr, iso), t_cal, _ = _timed(lambda: calibrate(study, model, size))
    runner = make_runner(study, model, thr, size)
    isolator = _isolator(model, study)
    table = generate_scenarios(study, model)
    settings = IdentifySettings(True, args.window, args.iterations)
    iso = np.asarray(iso)
    # Compile: the kernel on the first chunk, then identification on it.
    from jfdi._study.identify import identify_chunk

    first, t_kernel, _ = _timed(lambda: runner.run(table, 0, min(size, len(table))))
    _, t_ident_compile, _ = _timed(
        lambda: identify_chunk(runner, table, 0, min(size, len(table)), first, settings)
    )
    without, with_ = [], []
    frame = None
    for _ in range(args.repeat):  # alternately: both see the same machine load
        _, wall, cpu = _timed(lambda: run_study(runner, isolator, model, table, size, iso))
        without.append((wall, cpu))
        frame, wall, cpu = _timed(
            lambda: run_study(runner, isolator, model, table, size, iso, settings)
        )
        with_.append((wall, cpu))
    wall0, cpu0 = (min(v) for v in zip(*without, strict=True))
    wall1, cpu1 = (min(v) for v in zip(*with_, strict=True))
    ident = frame[np.isfinite(frame["estimate_value"])]
    summary = identification_summary(frame)
    nominal = np.asarray([float(model.params[k]) for k in model.parameter_names])
    true = nominal[table.param[ident.index]] * (1 + table.magnitude[ident.index])
    z = (ident["estimate_value"].to_numpy() - true) / ident["estimate_sd"].to_numpy()
    onset_err = (ident["estimate_onset"] - ident["onset"]).to_numpy() / study.dt
    faulty = int((table.param >= 0).sum())
    result = {
        "scenarios": len(table),
        "faulty": faulty,
        "detected_faulty": int((frame["detected"] & (frame["fault"] != "none")).sum()),
        "identified": int(len(ident)),
        "chunk": size,
        "settings": settings.to_dict(),
        "threshold": thr,
        "calibration_s": t_cal,
        "kernel_compile_s": t_kernel,
        "identify_compile_s": t_ident_compile,
        "without": {"wall_s": wall0, "cpu_s": cpu0},
        "with": {"wall_s": wall1, "cpu_s": cpu1},
        "ratio_wall": wall1 / wall0,
        "ratio_cpu": cpu1 / cpu0,
        "ms_per_identified_wall": 1e3 * (wall1 - wall0) / max(len(ident), 1),
        "ms_per_identified_cpu": 1e3 * (cpu1 - cpu0) / max(len(ident), 1),
        "ms_per_scenario_without_wall": 1e3 * wall0 / len(table),
        "ms_per_scenario_without_cpu": 1e3 * cpu0 / len(table),
        "identification": summary,
        "z_abs_quantiles": _quantiles(z, (50, 90, 95, 99)),
        "onset_abs_error_samples": _quantiles(onset_err, (50, 90, 99)),
    }
    return result, frame


def _quantiles(v, qs) -> dict:
    """Quantiles (in %) of |v|."""
    return {str(q): float(np.quantile(np.abs(v), q / 100)) for q in qs}


def recorded_bench(sigma: float) -> dict:
    """One recorded file (the damper fault, as benchmarks/identify.py): ``jfdi.identify``
    cold and warm."""
    model = jfdi.load_model("dc_motor")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "damper.csv"
        run = jfdi.run_single(
            model,
            [jfdi.FaultSpec.parse("b=1.0@3.5")],
            t_end=6.0,
            dt=1e-3,
            noise=sigma,
            seed=3,
            threshold=0.1,
            iso_thresholds=0.02,
        )
        run.to_csv(path)

        def go():
            return jfdi.identify(model, path, ["b"], alarm=run.alarm)

        _, cold, cold_cpu = _timed(go)
        (est,), warm, warm_cpu = _timed(go)
    return {
        "fault": "b=1.0@3.5",
        "sigma": sigma,
        "value": est.value,
        "sd": est.sd,
        "fit_samples": est.samples,
        "cold_s": cold,
        "cold_cpu_s": cold_cpu,
        "warm_s": warm,
        "warm_cpu_s": warm_cpu,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--parameters", default="b,Re,Ra")
    ap.add_argument("--healthy", type=float, default=0.5)
    ap.add_argument("--sigma", type=float, default=1e-3)
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--window", type=float, default=None)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-recorded", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--figure", default=None, help="write the identification figure here")
    args = ap.parse_args()
    jfdi.use_cpu_flags()
    result, frame = study_bench(args)
    out = {"study": result}
    if args.figure:
        from jfdi._report.identification import identification_figure

        identification_figure(frame, args.figure)
    if not args.no_recorded:
        out["recorded"] = recorded_bench(args.sigma)
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
