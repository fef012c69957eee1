"""Simultaneous faults (``[faults] count``; jfdi._detect.isolation's union rule, jfdi._study's
generation, kernel slots, store and summary, ``jfdi simulate`` with several ``--fault``).

References: the DC motor's Table I (``jfdi table dc_motor``), written out here by hand —
Ra → {φ_a}; La, J, k → {φ_a, p}; b → {p}; Re, Le → {φ_e} — and the expected pattern of
several faults derived from it by hand as the union of their rows; the study's own
parquet recounted for its summary; the refusals' one-line errors.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi import _cli
from jfdi._bondgraph.signatures import isolation_table
from jfdi._detect.isolation import UNKNOWN, Isolator
from jfdi._study.generate import generate_scenarios

# Table I by hand (states phi_a, p, phi_e).
TABLE_I = {
    "Ra": {"phi_a"},
    "La": {"phi_a", "p"},
    "J": {"phi_a", "p"},
    "k": {"phi_a", "p"},
    "b": {"p"},
    "Re": {"phi_e"},
    "Le": {"phi_e"},
}
# Expected patterns of two faults, by hand: the union of the two rows above.
PAIRS = {
    ("Ra", "b"): {"phi_a", "p"},
    ("Re", "b"): {"phi_e", "p"},
    ("Ra", "Re"): {"phi_a", "phi_e"},
    ("Le", "b"): {"phi_e", "p"},
    ("J", "Re"): {"phi_a", "p", "phi_e"},
    ("La", "J"): {"phi_a", "p"},
}


@pytest.fixture(scope="module")
def motor():
    return jfdi.load_model("dc_motor")


def _pattern_values(model, states: set) -> np.ndarray:
    """max|r_i| as (state, 1): 1 on ``states``, 0 elsewhere (thresholds 0.5)."""
    return np.asarray([[1.0 if s in states else 0.0] for s in model.state_names])


def test_union_rule_against_table_one(motor):
    table = isolation_table(motor)
    assert {p: set(table.signatures[p]) for p in table.parameters} == TABLE_I
    iso = Isolator.of(table, motor.parameter_names).up_to(2)
    member = {p: i for i, c in enumerate(iso.classes) for p in c}
    states = list(motor.state_names)
    for (a, b), want in PAIRS.items():
        h = tuple(sorted({member[a], member[b]}))
        sig = iso.hypothesis_signatures[iso.hypotheses.index(h)]
        assert {s for s, on in zip(states, sig, strict=True) if on} == want, (a, b)

    def decide(states_on, isolator=iso):
        thr = np.full(len(states), 0.5)
        cls = isolator.classify(_pattern_values(motor, states_on), thr)
        return str(isolator.label(cls)[0])

    assert decide({"phi_e", "p"}) == "Le|Re+b"
    assert decide({"phi_a", "phi_e"}) == "Le|Re+Ra"
    assert decide({"phi_a", "p", "phi_e"}) == "J|La|k+Le|Re"
    # One fault explains {phi_a, p} (J, La or k): the fewest faults that explain a pattern.
    assert decide({"phi_a", "p"}) == "J|La|k"
    assert decide({"p"}) == "b"
    assert decide(set()) == "unknown"
    # The single-fault decision is unchanged: a pattern no one class has is unknown.
    single = Isolator.of(table, motor.parameter_names)
    assert decide({"phi_e", "p"}, single) == "unknown"
    assert single.hypotheses == tuple((i,) for i in range(len(single.classes)))
    # Accuracy vs exact: the isolated classes hold every true one / are the true ones.
    hyp = {lab: i for i, lab in enumerate(iso.hypothesis_labels)}
    true = iso.true_hypothesis([[member["Re"], member["Ra"]], [member["b"], -2]])
    assert list(iso.label(true)) == ["Le|Re+b", "Ra"]
    got = np.asarray([hyp["Le|Re+b"], hyp["Le|Re+Ra"]])
    assert list(iso.covers(got, true)) == [True, True]
    assert list(got == true) == [True, False]
    assert not iso.covers(np.asarray([UNKNOWN]), true[:1])[0]


def test_simulate_follows_the_union_rule(motor, capsys, tmp_path):
    # Noise-free, the patterns are the hand-derived unions; the isolated classes follow.
    runs = {
        pair: jfdi.run_single(
            motor,
            [
                jfdi.FaultSpec(pair[0], 3.0 * float(motor.params[pair[0]]), t0=0.5),
                jfdi.FaultSpec(pair[1], 3.0 * float(motor.params[pair[1]]), t0=0.7),
            ],
            t_end=2.0,
            dt=0.01,
        )
        for pair in (("Ra", "b"), ("Re", "b"), ("Ra", "Re"))
    }
    for pair, run in runs.items():
        assert run.detected and run.pattern == PAIRS[pair], pair
    assert runs["Re", "b"].isolated_classes == (frozenset({"Le", "Re"}), frozenset({"b"}))
    assert runs["Re", "b"].isolated == {"Le", "Re", "b"}
    assert runs["Ra", "Re"].isolated_label() == "Le|Re+Ra"
    assert runs["Ra", "b"].isolated_label() == "J|La|k"  # one fault explains {phi_a, p}
    argv = ["simulate", "dc_motor", "--t-end", "2", "--dt", "0.01", "--fault", "Re=30@0.5"]
    argv += ["--fault", "b=1.5@0.7", "--out", str(tmp_path / "run.csv")]
    assert _cli.main(argv) == 0
    assert "isolated classes: {Le, Re} + {b}" in capsys.readouterr().out


def test_generation_draws_distinct_targets_by_onset(motor):
    study = jfdi.Study(name="m", model="dc_motor", t_end=1.0, dt=0.01, scenarios=3000, count=[1, 2])
    t = generate_scenarios(study, motor)
    k = t.count
    assert set(np.unique(k)) == {0, 1, 2} and t.extra.shape == (1, 3000)
    assert abs((k == 2).sum() / (k > 0).sum() - 0.5) < 0.05
    f1, f2 = t.fault(0), t.fault(1)
    two = k == 2
    assert np.all(f1["param"][two] != f2["param"][two])
    assert np.all(f1["onset"][two] <= f2["onset"][two])
    assert np.all(f2["param"][~two] == -1) and np.all(np.isnan(f2["onset"][~two]))
    # Every ordered pair of distinct parameters is drawn (7 × 6 of them).
    assert len({(a, b) for a, b in zip(f1["param"][two], f2["param"][two], strict=True)}) == 42
    # One-fault scenarios are drawn as a study without the key draws them.
    base = generate_scenarios(study.replace(count=1), motor)
    one = k == 1
    for f in ("param", "kind", "magnitude", "onset"):
        assert np.array_equal(getattr(base, f)[one], getattr(t, f)[one])
    assert np.array_equal(base.healthy, t.healthy)
    # Channel targets: distinct (kind, name) for three faults of every kind.
    sensed = jfdi.load_model("dc_motor_sensed")
    s3 = jfdi.Study(
        name="s",
        model="dc_motor_sensed",
        t_end=1.0,
        dt=0.01,
        scenarios=600,
        count=3,
        targets=("parameters", "sensors", "actuators"),
    )
    t3 = generate_scenarios(s3, sensed)
    assert np.all(t3.count[~t3.healthy] == 3)
    keys = [
        np.where(f["target"] == 0, f["param"], 100 * f["target"] + f["channel"])
        for f in (t3.fault(j) for j in range(3))
    ]
    faulty = ~t3.healthy
    for a in range(3):
        for b in range(a):
            assert np.all(keys[a][faulty] != keys[b][faulty])


@pytest.fixture(scope="module")
def multi_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("multi") / "out"
    study = jfdi.Study(
        name="multi",
        model="dc_motor",
        t_end=2.0,
        dt=0.01,
        max_step=0.01,
        scenarios=160,
        seed=5,
        chunk=64,
        magnitude=(-0.5, 0.5, 1.0),
        calibration=32,
        count=[1, 2],
    )
    summary = jfdi.run_study(study, out, progress=False, log=lambda *a: None)
    return out, summary


def test_study_with_two_faults(multi_run, motor):
    out, summary = multi_run
    df = pd.read_parquet(out / "scenarios.parquet")
    pinned = ["scenario", "fault", "kind", "magnitude", "onset", "noise", "score", "detected"]
    assert list(df.columns[: len(pinned)]) == pinned
    for c in ("fault_2", "onset_2", "kind_2", "magnitude_2", "drift_end_2", "target_2", "mode_2"):
        assert c in df.columns
    two = df["fault"].str.contains("+", regex=False)
    assert 20 < two.sum() < 70
    parts = df.loc[two, "fault"].str.split("+")
    assert all(len(p) == 2 and p[0] != p[1] for p in parts)
    assert list(parts.str[1]) == list(df.loc[two, "fault_2"])
    assert (df.loc[two, "onset"] <= df.loc[two, "onset_2"]).all()
    assert (df.loc[~two, "fault_2"] == "none").all() and df.loc[~two, "onset_2"].isna().all()
    # The true class: the set of the targets' classes (Table I's classes, by hand).
    cls = {"Ra": "Ra", "b": "b", "Re": "Le|Re", "Le": "Le|Re", "La": "J|La|k"}
    cls |= {"J": "J|La|k", "k": "J|La|k"}
    order = ["J|La|k", "Le|Re", "Ra", "b"]
    for fault, true in zip(df.loc[two, "fault"], df.loc[two, "true_class"], strict=True):
        want = sorted({cls[p] for p in fault.split("+")}, key=order.index)
        assert true == "+".join(want)
    # Exact implies correct; the delay runs from the first onset.
    assert not (df["isolation_exact"] & ~df["isolation_correct"]).any()
    det = df["detected"] & ~df["early_alarm"] & (df["fault"] != "none")
    assert np.allclose(df.loc[det, "delay"], df.loc[det, "alarm"] - df.loc[det, "onset"])
    # by_count recounted from the parquet.
    s = json.loads((out / "summary.json").read_text())
    assert set(s["by_count"]) == {"1", "2"}
    faulty = (df["fault"] != "none") & (df["status"] == "ok")
    for k, m in (("1", faulty & ~two), ("2", faulty & two)):
        got = s["by_count"][k]
        assert got["n"] == m.sum()
        assert got["detection_rate"] == pytest.approx(df.loc[m, "detected"].mean())
        d = m & df["detected"]
        assert got["isolation_accuracy"] == pytest.approx(df.loc[d, "isolation_correct"].mean())
        assert got["exact_class_rate"] == pytest.approx(df.loc[d, "isolation_exact"].mean())
    assert sum(v["n"] for v in s["by_count"].values()) == s["faulty"]
    assert "2 faults" in s["by_fault"] and "2 faults" in s["confusion_by_parameter"]["rows"]
    labels = s["confusion"]["labels"]
    assert labels[:4] == order and labels[-2:] == ["unknown", "none"]
    assert np.asarray(s["confusion"]["matrix"]).sum() == (df["status"] == "ok").sum()
    assert (out / "figures" / "confusion.png").stat().st_size > 0
    assert summary["by_count"]["2"]["n"] == s["by_count"]["2"]["n"]
    # The resolved study keeps the key; it reads back as the same study.
    resolved = jfdi.Study.from_file(out / "study.toml")
    assert resolved.count == ((1, 0.5), (2, 0.5))


def test_grouped_confusion_figure():
    from jfdi._report.figures import _grouped_confusion

    labels = ["A", "B", "A+B", "unknown", "none"]
    mat = [[5, 0, 1, 0, 0], [0, 4, 0, 0, 0], [2, 0, 3, 1, 0], [0] * 5, [0, 0, 0, 0, 9]]
    merged, rows, cols = _grouped_confusion({"labels": labels, "matrix": mat})
    assert cols == ["A", "B", "2 classes", "unknown", "none"]
    assert rows[2] == "2 classes (exact 3/6)"
    assert merged[2].tolist() == [2, 0, 3, 1, 0]
    same, r, c = _grouped_confusion({"labels": ["A", "unknown", "none"], "matrix": np.eye(3)})
    assert r == c == ["A", "unknown", "none"]


def test_default_study_has_no_new_columns_nor_key(tmp_path):
    study = jfdi.Study(name="d", model="dc_motor", t_end=1.0, dt=0.01)
    assert "count" not in study.to_dict()["faults"]
    assert study.replace(count=1).to_dict() == study.to_dict()
    assert generate_scenarios(
        study.replace(scenarios=50), jfdi.load_model("dc_motor")
    ).extra.shape == (
        0,
        50,
    )


BAD_COUNTS = {
    "0": "must be positive (got 0)",
    "-1": "must be positive (got -1)",
    "true": "must be a count, a non-empty list of counts or a table count = probability",
    "[]": "must be a count, a non-empty list of counts or a table count = probability",
    "[1, true]": "item 2: must be an integer (got True)",
    "[1, 1]": "lists 1 twice",
    "1.5": "(got 1.5)",
    "9": "must be at most 4 (got 9)",
    "{ 1 = 0.5, 2 = 0.4 }": "probabilities must sum to 1 (got 0.9)",
    "{ 1 = 0.0, 2 = 1.0 }": "probability of 1 must be positive",
    "{ one = 1.0 }": "count must be an integer (got 'one')",
}


@pytest.mark.parametrize("value", sorted(BAD_COUNTS))
def test_bad_counts_are_one_line_errors(value, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(
        f'name = "b"\nmodel = "dc_motor"\nt_end = 1.0\ndt = 0.01\n[faults]\ncount = {value}\n'
    )
    out = tmp_path / "out"
    assert _cli.main(["run", str(path), "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"jfdi: error: {path}: [faults] count: ")
    assert BAD_COUNTS[value] in line
    assert not out.exists()


def test_more_faults_than_targets_refused(tmp_path, capsys):
    path = tmp_path / "few.toml"
    text = 'name = "f"\nmodel = "dc_motor"\nt_end = 1.0\ndt = 0.01\n[faults]\n'
    path.write_text(text + 'parameters = ["Ra", "b"]\ncount = [1, 3]\n')
    out = tmp_path / "out"
    assert _cli.main(["run", str(path), "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"jfdi: error: {path}: [faults] count: 3 simultaneous faults")
    assert "draws from 2" in line and not out.exists()
    path.write_text(text + "count = 2\n[identify]\nenabled = true\n")
    assert _cli.main(["run", str(path), "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "[identify] enabled: identification fits one fault" in line and not out.exists()
