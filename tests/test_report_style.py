"""The figure rule (jfdi/_report/style.py) in every figure, read through matplotlib's object
model, not pixels: delays on log axes, false-alarm axes log where the target is ≤ 1 %, counts
on rates and medians, estimates from fewer than 10 events hatched and labelled "n < 10",
units and Greek names on state axes, symlog ticks apart, interval digits.

Reference: synthetic results (test_report_families.family_frame), a hand-made summary for
targets.png, and stand-ins for a single run and a detection (no simulation)."""

from __future__ import annotations

import types

import numpy as np
import pandas as pd
import pytest
from test_report_families import MODEL, family_frame, family_study

from jfdi._report import detection as detection_mod, figures, style
from jfdi._report.summary import summarize


@pytest.fixture
def drawn(monkeypatch):
    """{file name: figure} of what the figure functions would have saved."""
    out = {}

    def keep(fig, path):
        out[getattr(path, "name", str(path))] = fig

    monkeypatch.setattr(figures, "_save", keep)
    yield out
    import matplotlib.pyplot as plt

    for fig in out.values():
        plt.close(fig)


def texts(fig) -> list[str]:
    """Every text of a figure: titles, labels, annotations, legend entries, tick labels."""
    found = [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text"))]
    return [t for t in found if t]


def hatched(ax) -> list:
    return [p for p in ax.patches if p.get_hatch() and p.get_gid() == "few"]


def study_run(target_false_alarm, n=400, seed=0):
    df = family_frame(n=n, seed=seed)
    study = family_study(target_false_alarm=target_false_alarm)
    return df, summarize(df, study, MODEL, jfdi_table()), study


def jfdi_table():
    import jfdi

    return jfdi.isolation_table(MODEL)


def test_helpers():
    assert style.greek("phi_a") == "φ_a" and style.greek("omega") == "ω"
    assert style.greek("Sigma_1") == "Σ_1" and style.greek("p") == "p"
    assert style.greek("phase") == "phase"  # only a whole Greek name
    assert style.state_label("phi_e", "Wb") == "φ_e (Wb)"
    assert style.interval_text(1.000002, 0.999985, 1.000019) == (
        "1.000002 (95 %: 0.999985 to 1.000019)"
    )
    assert style.few(3) and style.few(9) and not style.few(10) and not style.few(0)
    edges = style.delay_bins([1e-3, 0.01, 2.0])
    assert np.allclose(np.diff(np.log10(edges)), 1 / 6)  # log-spaced
    assert edges[0] <= 1e-3 and edges[-1] >= 2.0


@pytest.mark.parametrize("span", [(0.004, 1.05), (0.02, 0.3), (1e-5, 1.0), (0.5, 3.0)])
def test_log_axis_labels_are_plain_numbers(span):
    """On matplotlib's own choice of ticks to label, each label is the tick's value as a plain
    number (no mathtext): 0.01, 0.2, 1e-05."""
    plt = figures._plt()
    fig, (ax, ref) = plt.subplots(1, 2)
    style.log_axis(ax, "x")
    ref.set_xscale("log")
    for a in (ax, ref):
        a.set_xlim(*span)
    fig.canvas.draw()
    for minor in (False, True):
        ticks, ours = ax.get_xticks(minor=minor), ax.get_xticklabels(minor=minor)
        theirs = ref.get_xticklabels(minor=minor)
        assert [bool(t.get_text()) for t in ours] == [bool(t.get_text()) for t in theirs]
        for x, t in zip(ticks, ours, strict=True):
            if t.get_text():
                assert "$" not in t.get_text()
                assert float(t.get_text().replace("\u2212", "-")) == pytest.approx(x, rel=1e-5)
    plt.close(fig)


@pytest.mark.parametrize("target, scale", [(0.01, "log"), (0.001, "log"), (0.05, "linear")])
def test_roc_false_alarm_axis(drawn, tmp_path, target, scale):
    df, s, study = study_run(target)
    figures._roc_figure(figures._plt(), tmp_path / "roc.png", df, s, study)
    fig = drawn["roc.png"]
    for ax in fig.axes:
        assert ax.get_xscale() == scale
    assert any(f"{s['healthy']} healthy" in t for t in texts(fig))


def test_delays_and_families(drawn, tmp_path):
    df, s, _ = study_run(0.01)
    plt = figures._plt()
    figures._delays_figure(plt, tmp_path / "delays.png", df)
    (ax,) = drawn["delays.png"].axes
    assert ax.get_xscale() == "log" and "(s" in ax.get_xlabel()
    widths = np.log10([p.get_x() + p.get_width() for p in ax.patches]) - np.log10(
        [p.get_x() for p in ax.patches]
    )
    assert np.allclose(widths, widths[0])  # log bins: equal widths on the log axis
    assert any("(n=" in t for t in texts(drawn["delays.png"]))
    figures._families_figure(plt, tmp_path / "families.png", s)
    top, bottom = drawn["families.png"].axes[:2]
    assert top.get_yscale() == "linear" and bottom.get_yscale() == "log"
    assert "(s" in bottom.get_ylabel()
    # A fault with fewer than 10 scenarios: hatched, and the legend says what hatching is.
    few = [p for p, v in s["by_fault"].items() if v["n"] < 10]
    if few:
        assert hatched(top)
        assert style.FEW_LABEL in texts(drawn["families.png"])
    # Every bar has its count.
    counts = [t for t in texts(drawn["families.png"]) if "n=" in t]
    assert len(counts) >= len(top.patches)


def test_families_marks_few(drawn, tmp_path):
    df, s, _ = study_run(0.01, n=60, seed=3)  # a handful per fault
    figures._families_figure(figures._plt(), tmp_path / "families.png", s)
    top, bottom = drawn["families.png"].axes[:2]
    assert hatched(top) and hatched(bottom)
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    assert style.FEW_LABEL in legend


def target_summary() -> dict:
    def entry(n, rate, delay, delays):
        return {"n": n, "detection_rate": rate, "median_delay": delay, "delays": delays}

    stuck_s, stuck_a = entry(40, 0.9, 0.007, 36), entry(5, 1.0, 0.03, 5)
    return {
        "by_target": {
            "parameter": entry(60, 0.8, 0.004, 48)
            | {
                "by_mode": {"parameter": entry(60, 0.8, 0.004, 48)},
                "visible": entry(50, 0.95, 0.004, 47) | {"excluded": ["k"]},
            },
            "sensor": entry(48, 0.8, 0.003, 30)
            | {"by_mode": {"stuck": stuck_s, "noise": entry(8, 0.25, 1.4, 2)}},
            "actuator": entry(5, 1.0, 0.03, 5) | {"by_mode": {"stuck": stuck_a}},
        },
        "by_mode": {"stuck": entry(45, 0.91, 0.008, 41)},
    }


def test_targets(drawn, tmp_path):
    figures._targets_figure(figures._plt(), tmp_path / "targets.png", target_summary())
    fig = drawn["targets.png"]
    rate_l, rate_r, delay_l, delay_r = fig.axes
    assert delay_l.get_yscale() == "log" and delay_r.get_yscale() == "log"
    assert rate_l.get_yscale() == "linear"
    ticks = [t.get_text() for t in rate_r.get_xticklabels()]
    assert "sensor\nstuck" in ticks and "actuator\nstuck" in ticks  # not pooled
    left = [t.get_text() for t in rate_l.get_xticklabels()]
    assert "parameter\n(not k)" in left
    # The parameter bar is the visible faults' rate, not the pooled one.
    assert rate_l.patches[0].get_height() == pytest.approx(0.95)
    # Sensor noise (8 scenarios, 2 delays) and the actuator (5): hatched, labelled.
    assert len(hatched(rate_r)) == 2 and len(hatched(delay_r)) == 2
    assert style.FEW_LABEL in texts(fig)


def test_sensitivity_marks_few(drawn, tmp_path):
    df, s, _ = study_run(0.01, n=120, seed=1)
    figures._sensitivity_figure(figures._plt(), tmp_path / "sensitivity.png", s)
    fig = drawn["sensitivity.png"]
    assert any(hatched(ax) for ax in fig.axes)
    assert style.FEW_LABEL in fig._suptitle.get_text()


def fake_run():
    t = np.linspace(0, 10, 1001)
    x = np.stack([np.sin(t), np.cos(t), 1 - np.exp(-t)], axis=1)
    rd = np.where(t > 3.5, t - 3.5, 0.0)
    return types.SimpleNamespace(
        model=MODEL,
        trajectory={"t": t, "R_d": rd, "x_meas": x, "x_H": x * 1.01},
        threshold=1e-3,
        faults=[types.SimpleNamespace(t0=3.5)],
        alarm=3.51,
        detected=True,
        isolated_label=lambda: "b",
    )


def test_scenario_units_greek_alarm():
    fig = figures.plot_scenario(fake_run())
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["R_d (J)", "φ_a (Wb)", "p (kg·m²/s)", "φ_e (Wb)"]
    assert fig.axes[-1].get_xlabel() == "t (s)"
    marker = [ln for ln in fig.axes[0].lines if ln.get_marker() == "v"]
    assert marker and marker[0].get_xdata()[0] == pytest.approx(3.51)
    assert "phi" not in " ".join(texts(fig))
    figures._plt().close(fig)


def fake_detection():
    t = np.linspace(0, 6, 601)
    names = MODEL.state_names
    thr = 6.45e-4
    res = {"t": t, "R_d": np.where(t > 3.5, 20 * (t - 3.5), 1e-5 * np.sin(50 * t))}
    for i, s in enumerate(names):
        res[f"r_{s}"] = np.where(t > 3.5, -300.0 * (i == 1), 1e-5) * 4e-4
        res[f"x_H_{s}"] = np.cos(t + i)
    measured = {"t": t} | {s: np.cos(t + i) for i, s in enumerate(names)}
    est = types.SimpleNamespace(parameter="b", value=1.000002, ci95=(0.999985, 1.000019))
    est.onset = 3.5
    return types.SimpleNamespace(
        residuals=pd.DataFrame(res),
        families={"energy": {"threshold": thr}, "state": {"threshold": dict.fromkeys(names, 4e-4)}},
        measured=measured,
        fitted=None,
        estimate={"b": est},
        alarm=3.501,
        isolated="J|b",
        model="dc_motor",
        units=dict(zip(names, MODEL.state_units(), strict=True)),
    )


def test_detection_ticks_legends_units_interval():
    fig = detection_mod.plot_detection(fake_detection())
    assert "b = 1.000002 (95 %: 0.999985 to 1.000019)" in fig._suptitle.get_text()
    fig.canvas.draw()
    for ax in fig.axes[:2]:  # symlog panels: no two tick labels closer than their height
        assert ax.get_yscale() == "symlog"
        ys = sorted(
            ax.transData.transform((0, v))[1]
            for v in ax.get_yticks()
            if ax.get_ylim()[0] <= v <= ax.get_ylim()[1]
        )
        assert min(np.diff(ys)) > 1.2 * ax.yaxis.get_ticklabels()[0].get_fontsize()
    for ax in fig.axes:  # legends sit outside the axes, clear of the healthy stretch
        leg = ax.get_legend()
        if leg is not None:
            box = leg.get_window_extent()
            assert box.x0 >= ax.get_window_extent().x1
    assert [ax.get_ylabel() for ax in fig.axes[2:]] == ["φ_a (Wb)", "p (kg·m²/s)", "φ_e (Wb)"]
    figures._plt().close(fig)


def test_by_target_isolation_recount():
    """by_target's isolation numbers, per target and mode, against a plain recount; the
    parameters' ``visible`` entry leaves out k, which R_d cannot see."""
    df = family_frame(n=600, seed=5)
    rng = np.random.default_rng(5)
    faulty = df.fault != "none"
    df["target"] = np.where(
        faulty, rng.choice(["parameter", "sensor", "actuator"], len(df)), "none"
    )
    df["mode"] = np.where(faulty, rng.choice(["stuck", "gain"], len(df)), "none")
    s = summarize(df, family_study(), MODEL, jfdi_table())
    ok = (df.status == "ok") & np.isfinite(df.score)
    for target, entry in s["by_target"].items():
        for mode, sub in [(None, entry), *entry["by_mode"].items()]:
            m = ok & faulty & (df.target == target) & ((df["mode"] == mode) if mode else True)
            d = m & df.detected
            assert sub["n"] == m.sum() and sub["detected"] == d.sum()
            assert sub["isolation_accuracy"] == pytest.approx(df.isolation_correct[d].mean())
            assert sub["exact_class_rate"] == pytest.approx(df.isolation_exact[d].mean())
    vis = s["by_target"]["parameter"]["visible"]
    assert vis["excluded"] == ["k"]
    m = ok & faulty & (df.target == "parameter") & (df.fault != "k")
    assert vis["n"] == m.sum() and vis["detection_rate"] == pytest.approx(df.detected[m].mean())


def test_units_from_the_model_file():
    """A storage element's ``unit`` labels its state; undeclared: the SI default of its energy
    variable. A unit is presentation only: the model's digest (results' model_sha256) and
    equality do not change."""
    import tomllib

    import jfdi
    from jfdi._bondgraph.graph import BondGraph
    from jfdi._errors import ModelError
    from jfdi._resources import read_builtin
    from jfdi._study.store import model_digest

    assert jfdi.load_model("three_tank").state_units() == ("flow·s",) * 3
    data = tomllib.loads(read_builtin("jfdi.models", "dc_motor"))
    bare = {**data, "elements": {k: dict(v) for k, v in data["elements"].items()}}
    for spec in bare["elements"].values():
        spec.pop("unit", None)
    with_units, without = BondGraph.from_dict(data), BondGraph.from_dict(bare)
    assert with_units == without
    assert model_digest(with_units.to_model()) == model_digest(without.to_model())
    assert without.to_model().state_units() == ("effort·s",) * 3
    bad = {**bare, "elements": {**bare["elements"], "J": {**bare["elements"]["J"], "unit": 3}}}
    with pytest.raises(ModelError, match="unit"):
        BondGraph.from_dict(bad)


def test_tail_axis_names_the_score_and_its_unit(monkeypatch):
    """tail.png's x axis says what each fit's score measures, with its unit (the summary's
    families.NAME.score; the joint score is a ratio to the thresholds)."""
    from jfdi._report import tail as tail_mod
    from jfdi._stats.tail import fit_tail

    drawn = {}
    monkeypatch.setattr(tail_mod, "_save", lambda fig, path: drawn.setdefault("fig", fig))
    scores = np.random.default_rng(0).standard_normal((1000, 64)).max(axis=1)
    fit = fit_tail(scores, 1e-4)
    record = fit.to_dict() | {
        "target": fit.target,
        "threshold": fit.threshold,
        "threshold_ci95": list(fit.threshold_ci95),
        "scores": list(fit.scores),
    }
    score = "CUSUM of ΔARR_i/s (s: healthy spread)"
    summary = {"study": "s", "families": {"arr": {"score": score}}}
    tail_mod.tail_figure("tail.png", summary, {"tail": {"arr": record, "joint": record}})
    arr, joint = drawn["fig"].axes
    assert arr.get_xlabel() == f"arr score: {score}" and arr.get_yscale() == "log"
    assert "threshold" in joint.get_xlabel()
    import matplotlib.pyplot as plt

    plt.close(drawn["fig"])
