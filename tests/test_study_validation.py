"""Study checks that run before DIR is created, and study-level source overrides."""

import os

import pytest

import jfdi

BASE = dict(
    name="v",
    model="dc_motor",
    t_end=1.0,
    dt=0.01,
    max_step=0.01,
    scenarios=16,
    chunk=16,
    detector={"calibration": 16},
)


@pytest.mark.parametrize(
    "change",
    [
        {"seed": -1},
        {"chunk": -16},
        {"dt": 0.003},  # 1.0 is no whole number of 0.003
        {"faults": {"drift_duration": [0.0, 0.0]}},
        {"faults": {"count": 2}},
        {"detector": {"isolation_quantile": 1.5}},
        {"detector": {"bias_correction": "false"}},
        {"examples": ["zz=1@0.5"]},
        {"examples": ["b=1@5"]},
        {"uncertainty": {"relative": 0.3, "distribution": "normal"}},
        {"faults": {"magnitude": [-1.0]}},
    ],
)
def test_bad_study_is_refused_before_dir(tmp_path, change):
    with pytest.raises(jfdi.JfdiInputError):
        study = jfdi.Study.from_dict(dict(BASE, **change), source="s.toml")
        jfdi.run_study(study, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_a_folder_named_like_a_builtin_is_not_a_study(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    os.mkdir("paper_dc_motor")
    assert jfdi.load_study("paper_dc_motor").name == "paper_dc_motor"
    os.mkdir("rlc")
    assert jfdi.load_model("rlc").name == "rlc"


def test_out_is_an_existing_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(jfdi.JfdiInputError, match="not a folder"):
        jfdi.run_study(jfdi.Study.from_dict(BASE), f, progress=False)


def test_source_override_changes_the_plant(tmp_path):
    runs = {}
    for va in (12.0, 6.0):
        study = jfdi.Study.from_dict(dict(BASE, sources={"Va": va}))
        assert dict(study.sources) == {"Va": va}
        jfdi.run_study(study, tmp_path / f"va{va}", progress=False, log=lambda *a: None)
        runs[va] = jfdi.load_results(tmp_path / f"va{va}")
    # Supplied power scales with the armature voltage (≈ Va²): lower with Va = 6.
    assert runs[6.0]["energy_in"].mean() < 0.5 * runs[12.0]["energy_in"].mean()
    # The resolved study keeps the override.
    again = jfdi.load_study(tmp_path / "va6.0" / "study.toml")
    assert dict(again.sources) == {"Va": 6.0}


@pytest.mark.parametrize("bad", [{"Vx": 1.0}, {"Va": "high"}, {"Va": float("inf")}])
def test_bad_source_override(tmp_path, bad):
    with pytest.raises(jfdi.JfdiInputError):
        study = jfdi.Study.from_dict(dict(BASE, sources=bad), source="s.toml")
        jfdi.run_study(study, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
