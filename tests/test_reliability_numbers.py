"""Issue 12, wrong numbers: a non-finite score, residual or measurement is a failed scenario
that says which (never "ok"), calibration never yields a non-finite threshold, the summary
never counts NaN scores; and float64/float32 results are bit-identical for any chunk size and
XLA device count on one machine."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import types
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi import ScenarioTable
from jfdi._bondgraph.signatures import isolation_table
from jfdi._detect.calibration import calibrate_thresholds
from jfdi._detect.isolation import Isolator
from jfdi._detect.monitor import Monitor
from jfdi._errors import JfdiInputError
from jfdi._report.summary import summarize
from jfdi._residuals.arr import ArrResidual
from jfdi._residuals.energy import EnergyResidual
from jfdi._simulate.loop import Pipeline, _status
from jfdi._simulate.status import STATUS, Status
from jfdi._stats.metrics import roc_auc
from jfdi._study import kernel
from jfdi._study.store import chunk_frame

ROOT = Path(__file__).resolve().parent.parent

# -- non-finite numbers are failures -----------------------------------------------------------


def test_status_messages_keep_the_pinned_ones():
    assert STATUS[:3] == ("ok", "non-finite state", "solver failed")
    assert len(set(STATUS)) == len(STATUS) == len(Status)
    assert [s.message for s in Status] == list(STATUS)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_running_maxima_keep_a_non_finite_sample(bad):
    """The end-of-run check relies on it: a NaN or infinity seen once stays in the maxima."""
    mon = Monitor(jnp.asarray(1.0), jnp.asarray([0.5, 2.0]))
    st = mon.init([jnp.zeros(2)], (2,), jnp.float64)
    for k, v in enumerate([0.1, bad, 0.2, 0.3]):
        rd = jnp.asarray([v, 0.1])
        st = mon.step(st, k * 0.1, rd, [rd], [rd])
    for got in (st.score, st.r_max[0], st.x_max[0]):
        got = np.asarray(got)
        assert not np.isfinite(got[0]) and got[1] == 0.1
        assert np.isnan(got[0]) == bool(np.isnan(bad))


def _loop_state(score=0.0, rd=0.0, e_in=1.0, r=0.0, x=1.0, plant=True):
    """The parts of a finished loop's state that :func:`_status` reads, one lane each."""
    a = lambda v: jnp.asarray([v], jnp.float64)  # noqa: E731
    monitor = types.SimpleNamespace(
        score=a(score), r_max=[a(0.0), a(r)], x_max=[a(x), a(1.0)], finite=jnp.asarray([plant])
    )
    energy = types.SimpleNamespace(residual=a(rd), energy_in=a(e_in))
    return types.SimpleNamespace(monitor=monitor, residuals=(energy,))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize(
    "field, status",
    [
        ("score", Status.NONFINITE_ENERGY),
        ("rd", Status.NONFINITE_ENERGY),
        ("e_in", Status.NONFINITE_ENERGY),
        ("r", Status.NONFINITE_RESIDUAL),
        ("x", Status.NONFINITE_MEASUREMENT),
    ],
)
def test_each_non_finite_reduction_names_its_failure(field, status, bad):
    # The energy family's part alone runs (no ARRs); Pipeline.checks gathers its checks
    # (the part's own) beside the monitor's.
    energy = types.SimpleNamespace(checks=lambda s: EnergyResidual.checks(None, s))
    parts = types.SimpleNamespace(batch=(1,), residuals=(energy,), states=True)
    parts.checks = lambda c: Pipeline.checks(parts, c)
    code, finite = _status(parts, _loop_state(**{field: bad}), None)
    assert int(code[0]) == status and not bool(finite[0])
    code, finite = _status(parts, _loop_state(), None)
    assert int(code[0]) == Status.OK and bool(finite[0])
    # The most upstream failure is reported: the plant, then the measurements.
    code, _ = _status(parts, _loop_state(plant=False, **{field: bad}), None)
    assert int(code[0]) == Status.NONFINITE
    code, _ = _status(parts, _loop_state(score=bad, r=bad, x=bad), None)
    assert int(code[0]) == Status.NONFINITE_MEASUREMENT


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_arr_peak_is_a_residual_failure(bad):
    # Energy and ARR parts: the ARR part's checks (its running maxima) join the state
    # residuals' kind; a non-finite energy balance outranks them (more upstream).
    a = lambda v: jnp.asarray([v], jnp.float64)  # noqa: E731
    energy = types.SimpleNamespace(checks=lambda s: EnergyResidual.checks(None, s))
    arr = types.SimpleNamespace(checks=lambda s: ArrResidual.checks(None, s))
    parts = types.SimpleNamespace(batch=(1,), residuals=(energy, arr), states=True)
    parts.checks = lambda c: Pipeline.checks(parts, c)

    def status(peaks, **kw):
        c = _loop_state(**kw)
        c.residuals = (c.residuals[0], types.SimpleNamespace(peak=[a(p) for p in peaks]))
        code, finite = _status(parts, c, None)
        return int(code[0]), bool(finite[0])

    assert status([0.0, 2.0]) == (Status.OK, True)
    assert status([0.0, bad]) == (Status.NONFINITE_RESIDUAL, False)
    assert status([bad], rd=bad) == (Status.NONFINITE_ENERGY, False)
    # Without measured states (no energy part, no monitored R_d) the ARRs alone are checked.
    parts.residuals, parts.states = (arr,), False
    c = _loop_state(score=bad)
    c.monitor.r_max = []
    c.residuals = (types.SimpleNamespace(peak=[a(bad)]),)
    assert int(_status(parts, c, None)[0][0]) == Status.NONFINITE_RESIDUAL
    c.residuals = (types.SimpleNamespace(peak=[a(1.0)]),)
    assert int(_status(parts, c, None)[0][0]) == Status.OK


