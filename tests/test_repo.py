"""The repository's own promises: README's test command is what CI runs; its performance table
names the script that reproduces it and points to the performance notes; studies/ mirrors the
built-in studies; the public API is importable and lazy."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    (cmd,) = re.findall(r"^TEST_COMMAND='(.+)'$", ci, flags=re.M)
    assert cmd in (ROOT / "README.md").read_text()
    assert "pytest" in cmd


def test_readme_performance_points_to_the_benchmarks():
    readme = (ROOT / "README.md").read_text()
    assert "python benchmarks/run.py" in readme and (ROOT / "benchmarks" / "run.py").is_file()
    assert "(benchmarks/README.md)" in readme and (ROOT / "benchmarks" / "README.md").is_file()


def test_studies_folder_mirrors_builtins():
    import jfdi

    files = sorted(p.stem for p in (ROOT / "studies").glob("*.toml"))
    assert files == jfdi.builtin_studies()
    for name in files:
        jfdi.load_study(ROOT / "studies" / f"{name}.toml")


def test_public_api_resolves():
    import jfdi

    for name in jfdi.__all__:
        assert getattr(jfdi, name) is not None


def test_help_does_not_import_jax():
    code = (
        "import sys, jfdi._cli as c\n"
        "try:\n    c.main(['--help'])\nexcept SystemExit:\n    pass\n"
        "assert 'jax' not in sys.modules, 'jax imported by --help'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_the_registry_and_status_codes_do_not_import_jax():
    # Read by the reports and the summary of results on disk: JAX-free, as --help is.
    code = (
        "import sys, jfdi._registry, jfdi._simulate.status\n"
        "assert 'jax' not in sys.modules, 'jax imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_a_run_without_detectors_does_not_import_sympy():
    # sympy (≈ 0.6 s of start-up) is for the derivations: a study of a model without
    # detectors loads, simulates and reports without it.
    code = (
        "import sys, jfdi\n"
        "import jfdi._study.run, jfdi._report.figures, jfdi._cli.main\n"
        "jfdi.load_model('dc_motor'); jfdi.load_study('paper_dc_motor')\n"
        "assert 'sympy' not in sys.modules, 'sympy imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
