"""Every notebook runs top to bottom (small sizes; figures into a temporary folder)."""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("JFDI_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("JFDI_NOTEBOOK_OUT", str(tmp_path))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    assert list(tmp_path.glob("*.png")), "the notebook saved no figure"
    if path.stem == "paper_figures":
        assert (tmp_path / "fig6.png").stat().st_size > 0
        assert (tmp_path / "table1.png").stat().st_size > 0