def _healthy_table(noise) -> ScenarioTable:
    n = len(noise)
    nan = np.full(n, np.nan)
    return ScenarioTable(
        np.full(n, -1),
        np.full(n, -1),
        np.zeros(n),
        nan,
        nan.copy(),
        np.asarray(noise),
        np.ones((7, n)),
    )


SHORT = dict(name="nf", model="dc_motor", t_end=0.05, dt=0.001, noise=(0.001,), threshold=1.0)


def test_overflowing_noise_fails_the_scenario_and_spares_its_mates():
    """σ = 1e300 (beyond what a study file accepts; the kernel must be safe anyway): the
    noisy measurements stay finite but R_d overflows to NaN. Those lanes fail with their
    numbers NaN; the other lanes keep exactly the bits they have without them."""
    model = jfdi.load_model("dc_motor")
    study = jfdi.Study(scenarios=6, isolation_thresholds=(1.0,) * 3, **SHORT)
    noise = [0.001, 1e300, 1e200, 0.0, 1e300, 0.001]
    runner = kernel.make_runner(study, model, 1.0, len(noise))
    s = runner.run(_healthy_table(noise), 0, len(noise))
    bad = np.asarray(noise) > 1e150
    assert [STATUS[c] for c in s.status[bad]] == ["non-finite energy residual"] * 3
    assert (s.status[~bad] == Status.OK).all()
    for name in ("score", "alarm", "energy_in", "rd_final"):
        assert np.isnan(getattr(s, name)[bad]).all(), name
    for name in ("crossings", "r_max", "x_max"):
        assert np.isnan(getattr(s, name)[:, bad]).all(), name
    assert np.isfinite(s.score[~bad]).all() and np.isfinite(s.r_max[:, ~bad]).all()
    # Lanes 0, 3, 5 alone (same keys: index_offset) give the same bits.
    for lane in np.nonzero(~bad)[0]:
        alone = runner.run(_healthy_table([noise[lane]]), 0, 1, index_offset=int(lane))
        assert alone.score.tobytes() == s.score[lane : lane + 1].tobytes()
        assert alone.r_max.tobytes() == s.r_max[:, lane : lane + 1].tobytes()


