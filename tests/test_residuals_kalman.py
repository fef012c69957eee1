"""The Kalman family (jfdi._residuals.kalman): its innovations against an independent numpy
Kalman filter on a linear model, their whiteness on healthy data, and the family in a study,
in jfdi simulate and in jfdi detect."""

import json

import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi._registry import REGISTRY
from jfdi._residuals.kalman import VARIANCE_FLOOR

SIGMA = 1e-3


def _rlc_matrices(model):
    """ẋ = A x + B u of the built-in series RLC, by hand: H = p²/2L + q²/2C, one
    1-junction: dp/dt = V − R·p/L − q/C, dq/dt = p/L."""
    R, L, C = (float(model.params[k]) for k in ("R1", "L1", "C1"))
    index = {s: i for i, s in enumerate(model.state_names)}
    p, q = index["p_L"], index["q_C"]
    A = np.zeros((2, 2))
    A[p, p], A[p, q], A[q, p] = -R / L, -1 / C, 1 / L
    B = np.zeros((2, 1))
    B[p, 0] = 1.0
    return A, B


def _numpy_kalman(A, B, u, xs, dt, r, q):
    """A plain linear Kalman filter with the RK4 transition of ẋ = A x + B u(t) over each
    sample period, on the measured states ``xs`` (sample, state): ν_i/√S_ii per sample."""
    n = A.shape[0]
    hA = dt * A
    F = np.eye(n) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    R, Q = np.diag(r), np.diag(q)
    x, P = xs[0].copy(), R.copy()
    out = [np.zeros(n)]

    def f(x, t):
        return A @ x + B @ u(t)

    for k in range(1, len(xs)):
        a = (k - 1) * dt
        k1 = f(x, a)
        k2 = f(x + dt / 2 * k1, a + dt / 2)
        k3 = f(x + dt / 2 * k2, a + dt / 2)
        k4 = f(x + dt * k3, a + dt)
        xp = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Pp = F @ P @ F.T + Q
        S = Pp + R
        K = Pp @ np.linalg.inv(S)
        nu = xs[k] - xp
        x = xp + K @ nu
        I_K = np.eye(n) - K
        P = I_K @ Pp @ I_K.T + K @ R @ K.T
        out.append(nu / np.sqrt(np.diag(S)))
    return np.asarray(out)


def _run(model, faults=(), t_end=2.0, dt=1e-3, seed=3):
    return jfdi.run_single(
        model,
        faults,
        t_end=t_end,
        dt=dt,
        noise=SIGMA,
        seed=seed,
        threshold=1.0,
        iso_thresholds=[1.0] * model.n_states,
    )


def _trajectory(model, faults=(), t_end=2.0, dt=1e-3, seed=3, process=0.0) -> dict:
    """One run's trajectories with the Kalman family asked for (it is not always on)."""
    import jax.numpy as jnp

    cfg = jfdi.SimConfig.make(t_end, dt, noise=True, process=process > 0)
    det = jfdi.Detector(jnp.asarray(1.0), jnp.zeros((0,)), residuals=("kalman",))
    scenario = jfdi.make_scenario(model, faults, noise=SIGMA, seed=seed, process=process)
    _, tr = jfdi.simulate(model, scenario, cfg, det, True)
    return {k: np.asarray(v) for k, v in tr.items()}


def test_innovations_match_a_numpy_kalman_filter():
    model = jfdi.load_model("rlc")
    tr = _trajectory(model)
    A, B = _rlc_matrices(model)
    import jax.numpy as jnp

    def u(t):
        return np.asarray(model.inputs(jnp.asarray(t)), float).reshape(-1)

    n = model.n_states
    ref = _numpy_kalman(
        A, B, u, tr["x_meas"], 1e-3, np.full(n, SIGMA**2), np.full(n, VARIANCE_FLOOR)
    )
    got = np.asarray(tr["nu"])
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert np.max(np.abs(got[1:])) > 0.5  # innovations of noise, not zeros


def test_process_noise_enters_as_q():
    # With process noise σ_p per √s on each state (factor 1), Q = σ_p²·dt.
    model = jfdi.load_model("rlc")
    sp = 0.02
    tr = _trajectory(model, process=sp)
    A, B = _rlc_matrices(model)
    import jax.numpy as jnp

    def u(t):
        return np.asarray(model.inputs(jnp.asarray(t)), float).reshape(-1)

    n = model.n_states
    ref = _numpy_kalman(A, B, u, tr["x_meas"], 1e-3, np.full(n, SIGMA**2), np.full(n, sp**2 * 1e-3))
    np.testing.assert_allclose(tr["nu"], ref, rtol=0, atol=1e-9)
    nu = tr["nu"][1:]
    assert np.all(np.abs(nu.var(axis=0) - 1) < 0.15)  # consistent: Q is the plant's


