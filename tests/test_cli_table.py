"""``jfdi table`` (jfdi._cli): the isolation table as JSON and as text, for a built-in name and
for a model file, and every bad model file refused with exit 2 and one line on stderr.

References: the paper's Table I (the JSON written out in full), the in-process
``IsolationTable.to_json``, and the expected error words per bad case (``helpers.BAD_MODELS``).
"""

from __future__ import annotations

import concurrent.futures
import json

import pytest
from helpers import BAD_MODELS, bond_graph_data, run_cli, to_toml

import jfdi


def test_cli_table_json():
    r = run_cli("table", "dc_motor", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert set(data) == {"model", "states", "parameters", "signatures", "classes"}
    assert data["model"] == "dc_motor"
    assert data["states"] == sorted(data["states"]) == ["p", "phi_a", "phi_e"]
    assert data["parameters"] == sorted(data["parameters"])
    assert set(data["parameters"]) == {"Ra", "La", "k", "J", "b", "Re", "Le"}
    assert list(data["signatures"]) == sorted(data["signatures"])
    assert data["signatures"] == {
        "J": ["p", "phi_a"],
        "La": ["p", "phi_a"],
        "Le": ["phi_e"],
        "Ra": ["phi_a"],
        "Re": ["phi_e"],
        "b": ["p"],
        "k": ["p", "phi_a"],
    }
    assert all(c == sorted(c) for c in data["classes"])
    assert data["classes"] == sorted(data["classes"])
    assert data["classes"] == [["J", "La", "k"], ["Le", "Re"], ["Ra"], ["b"]]
    # The in-process JSON is the same.
    table = jfdi.isolation_table(jfdi.load_model("dc_motor"))
    assert table.to_json() == data


def test_cli_table_human(capsys):
    from jfdi._cli import main

    assert main(["table", "dc_motor"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split(None, 1)[1] for line in out.splitlines()[3:10]}
    assert rows["Ra"] == "phi_a"
    assert rows["Le"] == "phi_e"
    assert set(rows["k"].split(", ")) == {"p", "phi_a"}
    assert "{J, La, k}" in out and "{Le, Re}" in out


def test_cli_table_file(tmp_path, capsys):
    """A model file path gives the same table as the built-in name."""
    from jfdi._cli import main

    path = tmp_path / "motor.toml"
    path.write_text(to_toml(bond_graph_data(jfdi.load_bond_graph("dc_motor"))), "utf-8")
    assert main(["table", str(path), "--json"]) == 0
    from_file = json.loads(capsys.readouterr().out)
    assert main(["table", "dc_motor", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == from_file


# -- bad model files ---------------------------------------------------------------------------


def _write_case(tmp_path, name):
    content = BAD_MODELS[name][0]
    path = tmp_path / f"{name}.toml"
    if content is not None:
        path.write_text(content if isinstance(content, str) else to_toml(content), "utf-8")
    return path


def _check_error_output(case, path, code, out, err):
    _, element, words = BAD_MODELS[case]
    assert code == 2, (out, err)
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    (line,) = lines
    assert line.startswith("jfdi: error: ")
    assert str(path) in line
    if element is not None:
        assert repr(element) in line, line
    for w in words:
        assert w in line, line
    assert out == ""


@pytest.mark.parametrize("case", list(BAD_MODELS))
def test_bad_input_cli(case, tmp_path, capsys):
    """``jfdi table FILE`` through the CLI's entry point, in process (fast)."""
    from jfdi._cli import main

    path = _write_case(tmp_path, case)
    code = main(["table", str(path)])
    captured = capsys.readouterr()
    _check_error_output(case, path, code, captured.out, captured.err)


# Each subprocess pays for importing JAX (~1.3 s of CPU): a representative few, in parallel.
SUBPROCESS_CASES = ["malformed_toml", "derivative_causality", "missing_file"]


def test_bad_input_cli_subprocess(tmp_path):
    """The real ``jfdi`` process: exit status 2, one line on stderr, no traceback."""
    paths = {case: _write_case(tmp_path, case) for case in SUBPROCESS_CASES}
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        futures = {c: pool.submit(run_cli, "table", str(p)) for c, p in paths.items()}
        results = {c: f.result() for c, f in futures.items()}
    for case, r in results.items():
        _check_error_output(case, paths[case], r.returncode, r.stdout, r.stderr)