def test_summary_counts_no_nan_score(tmp_path):
    """Healthy lanes with overflowing noise fail; the summary's ROC is the finite runs' (not
    a perfect 1.0 from NaN healthy scores), and a row that claims "ok" with a NaN score is
    counted failed."""
    model = jfdi.load_model("dc_motor")
    names = model.parameter_names
    n = 16
    study = jfdi.Study(scenarios=n, isolation_thresholds=(1e-3,) * 3, **SHORT)
    b = names.index("b")
    p = np.where(np.arange(n) % 2 == 1, b, -1)
    onset = np.where(p >= 0, 0.02, np.nan)
    noise = np.where(np.arange(n) % 4 == 0, 1e300, 0.001)  # half of the healthy runs
    table = ScenarioTable(
        p,
        np.where(p >= 0, 0, -1),
        np.where(p >= 0, 0.3, 0.0),
        onset,
        onset.copy(),
        noise,
        np.ones((7, n)),
    )
    thr, iso = 1e-3, np.full(3, 1e-3)
    s = kernel.make_runner(study, model, thr, n).run(table, 0, n)
    isolator = Isolator.of(isolation_table(model), names)
    df = chunk_frame(model, isolator, table, 0, n, s, iso)
    failed = df["status"] != "ok"
    assert (failed == (noise > 1)).all()
    assert (df.loc[failed, "status"] == "non-finite energy residual").all()
    assert df.loc[failed, "score"].isna().all() and not df.loc[failed, "detected"].any()
    got = summarize(df, study, model, isolation_table(model))
    ok = ~failed
    pos = df.loc[ok & (df["fault"] != "none"), "score"].to_numpy()
    neg = df.loc[ok & (df["fault"] == "none"), "score"].to_numpy()
    assert got["failed"] == failed.sum() and got["healthy"] == len(neg) == 4
    assert got["roc_auc"] == roc_auc(pos, neg)
    # A results file from an engine that wrote "ok" next to a NaN score: not counted.
    legacy = df.copy()
    legacy["status"] = "ok"
    again = summarize(legacy, study, model, isolation_table(model))
    assert again["failed"] == got["failed"] and again["roc_auc"] == got["roc_auc"]


def _cal(score, r_max=None, x_max=None, e_in=None, **kw):
    n = len(score)
    r_max = np.full((3, n), 1e-3) if r_max is None else r_max
    x_max = np.ones((3, n)) if x_max is None else x_max
    e_in = np.ones(n) if e_in is None else e_in
    return calibrate_thresholds(np.asarray(score, float), r_max, x_max, e_in, **kw)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("where", ["score", "r_max", "x_max", "e_in"])
def test_calibration_refuses_non_finite_healthy_results(where, bad):
    args = {"score": np.ones(8)}
    if where != "score":
        args[where] = np.ones((3, 8)) if where != "e_in" else np.ones(8)
    v = args[where]
    v[..., 2] = bad
    with pytest.raises(JfdiInputError) as e:
        _cal(**args, source="my.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("my.toml: calibration: 1 of 8 healthy runs")


def test_calibration_refuses_an_overflowing_threshold():
    r_max = np.full((3, 8), 1.5e308)  # finite, but the margin 1.5 × it is not
    with pytest.raises(JfdiInputError, match="isolation threshold of state 0 overflows"):
        _cal(np.ones(8), r_max=r_max, source="s")
    with pytest.raises(JfdiInputError, match="detection threshold overflows"):
        _cal(np.ones(8), e_in=np.full(8, 1e308), energy_floor=1e10)
    got = _cal(np.ones(8))
    assert math.isfinite(got.detection) and all(map(math.isfinite, got.isolation))


# -- bit-identical for any chunk size and device count -----------------------------------------

CHUNKS = (0, 1, 7, 96)  # automatic, one lane, odd, the whole study in one chunk


def _study(dtype: str, chunk: int):
    """The paper study, small: 96 scenarios over 1 s (faults inside it)."""
    return jfdi.load_study("paper_dc_motor").replace(
        scenarios=96,
        t_end=1.0,
        onset=(0.2, 0.7),
        drift_duration=(0.05, 0.3),
        window=0.1,
        calibration=32,
        examples=(),
        dtype=dtype,
        chunk=chunk,
    )


def _run_all(dtype: str, chunks, out: Path) -> None:
    from jfdi._report import figures

    # The numbers are compared, not the figures (tested elsewhere): 40 % of each run's time.
    keep, figures.study_figures = figures.study_figures, lambda *a, **k: None
    try:
        for c in chunks:
            folder = out / f"{dtype}-{c}"
            jfdi.run_study(_study(dtype, c), folder, progress=False, log=lambda *a: None)
    finally:
        figures.study_figures = keep


def _frame_bytes(path: Path) -> dict:
    df = pd.read_parquet(path / "scenarios.parquet")
    out = {}
    for c in df.columns:
        v = df[c].to_numpy()
        if v.dtype == object and len(v) and isinstance(v[0], np.ndarray):
            v = np.stack(v)
        out[c] = v.tobytes() if v.dtype.kind in "fiub" else tuple(v)
    return out


def _in_subprocess(devices: int, dtypes, chunks, out: Path) -> None:
    code = (
        "import os, sys, jfdi\n"
        f"os.environ['XLA_FLAGS'] = jfdi.cpu_flags(devices={devices})\n"
        "import jax\n"
        "jax.config.update('jax_enable_x64', True)\n"
        f"assert len(jax.devices()) == {devices}\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from test_reliability_numbers import _run_all\n"
        f"for dtype in {tuple(dtypes)!r}:\n"
        f"    _run_all(dtype, {tuple(chunks)!r}, __import__('pathlib').Path(sys.argv[2]))\n"
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)}
    env.pop("XLA_FLAGS", None)
    p = subprocess.run(
        [sys.executable, "-c", code, str(Path(__file__).parent), str(out)],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=900,
    )
    assert p.returncode == 0, p.stderr[-3000:]