def test_healthy_innovations_are_white_with_unit_variance():
    model = jfdi.load_model("rlc")
    nu = _trajectory(model, t_end=10.0, seed=5)["nu"][1:]
    m = len(nu)
    for i in range(model.n_states):
        v = nu[:, i]
        assert abs(v.mean()) < 4 / np.sqrt(m)
        assert abs(v.var() - 1.0) < 0.05
        c = v - v.mean()
        for lag in range(1, 6):
            rho = np.dot(c[:-lag], c[lag:]) / np.dot(c, c)
            assert abs(rho) < 4 / np.sqrt(m), (i, lag, rho)


def test_a_fault_raises_the_normalised_innovation_squared():
    # R1 × 1.5 from t = 1 s: the nominal prediction misses by a fraction of σ per sample,
    # which the normalised innovations' mean square (≈ 1 when healthy) shows.
    model = jfdi.load_model("rlc")
    healthy = _trajectory(model)["nu"][1100:]
    faulty = _trajectory(model, [jfdi.FaultSpec("R1", 3.0, t0=1.0)])["nu"][1100:]
    assert np.all(np.abs((healthy**2).mean(axis=0) - 1) < 0.1)
    assert np.max((faulty**2).mean(axis=0)) > 2.5


def test_the_filter_runs_only_where_a_rule_asks_for_it():
    # Not an always-on family: a run without a rule pays nothing for it.
    model = jfdi.load_model("dc_motor_sensed")
    assert "nu" not in _run(model, t_end=0.5).trajectory
    tr = _trajectory(model, t_end=0.5, dt=1e-2)
    from jfdi._simulate.single import family_columns

    cols = family_columns(model, tr)
    assert [c for c in cols if c.startswith("nu_")] == [f"nu_{s}" for s in model.state_names]


@pytest.fixture(scope="module")
def kalman_study(tmp_path_factory):
    d = tmp_path_factory.mktemp("kalman")
    (d / "k.toml").write_text(
        """
name = "kalman_rule"
model = "dc_motor_sensed"
t_end = 2.0
dt = 0.01
scenarios = 96
seed = 2
healthy_fraction = 0.5

[faults]
parameters = ["Ra", "b", "J"]
kinds = ["abrupt"]
magnitude = { low = 0.3, high = 0.6, symmetric = true }
onset = [0.5, 1.0]

[noise]
sigma = [0.001]

[detector]
detect = ["kalman"]
target_false_alarm = 0.05
window = 0.5
calibration = 64

[detector.kalman]
statistic = "cusum"
drift = 0.5
"""
    )
    from helpers import quiet

    summary = jfdi.run_study(d / "k.toml", d / "out", log=quiet)
    return d, summary


def test_a_study_runs_the_kalman_family(kalman_study):
    d, summary = kalman_study
    fam = summary["families"]["kalman"]
    assert fam["statistic"] == "cusum"
    assert fam["detection_rate"] > 0.8
    assert summary["false_alarm_rate"] <= 0.2
    assert (d / "out" / "figures" / "families.png").stat().st_size > 0


def test_detect_on_a_log_with_the_kalman_rule(kalman_study, tmp_path):
    d, _ = kalman_study
    model = jfdi.load_model("dc_motor_sensed")
    run = _run(model, [jfdi.FaultSpec("Ra", 1.5, t0=1.0)], t_end=2.0, dt=0.01)
    frame = pd.DataFrame(run.columns())
    det = jfdi.detect(model, frame, study=d / "k.toml", identify=False, out=tmp_path / "det")
    entry = det.families["kalman"]
    assert entry["statistic"]["alarm"] is not None and entry["statistic"]["alarm"] > 1.0
    assert set(entry["score"]) == set(model.state_names)
    assert "statistic_kalman" in det.residuals and "nu_" + model.state_names[0] in det.residuals
    saved = json.loads((tmp_path / "det" / "detection.json").read_text())
    assert saved["families"]["kalman"]["statistic"]["name"] == "cusum"


def test_registry_entry():
    d = REGISTRY["kalman"]
    assert d.white and d.needs == "states" and d.pattern == "components"


