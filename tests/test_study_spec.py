"""The study spec's resolution (jfdi._study.spec): a built-in name is not shadowed by a folder
of that name, and a study-level source override changes the plant and survives in the
resolved study.

Reference: the supplied energy, which scales with the armature voltage squared.
"""

from __future__ import annotations

import os

from helpers import SMALL_STUDY

import jfdi


def test_a_folder_named_like_a_builtin_is_not_a_study(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    os.mkdir("paper_dc_motor")
    assert jfdi.load_study("paper_dc_motor").name == "paper_dc_motor"
    os.mkdir("rlc")
    assert jfdi.load_model("rlc").name == "rlc"


def test_source_override_changes_the_plant(tmp_path):
    runs = {}
    for va in (12.0, 6.0):
        study = jfdi.Study.from_dict(dict(SMALL_STUDY, sources={"Va": va}))
        assert dict(study.sources) == {"Va": va}
        jfdi.run_study(study, tmp_path / f"va{va}", progress=False, log=lambda *a: None)
        runs[va] = jfdi.load_results(tmp_path / f"va{va}")
    # Supplied power scales with the armature voltage (≈ Va²): lower with Va = 6.
    assert runs[6.0]["energy_in"].mean() < 0.5 * runs[12.0]["energy_in"].mean()
    # The resolved study keeps the override.
    again = jfdi.load_study(tmp_path / "va6.0" / "study.toml")
    assert dict(again.sources) == {"Va": 6.0}