DTYPES = ("float64", "float32")
SUB_CHUNKS = (0, 7)  # automatic and odd, on 2 and 3 devices


@pytest.fixture(scope="module")
def other_devices(tmp_path_factory):
    """The study at :data:`SUB_CHUNKS` with 2 and 3 XLA devices, both dtypes: one process per
    device count (a process's start-up is most of what a dtype would add)."""
    out = tmp_path_factory.mktemp("devices")
    for devices in (2, 3):
        _in_subprocess(devices, DTYPES, SUB_CHUNKS, out / f"d{devices}")
    return out


@pytest.mark.parametrize("dtype", DTYPES)
def test_results_are_bit_identical_for_any_chunk_size_and_device_count(
    dtype, tmp_path, other_devices
):
    """The study at chunk = 0, 1, 7, 96 in this process (one XLA device) and at 0 and 7 with 2
    and 3 devices: every column of scenarios.parquet byte for byte, and the same thresholds."""
    _run_all(dtype, CHUNKS, tmp_path)
    runs = [tmp_path / f"{dtype}-{c}" for c in CHUNKS]
    runs += [other_devices / f"d{d}" / f"{dtype}-{c}" for d in (2, 3) for c in SUB_CHUNKS]
    ref = _frame_bytes(runs[0])
    ref_toml = (runs[0] / "study.toml").read_text()
    assert len(pd.read_parquet(runs[0] / "scenarios.parquet")) == 96
    for run in runs[1:]:
        got = _frame_bytes(run)
        assert got.keys() == ref.keys()
        differs = [c for c in ref if got[c] != ref[c]]
        assert not differs, f"{run}: {differs}"
        # The resolved study differs only in its chunk line.
        strip = lambda t: [x for x in t.splitlines() if not x.startswith("chunk")]  # noqa: E731
        assert strip((run / "study.toml").read_text()) == strip(ref_toml), run


# -- model-side: extreme values in the isolation table, a zero modulus that divides -------------

# Values that used to make ∂f/∂J underflow to 0 at every random state ("structural and
# autodiff signatures disagree for ['J']").
EXTREME = {"Ra": 1.0, "La": 1.0, "k": 1e150, "J": 1e150, "b": 1e-20, "Re": 1.0, "Le": 1e-20}


def _dc_motor_with(values: dict, path: Path) -> Path:
    import tomllib

    import tomli_w

    data = tomllib.loads((ROOT / "jfdi" / "models" / "dc_motor.toml").read_text())
    for name, v in values.items():
        data["elements"][name]["value"] = v
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize(
    "values",
    [
        EXTREME,
        {
            "Ra": 1e-150,
            "La": 1e100,
            "k": 1e150,
            "J": 1e-100,
            "b": 1e-100,
            "Re": 1e-150,
            "Le": 1e150,
        },
        {"Ra": 1e20, "La": 1e-100, "k": 1e20, "J": 1e-100, "b": 1e-20, "Re": 1e-100, "Le": 1e150},
    ],
)
def test_isolation_table_of_extreme_values_is_the_structure(values, tmp_path):
    model = jfdi.load_model(_dc_motor_with(values, tmp_path / "m.toml"))
    nominal = isolation_table(jfdi.load_model("dc_motor"))
    table = isolation_table(model)
    assert table.signatures == table.numeric == nominal.signatures
    assert table.classes == nominal.classes


