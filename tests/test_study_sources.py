"""Study-level source overrides ([sources] in a study file)."""

import pytest

import jfdi

BASE = dict(
    name="src",
    model="dc_motor",
    t_end=1.0,
    dt=0.01,
    max_step=0.01,
    scenarios=16,
    chunk=16,
    detector={"calibration": 16},
)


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
