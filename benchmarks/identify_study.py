"""Identification in a study's batch (jfdi._study.identify): the ci95 coverage and the
accuracy over many noisy scenarios, and the cost against simulating the same batch.

dc_motor, 6 s at 1 ms, σ = 10⁻³ on every channel; abrupt faults of b (0.5 → U(0.6, 1.5)),
Re (10 → U(11, 15)) and Ra (1 → U(1.2, 2)), onsets U(1.5, 4.5) s; the detector calibrated
on 64 healthy runs (jfdi's rule). Times: the batch simulated without trajectories (what a study
chunk costs), then re-simulated with its measurements and fitted.

    python benchmarks/identify_study.py [N]      # default 512 scenarios
"""

from __future__ import annotations

import sys
import time

import jax.numpy as jnp
import numpy as np
import pandas as pd

import jfdi
from jfdi._detect.calibration import calibrate_thresholds
from jfdi._scenario.scenario import make_scenario, stack_scenarios
from jfdi._simulate.config import Detector, SimConfig
from jfdi._simulate.single import _healthy_replicates, _simulate_jit
from jfdi._study.identify import (
    IdentifySettings,
    estimate_columns,
    identification_summary,
    identify_scenarios,
    measure_scenarios,
)

SIGMA, T_END, DT = 1e-3, 6.0, 1e-3
ON_GRID = "--grid" in sys.argv
FAULTS = {"b": (0.6, 1.5), "Re": (11.0, 15.0), "Ra": (1.2, 2.0)}


def main(n: int) -> None:
    jfdi.use_cpu_flags()
    model = jfdi.load_model("dc_motor")
    config = SimConfig.make(T_END, DT, noise=True)
    free = Detector(jnp.asarray(np.inf), jnp.zeros((0,)), window=600)
    healthy, _ = _simulate_jit(
        model, stack_scenarios(_healthy_replicates(model, SIGMA, 100, 64, 1)), config, free
    )
    cal = calibrate_thresholds(
        np.asarray(healthy.score),
        np.asarray(healthy.r_max),
        np.asarray(healthy.x_max),
        np.asarray(healthy.energy_in),
    )
    det = Detector(jnp.asarray(cal.detection), jnp.zeros((0,)), window=600)
    rng = np.random.default_rng(0)
    names = list(FAULTS)
    fault = rng.choice(names, n)
    value = np.array([rng.uniform(*FAULTS[f]) for f in fault])
    t0 = rng.uniform(1.5, 4.5, n)
    if ON_GRID:
        t0 = np.round(t0 / DT) * DT
    scen = [
        make_scenario(model, [jfdi.FaultSpec(f, v, t)], noise=SIGMA, seed=7, index=i)
        for i, (f, v, t) in enumerate(zip(fault, value, t0, strict=True))
    ]
    batch = stack_scenarios(scen)
    for _rep in range(2):  # compile, then time
        t = time.perf_counter()
        summary, _ = _simulate_jit(model, batch, config, det)
        np.asarray(summary.alarm)
        t_sim = time.perf_counter() - t
    alarm = np.asarray(summary.alarm)
    hit = np.isfinite(alarm)
    settings = IdentifySettings(True)
    pidx = np.array([model.parameter_names.index(f) for f in fault])
    sig = np.full((n, model.n_states + model.n_inputs), SIGMA)
    for _rep in range(2):
        t = time.perf_counter()
        _, meas = measure_scenarios(model, batch, config, det)
        t_meas = time.perf_counter() - t
        est = identify_scenarios(model, meas[hit], alarm[hit], pidx[hit], sig[hit], DT, settings)
        t_fit = time.perf_counter() - t - t_meas
    nominal = np.array([float(model.params[f]) for f in fault])
    cols = estimate_columns(est, value[hit], nominal[hit])
    frame = pd.DataFrame({"fault": fault[hit], **cols})
    s = identification_summary(frame)
    print(
        f"{n} scenarios, {hit.sum()} detected; simulate {t_sim:.2f} s, "
        f"re-simulate {t_meas:.2f} s, fit {t_fit:.2f} s; ratio "
        f"{(t_sim + t_meas + t_fit) / t_sim:.2f}"
    )
    print(s)


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--grid"]
    main(int(args[0]) if args else 512)