def test_autodiff_cross_check_reports_cancellations_catches_a_missed_dependence(
    monkeypatch,
):
    from jfdi._bondgraph import signatures

    model = jfdi.load_model("dc_motor")
    right = model.structural_signatures()
    # The structure is patched below, which the tables kept per graph cannot see: none kept.
    monkeypatch.setattr(signatures, "_table_key", lambda *a: None)
    # A dependence the structure lists and autodiff finds identically zero (terms that
    # cancel) is reported, the autodiff signature given; one the structure misses raises.
    wrong = {**right, "b": right["b"] | {"phi_e"}}
    monkeypatch.setattr(type(model), "structural_signatures", lambda self: wrong)
    table = isolation_table(model)
    assert table.signatures == right and set(table.cancellations) == {"b"}
    assert "dphi_e/dt" in table.cancellations["b"]
    assert table.to_json()["cancellations"] == table.cancellations
    missing = {**right, "J": right["J"] - {"phi_a"}}
    monkeypatch.setattr(type(model), "structural_signatures", lambda self: missing)
    with pytest.raises(RuntimeError, match=r"disagree for \['J'\]"):
        isolation_table(model)


def _tf_divides(initial: float, modulated: bool = True) -> jfdi.BondGraph:
    """Flow source on a 0-junction with a capacitor (state q) → TF → 1-junction with I and R:
    the 0-junction's effort drives the TF, whose modulus then divides (e₂ = e₁ / m)."""
    bg = jfdi.BondGraph("tf_divides")
    bg.add("Sf", "Sf", 1.0)
    bg.add("j0", "0")
    bg.add("C0", "C", 1.0, state="q", initial=initial)
    bg.add("T", "TF", 2.0, **({"modulated_by": "q"} if modulated else {}))
    bg.add("j1", "1")
    bg.add("I1", "I", 1.0)
    bg.add("R1", "R", 1.0)
    for a, b in [("Sf", "j0"), ("j0", "C0"), ("j0", "T"), ("T", "j1"), ("j1", "I1"), ("j1", "R1")]:
        bg.bond(a, b)
    return bg


def test_a_dividing_modulus_whose_state_starts_at_zero_is_refused():
    with pytest.raises(jfdi.ModelError) as e:
        _tf_divides(0.0).to_model()
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith("<bond graph 'tf_divides'>: element 'T': its modulus T·q divides")
    assert "state 'q' starts at 0" in msg
    for ok in (_tf_divides(0.5), _tf_divides(0.0, modulated=False)):
        model = ok.to_model()
        assert any(op.kind == "div" for op in model.program.ops)
        xdot = model.vector_field(model.x0, model.inputs(jnp.asarray(0.0)))
        assert np.isfinite(np.asarray(xdot)).all()


def test_a_dividing_modulus_in_a_model_file_names_the_file(tmp_path):
    from helpers import bond_graph_data, to_toml

    path = tmp_path / "tf.toml"
    data = bond_graph_data(_tf_divides(0.5))
    data["elements"]["C0"]["initial"] = 0.0
    path.write_text(to_toml(data))
    with pytest.raises(jfdi.ModelError, match=rf"^{path}: element 'T': .*'q' starts at 0"):
        jfdi.load_model(path)


def test_a_multiplying_modulus_may_start_at_zero():
    """The DC motor's GY is modulated by the field flux phi_e, which starts at 0: it
    multiplies, and the model builds and runs."""
    model = jfdi.load_model("dc_motor")
    assert float(model.x0[model.state_names.index("phi_e")]) == 0.0
    gy = [op for op in model.program.ops if op.element == "k"]
    assert gy and all(op.kind == "mul" for op in gy)
