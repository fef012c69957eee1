"""Per-scenario status (jfdi._simulate.status): a plant that blows up is status 1 ("non-finite
state") with NaN numbers for that lane only, in batches and in ``run_single``.

Reference: the same batch without the broken lanes (the healthy lanes must be unchanged) and
the unstable RK4 step (J → 1e-9 at 10 ms) as a known way to blow up.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np
from helpers import COARSE, DRIFT_LA, N_SCENARIOS, F, assert_summaries_close, lane, random_scenarios

import jfdi


def test_solver_failure_is_a_lane_status(model, short):
    """Lanes with absurd faults (J → 1e-9, RK4 unstable at dt = 10 ms; b → −1e4, negative
    damping) get status 1 and NaN numbers; the other lanes are what they are without them."""
    names = model.parameter_names
    scenarios = random_scenarios(model, 3)
    bad = {10: ("J", 1e-9), 11: ("b", -1e4)}
    faults = scenarios.faults
    for i, (p, v) in bad.items():
        faults = eqx.tree_at(
            lambda f: (f.param, f.kind, f.value, f.t0),
            faults,
            (
                faults.param.at[0, i].set(names.index(p)),
                faults.kind.at[0, i].set(0),
                faults.value.at[0, i].set(v),
                faults.t0.at[0, i].set(0.2),
            ),
        )
    broken = eqx.tree_at(lambda s: s.faults, scenarios, faults)

    for summary in (short.single(broken)[0], short.vmapped(broken)):
        status = np.asarray(summary.status).reshape(-1)
        assert status.shape == (N_SCENARIOS,)
        assert set(np.nonzero(status)[0]) == set(bad)
        assert np.all(status[list(bad)] == 1)
        score = np.asarray(summary.score)
        assert np.all(np.isnan(score[list(bad)]))
        assert np.isfinite(np.delete(score, list(bad))).all()
        for name in ("alarm", "energy_in", "rd_final"):
            assert np.all(np.isnan(np.asarray(getattr(summary, name))[list(bad)])), name
    assert jfdi._simulate.status.STATUS[1] == "non-finite state"

    # The healthy lanes are untouched by their neighbours blowing up.
    ref, _ = short.single(scenarios)
    got, traj = short.single(broken)
    keep = np.delete(np.arange(N_SCENARIOS), list(bad))
    assert_summaries_close(lane(got, keep), lane(ref, keep))
    assert not np.all(np.isfinite(np.asarray(traj["x"])[-1][:, list(bad)]))


def test_run_single_reports_non_finite_state(model):
    """J → 1e-9 with 10 ms RK4 steps: the plant blows up; run_single says so."""
    run = jfdi.run_single(model, [F("J", 1e-9, 0.5), DRIFT_LA], **COARSE)
    assert run.status == "non-finite state"
    assert np.isnan(run.trajectory["x"][-1]).any()
    assert np.all(np.isfinite(run.trajectory["x"][run.trajectory["t"] <= 0.5]))
