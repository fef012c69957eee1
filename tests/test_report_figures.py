"""The report's figures (jfdi/_report/figures.py): user text in titles is text, not mathtext;
the figure set of a study run (synthetic frames with 1 to 3 residual families:
test_report_families.py)."""

import jfdi


def test_study_name_with_mathtext_characters(tmp_path):
    # A study name is free text; matplotlib's mathtext parser used to raise on "$...^$".
    study = jfdi.load_study("paper_dc_motor").replace(
        name="a$b^$ 50 %_x",
        scenarios=4,
        calibration=2,
        t_end=0.05,
        dt=0.001,
        onset=(0.01, 0.04),
        drift_duration=(0.005, 0.01),
        examples=(),
        window=0.01,
    )
    summary = jfdi.run_study(study, tmp_path / "out", progress=False, log=lambda *a: None)
    assert summary["scenarios"] == 4
    figures = tmp_path / "out" / "figures"
    assert (figures / "roc.png").stat().st_size > 0
    # families.png compares the residual families the results hold (none: not drawn).
    assert (figures / "families.png").exists() == bool(summary["families"])