def test_signature_follows_the_gain_against_the_coupling():
    # The field flux φ_e feeds the armature (k·φ_e·ω) and nothing feeds it back, yet an
    # armature fault (Ra × 2) reaches φ_e's innovation: the gain carries the armature's
    # innovation into the estimate of every correlated state. The signature is the coupling
    # graph's connected component, so the joint isolation's subset rule keeps that class.
    from jfdi._residuals.kalman import kalman_signature

    model = jfdi.load_model("dc_motor")
    healthy = _trajectory(model, t_end=3.0)["nu"][1500:]
    ra = jfdi.FaultSpec("Ra", float(model.params["Ra"]) * 2, t0=1.0)
    faulty = _trajectory(model, [ra], t_end=3.0)["nu"][1500:]
    e = model.state_names.index("phi_e")
    assert (healthy[:, e] ** 2).mean() < 1.2 and (faulty[:, e] ** 2).mean() > 4
    sig = kalman_signature(model, jfdi.isolation_table(model), channels=True)
    assert "nu_phi_e" in sig.parameters["Ra"]
    assert all(sig.parameters[p] == set(sig.components) for p in model.parameter_names)


def test_measurement_and_process_sigma_override_r_and_q():
    # [detector.kalman] measurement_sigma and process_sigma replace the study's noise in R and
    # Q = σ_p²·dt: the innovations are the numpy filter's with those covariances.
    import jax.numpy as jnp

    model = jfdi.load_model("rlc")
    sm, sp = 3 * SIGMA, (0.05, 0.01)
    options = (("kalman", (("measurement_sigma", (sm,)), ("process_sigma", sp))),)
    cfg = jfdi.SimConfig.make(2.0, 1e-3, noise=True)
    det = jfdi.Detector(jnp.asarray(1.0), jnp.zeros((0,)), residuals=("kalman",), options=options)
    scenario = jfdi.make_scenario(model, (), noise=SIGMA, seed=3)
    _, tr = jfdi.simulate(model, scenario, cfg, det, True)
    A, B = _rlc_matrices(model)

    def u(t):
        return np.asarray(model.inputs(jnp.asarray(t)), float).reshape(-1)

    n = model.n_states
    ref = _numpy_kalman(
        A, B, u, np.asarray(tr["x_meas"]), 1e-3, np.full(n, sm**2), np.square(sp) * 1e-3
    )
    np.testing.assert_allclose(np.asarray(tr["nu"]), ref, rtol=0, atol=1e-9)
    # R three times the noise: the healthy innovations' variance falls well below 1.
    assert np.all(np.asarray(tr["nu"])[1:].var(axis=0) < 0.5)


def test_kalman_options_in_the_study_file():
    from helpers import SMALL_STUDY

    d = {
        **SMALL_STUDY,
        "detector": {
            **SMALL_STUDY.get("detector", {}),
            "detect": ["kalman"],
            "kalman": {"statistic": "cusum", "measurement_sigma": [0.002, 0.001, 0.003]},
        },
    }
    study = jfdi.Study.from_dict(d, source="s.toml")
    assert study.family("kalman").options == (("measurement_sigma", (0.002, 0.001, 0.003)),)
    import tomllib

    again = jfdi.Study.from_dict(tomllib.loads(study.to_toml()), source="again.toml")
    assert again.family("kalman") == study.family("kalman")
    assert study.family("arr").options == ()

    def error(table) -> str:
        bad = {**d, "detector": {**d["detector"], **table}}
        with pytest.raises(jfdi.JfdiInputError) as info:
            jfdi.Study.from_dict(bad, source="s.toml")
        return str(info.value)

    assert "process_sigma" in error({"kalman": {"process_sigma": True}})
    assert "process_sigma" in error({"kalman": {"process_sigma": [-1.0]}})
    assert "unknown key 'measurement_sigma'" in error({"arr": {"measurement_sigma": 0.1}})


def test_kalman_options_reach_the_kernel_and_are_checked_against_the_model():
    from helpers import SMALL_STUDY

    from jfdi._study.kernel import make_runner
    from jfdi._study.spec import validate_against_model

    def study(sigmas):
        detector = {**SMALL_STUDY["detector"], "detect": ["kalman"]}
        detector["kalman"] = {"process_sigma": sigmas}
        return jfdi.Study.from_dict({**SMALL_STUDY, "detector": detector}, source="s.toml")

    model = jfdi.load_model("dc_motor")
    runner = make_runner(study(0.5), model, 1.0, 16)
    ((family, ((key, sigma),)),) = runner.detector.options
    assert (family, key) == ("kalman", "process_sigma")
    np.testing.assert_array_equal(sigma, [0.5])  # an array: an argument, not a constant
    with pytest.raises(jfdi.JfdiInputError, match="Detector.options"):
        jfdi.Detector(1.0, np.zeros(0), options=(("arr", (("process_sigma", 0.1),)),))
    with pytest.raises(jfdi.JfdiInputError, match=r"\[detector.kalman\] process_sigma: needs"):
        validate_against_model(study([0.1, 0.2]), model)
