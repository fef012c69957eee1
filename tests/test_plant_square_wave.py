"""Square-wave sources (``signal = "square"``): the signal, its jumps as event instants of the
plant (split in closed form by the RK4 plant, listed for the diffrax plant), and the model
file's keys for it.

References: the signal's definition in numpy (value ± amplitude by frac(f·t + φ/2π) < duty);
the exact solution of ṗ = F(t) − (b/m)·p for a piecewise-constant F, propagated segment by
segment between the jumps, fault onsets and samples (an exponential per segment).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL_STUDY, no_alarm_detector, to_toml

import jfdi
from jfdi._model.sources import SquareWave
from jfdi._plant.events import square_steps
from jfdi._study.run import prepare

V0, AMP, FREQ, PHASE, DUTY = 0.5, 2.0, 3.7, 1.1, 0.3
T_END, DT = 2.0, 0.01


def square(t, value=V0, amplitude=AMP, frequency=FREQ, phase=PHASE, duty=DUTY):
    high = np.mod(frequency * t + phase / (2 * np.pi), 1.0) < duty
    return np.where(high, value + amplitude, value - amplitude)


def mass(b=None, f0=None, **signal):
    """A mass m = 2 driven by a square-wave force (and a damper b, a constant force f0)."""
    kw = dict(value=V0, amplitude=AMP, frequency=FREQ, phase=PHASE, duty=DUTY) | signal
    bg = jfdi.BondGraph("mass").add("F", "Se", signal="square", **kw).add("s", "1")
    bg.add("m", "I", value=2.0, state="p", initial=0.25).bond("F", "s").bond("s", "m")
    if b is not None:
        bg.add("b", "R", value=b).bond("s", "b")
    if f0 is not None:
        bg.add("F0", "Se", value=f0).bond("F0", "s")
    return bg.to_model()


def exact(model, t_samples, fault=None):
    """p at ``t_samples`` for ṗ = F(t) + f0 − k·p, k = b/m (k = 0 without a damper), F from
    :func:`square`; ``fault`` = (new b, onset)."""
    m = float(model.params["m"])
    b = float(model.params.get("b", 0.0))
    f0 = float(model.sources.value[1]) if model.n_inputs > 1 else 0.0
    edges = SquareWave.of(FREQ, PHASE, DUTY).times(T_END)
    cuts = [edges, t_samples] + ([[fault[1]]] if fault else [])
    ts = np.unique(np.concatenate([[0.0], *cuts]))
    p, out = float(model.x0[0]), {0.0: float(model.x0[0])}
    for a, c in zip(ts[:-1], ts[1:], strict=True):
        f = square((a + c) / 2) + f0
        k = (fault[0] if fault and (a + c) / 2 > fault[1] else b) / m
        h = c - a
        p = p + f * h if k == 0 else f / k + (p - f / k) * np.exp(-k * h)
        out[c] = p
    return np.array([out[t] for t in t_samples])


def run(model, scenario, config):
    _, traj = eqx.filter_jit(jfdi.simulate)(
        model, scenario, config, no_alarm_detector(), record=("x", "u")
    )
    return traj


def test_signal_matches_its_definition():
    model = mass()
    rng = np.random.default_rng(1)
    t = rng.uniform(-1.0, 5.0, 4000)
    edges = SquareWave.of(FREQ, PHASE, DUTY).times(10.0)
    t = t[np.min(np.abs(t[:, None] - edges[None]), axis=1) > 1e-9]  # not within rounding
    np.testing.assert_array_equal(np.asarray(model.inputs(jnp.asarray(t)))[0], square(t))
    # The jumps are where the definition changes value, two per period.
    fine = np.linspace(0, 10.0, 2_000_001)
    changes = fine[1:][np.diff(square(fine)) != 0]
    assert len(edges) == len(changes) == pytest.approx(2 * FREQ * 10.0, abs=2)
    np.testing.assert_allclose(edges, changes, atol=1e-5)
    # Step ends see their own side: just before a jump, and the value after it from there on.
    e = jnp.asarray(edges[3])
    before, after = square(edges[3] - 1e-6), square(edges[3] + 1e-6)
    assert float(model.inputs(e, e - 1e-9)[0]) == before
    assert float(model.inputs(e, e + 1e-9)[0]) == after


@pytest.mark.parametrize("substeps, dtype", [(1, "float64"), (3, "float64"), (1, "float32")])
def test_plant_is_exact_for_a_square_force(substeps, dtype):
    # ṗ = F(t): RK4 is exact on each constant piece, so with every jump split exactly the
    # momentum is the closed form at every sample, also where jumps fall inside steps (to
    # rounding: float32 resolves the jumps to ~1e-7 s; a smeared jump is off by ~1e-2).
    model = mass()
    config = jfdi.SimConfig.make(T_END, DT, substeps=substeps, noise=False, dtype=dtype)
    t = np.arange(config.n_steps + 1) * DT
    edges = SquareWave.of(FREQ, PHASE, DUTY).times(T_END)
    assert np.min(np.abs(edges[:, None] - t[None])) > 1e-4  # none on the sample grid
    flags = np.asarray(square_steps(model.input_square_waves(), jnp.asarray(DT, dtype), config))
    assert set(np.nonzero(flags)[0]) == set(np.floor(edges / DT).astype(int))
    traj = run(model, jfdi.make_scenario(model), config)
    atol = 1e-12 if dtype == "float64" else 1e-5
    np.testing.assert_allclose(traj["x"][:, 0], exact(model, t), rtol=0, atol=atol)
    np.testing.assert_array_equal(traj["u"][:, 0], square(t).astype(dtype))


@pytest.mark.parametrize("substeps", [1, 2])
def test_square_wave_with_fault_instants_and_batch_mates(substeps):
    # A damped mass, a square force and abrupt damper faults inside sample intervals: the
    # exact solution in every lane (the split merges the lane's instants with the jumps; a
    # jump smeared over a step would be off by ~ΔF·h/2 = 1e-2; RK4's own error on the
    # exponential, (k·h)⁵/120 per step, stays near 1e-10), and a lane's result does not
    # depend on its batch-mates.
    model = mass(b=1.0, f0=-0.7)  # a constant source beside the square wave, too
    config = jfdi.SimConfig.make(T_END, DT, substeps=substeps, noise=False)
    faults = [[], [jfdi.FaultSpec("b", 3.0, 0.52345)], [jfdi.FaultSpec("b", 0.2, 1.30071)]]
    scenarios = [jfdi.make_scenario(model, f, index=i) for i, f in enumerate(faults)]
    batch = run(model, jfdi.stack_scenarios(scenarios), config)["x"][:, 0]
    t = np.arange(config.n_steps + 1) * DT
    for i, f in enumerate(faults):
        want = exact(model, t, (f[0].value, f[0].t0) if f else None)
        np.testing.assert_allclose(batch[:, i], want, rtol=0, atol=1e-9)
    # Lane 0 among healthy batch-mates only (no lane splits at all): the same bits.
    alone = run(model, jfdi.stack_scenarios(scenarios[:1] * 3), config)["x"][:, 0, 0]
    np.testing.assert_array_equal(batch[:, 0], alone)


def test_diffrax_plant_steps_onto_the_jumps():
    model = mass(b=1.0)
    config = jfdi.SimConfig.make(T_END, DT, noise=False, plant="diffrax")
    traj = run(model, jfdi.make_scenario(model), config)
    t = np.arange(config.n_steps + 1) * DT
    np.testing.assert_allclose(traj["x"][:, 0], exact(model, t), rtol=0, atol=1e-8)


def test_more_than_one_period_per_sample_is_refused():
    model = mass(frequency=150.0)
    config = jfdi.SimConfig.make(0.1, DT, noise=False)
    with pytest.raises(jfdi.JfdiInputError, match=r"source 'F': a square wave of 150 Hz"):
        run(model, jfdi.make_scenario(model), config)


@pytest.mark.parametrize(
    "spec, message",
    [
        (dict(frequency=0.0), "frequency: must be positive (got 0.0)"),
        (dict(duty=1.0), "duty: must be < 1 (got 1.0)"),
        (dict(duty=0.0), "duty: must be positive (got 0.0)"),
        (dict(amplitude=None), "missing 'amplitude'"),
        (dict(at=1.0), "key 'at' does not apply to a square signal"),
    ],
)
def test_model_file_square_keys(spec, message):
    kw = dict(signal="square", value=1.0, amplitude=1.0, frequency=2.0) | spec
    kw = {k: v for k, v in kw.items() if v is not None}
    bg = jfdi.BondGraph("m")
    with pytest.raises(jfdi.ModelError) as e:
        bg.add("F", "Se", **kw)
    assert f"element 'F': {message}" in str(e.value) and "\n" not in str(e.value)


def test_duty_is_for_square_waves_only():
    with pytest.raises(jfdi.ModelError, match="key 'duty' does not apply to a sine signal"):
        jfdi.BondGraph("m").add("F", "Se", signal="sine", value=1.0, amplitude=1.0, duty=0.2)
    assert mass(duty=0.5).sources.square[0].duty == 0.5
    bg = jfdi.BondGraph("m").add("F", "Se", signal="square", value=0, amplitude=1, frequency=1)
    assert bg.elements["F"].signal.duty == 0.5  # the default


def test_study_refuses_a_square_wave_faster_than_its_samples(tmp_path):
    data = {
        "name": "fast",
        "bonds": [["F", "s"], ["s", "m"]],
        "elements": {
            "F": dict(type="Se", signal="square", value=0, amplitude=1, frequency=150.0),
            "s": {"type": "1"},
            "m": {"type": "I", "value": 2.0},
        },
    }
    (tmp_path / "fast.toml").write_text(to_toml(data))
    model = str(tmp_path / "fast.toml")
    study = jfdi.Study.from_dict(dict(SMALL_STUDY, model=model), source="s.toml")
    with pytest.raises(jfdi.JfdiInputError) as e:
        prepare(study)
    msg = str(e.value)
    assert msg.startswith("s.toml: model 'fast': source 'F': a square wave of 150 Hz")
    assert "\n" not in msg
