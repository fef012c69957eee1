"""The ARR residual family in the time loop: the quadrature floor when healthy, a clear
departure after a fault in the ARR's set and none after a fault outside it, and the junction
ARRs equal to the state residuals where both exist."""

from pathlib import Path

import numpy as np
import pytest

import jfdi
from jfdi._bondgraph.arrs import derive_arrs

MODELS = Path(__file__).parent / "models"
FAULTS = {
    "dc_motor_sensed": ["b=1.0@2", "Ra=1.5@2", "Le=6.0@2", "k=0.15@2", "J=0.8@2"],
    "three_tank_sensed": ["C2=2.0@2", "R12=1.5@2", "Rout=3.0@2", "C1=3.0@2"],
    MODELS / "dc_motor_no_ie.toml": ["Re=12.0@2", "b=1.0@2", "k=0.15@2"],
}


def _run(model, fault):
    faults = [jfdi.FaultSpec.parse(fault)] if fault else []
    run = jfdi.run_single(
        model, faults, t_end=4.0, dt=2e-3, threshold=1.0, iso_thresholds=1.0, window=0
    )
    return run.trajectory["t"], run.trajectory["arr"]


@pytest.mark.parametrize("name", list(FAULTS), ids=lambda p: Path(str(p)).stem)
def test_arrs_sit_on_the_floor_and_respond_to_their_faults(name):
    model = jfdi.load_model(name)
    arrs = derive_arrs(model.graph).arrs
    t, healthy = _run(model, None)
    scale = 1 + np.abs(healthy).max()  # noise-free: the floor is far below any signal
    floor = np.abs(healthy).max(axis=0)
    assert np.all(floor < 1e-4 * scale), dict(zip([a.name for a in arrs], floor, strict=True))
    for fault in FAULTS[name]:
        param = fault.split("=")[0]
        _, r = _run(model, fault)
        after = np.abs(r[t > 2.5]).max(axis=0)
        hit = [param in a.parameters for a in arrs]
        assert any(hit)
        weakest = min(p for p, h in zip(after, hit, strict=True) if h)
        for a, peak, fl, h in zip(arrs, after, floor, hit, strict=True):
            if h:
                assert peak > 100 * max(fl, 1e-9), (fault, a.name, peak, fl)
            else:
                # A reading that jumps at the fault instant (i = φ/L after an L fault) leaves
                # an O(dt) trace in an integrated variable, far below the ARRs that respond.
                assert peak < 1e-2 * weakest, (fault, a.name, peak, weakest)


def test_junction_arr_is_the_state_residual_where_both_exist():
    # 1a: ∫(Va − Ra·ia − k·φ_e·ω) − La·Δia = −(Δφ_a − ∫f_a): the same relation.
    model = jfdi.load_model("dc_motor_sensed")
    run = jfdi.run_single(
        model,
        [jfdi.FaultSpec.parse("Ra=1.5@1")],
        t_end=2.0,
        dt=1e-3,
        threshold=1.0,
        iso_thresholds=1.0,
        window=0.5,
    )
    names = derive_arrs(model.graph).names
    tr = run.trajectory
    ia = tr["arr"][:, names.index("ia")]
    r = tr["r"][:, model.state_names.index("phi_a")]
    # The state residual reads 0 at a restart sample, the ARR its window's last value.
    inner = np.arange(len(r)) % 500 != 0
    np.testing.assert_allclose(ia[inner], -r[inner], atol=1e-9 * (1 + np.abs(r).max()))
    assert abs(ia[500]) > 0 and r[500] == 0


def test_simulate_writes_arr_columns(tmp_path):
    out = tmp_path / "s.csv"
    from jfdi._cli import main

    code = main(
        ["simulate", "three_tank_sensed", "--t-end", "1", "--dt", "0.01", "--out", str(out)]
    )
    assert code == 0
    head = out.read_text().splitlines()[0].split(",")
    names = derive_arrs(jfdi.load_model("three_tank_sensed").graph).names
    assert head[:3] == ["t", "h1", "h3"]
    assert [c for c in head if c.startswith("arr_")] == [f"arr_{a}" for a in names]


def test_smoothed_derivative_is_the_first_order_filtered_one():
    # An ARR whose integrand is a smoothed derivative S_y: ∫ S_y dt is the filter's output
    # y_f(t) − y(0), i.e. y delayed by τ for a slowly varying y.
    import equinox as eqx
    import jax.numpy as jnp

    from jfdi._bondgraph.arrs import CompiledARR
    from jfdi._residuals.arr import ArrResidual

    class S(eqx.Module):
        t: object
        readings: list
        u: list
        u_dot: list

    arr = CompiledARR("s", lambda env: env["S:y:y"], lambda env: 0.0, (), (), (), (), ("y",))
    dt, tau = 1e-3, 1e-2
    fam = ArrResidual((arr,), ("y",), (), {}, [[]], jnp.asarray(dt), jnp.asarray(tau), (), 0, False)
    t = np.arange(0, 2, dt)
    y = np.sin(t)
    state = fam.init(S(jnp.asarray(0.0), [jnp.asarray(y[0])], [], []))
    r = [0.0]
    for k in range(1, len(t)):
        state = fam.step(state, S(jnp.asarray(t[k]), [jnp.asarray(y[k])], [], []), jnp.asarray(k))
        r.append(float(fam.value(state)[0]))
    late = t > 0.2
    np.testing.assert_allclose(np.array(r)[late], np.sin(t[late] - tau), atol=1e-4)
