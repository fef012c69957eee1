"""Every notebook runs top to bottom (small sizes; figures into a temporary folder), and every
stored notebook carries its outputs: each code cell that prints, displays or ends in an
expression has an output, figures shown are stored as images, and none holds an error."""

import ast
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
SHOWS = {"print", "display", "show"}  # show: plt.show, or a notebook's own helper
# Calls whose value a cell shows when it ends in one (other calls, e.g. a mkdir, return None).
VALUE_CALLS = {"round", "head", "tail", "crosstab", "DataFrame", "Image", "describe"}


def _name(call: ast.Call) -> str:
    f = call.func
    return f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")


def _calls(tree, skip_defs: bool):
    """The calls in ``tree`` (outside function bodies with ``skip_defs``)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if skip_defs and isinstance(node, ast.FunctionDef | ast.Lambda):
            continue
        if isinstance(node, ast.Call):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def printing_functions(nb) -> set[str]:
    """The functions a notebook defines that print or display."""
    out = set()
    for cell in nb.cells:
        if cell.cell_type == "code":
            for node in ast.walk(ast.parse(cell.source)):
                if isinstance(node, ast.FunctionDef):
                    if any(_name(c) in SHOWS for c in _calls(node, False)):
                        out.add(node.name)
    return out


def produces_output(source: str, printing=frozenset()) -> bool:
    """Whether a code cell prints or displays (outside its function definitions), or ends in
    an expression with a value."""
    tree = ast.parse(source)
    if any(_name(c) in SHOWS | set(printing) for c in _calls(tree, True)):
        return True
    body = tree.body
    if not body or not isinstance(body[-1], ast.Expr) or source.rstrip().endswith(";"):
        return False
    value = body[-1].value
    return not isinstance(value, ast.Call) or _name(value) in VALUE_CALLS


def shows_figure(source: str) -> bool:
    """Whether a code cell shows a figure: plt.show(), a notebook's show(fig, name), or an
    Image (displayed, or the cell's value)."""
    return any(_name(c) in ("show", "Image") for c in _calls(ast.parse(source), True))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_stored_with_outputs(path):
    nb = nbformat.read(path, as_version=4)
    printing = printing_functions(nb)
    first = nb.cells[0]
    # The claim up front: a title and at least a paragraph under it (ours open "**Claim.**").
    title, _, text = first.source.partition("\n")
    assert first.cell_type == "markdown" and title.startswith("# ") and text.strip(), "no claim"
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "markdown":
            assert not any(ln.startswith("# #") for ln in cell.source.splitlines()), i
            continue
        outputs = cell.get("outputs", [])
        assert not [o for o in outputs if o.output_type == "error"], f"cell {i}: an error"
        assert not [o for o in outputs if "Traceback" in o.get("text", "")], f"cell {i}"
        if produces_output(cell.source, printing):
            assert outputs, f"cell {i} has no stored output"
        if shows_figure(cell.source):
            images = [o for o in outputs if "image/png" in o.get("data", {})]
            assert images, f"cell {i}: its figure is not stored inline"
    last = [c for c in nb.cells if c.cell_type == "code"][-1]
    assert last.get("outputs"), "the last code cell (the numbers measured) has no output"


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
