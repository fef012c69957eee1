"""jfdi's ARR isolability (``jfdi table MODEL --json``, key ``arr_classes``) against the
independent faultdiagnosistoolbox reference (``tests/fdt_reference.py``), on the model files
with detectors in ``tests/models``.

Equality is asserted where the toolbox's structural view is exact: where no parameter enters
an MSO only through a product with an unknown that appears nowhere else in it. Of our
elements only a TF/GY modulated by a state can do that (θ·x in both port relations, x in no
other equation of the MSO: θ·x is then one unknown and θ cancels); R, I, C and unmodulated
two-port parameters multiply bond variables or states that also enter junction relations or
a differential constraint. So:

* three_tank_h1h3, three_tank_h2, rlc_sensed, two_mass_sensed: no modulated two-port;
* dc_motor_ie_only: k is in no MSO (undetectable with the armature unmeasured);
* dc_motor_sensed: one MSO (1a and 1m relations, k·φ_e eliminated) lists k where it cancels,
  but k keeps its class (the issue's classes), so the classes are exact there too.

dc_motor_no_ie (ie unmeasured) is the exception: the toolbox keeps k in that MSO, which
separates k from {Le, Re}; analytically k cancels from it and joins them. That test asserts
the toolbox's view and the expected difference.

Until jfdi reads detectors and reports ``arr_classes``, the comparisons skip.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("faultdiagnosistoolbox")

from fdt_reference import fdt_isolability, fdt_mso_classes, fdt_msos, load  # noqa: E402

MODELS = Path(__file__).parent / "models"
EXACT = [
    "dc_motor_sensed",
    "dc_motor_ie_only",
    "three_tank_h1h3",
    "three_tank_h2",
    "rlc_sensed",
    "two_mass_sensed",
]


def jfdi_table(path: Path, capsys) -> dict:
    """``jfdi table PATH --json`` (the console script's entry point, in-process), or a skip
    while jfdi cannot give ``arr_classes`` for a model with detectors."""
    from jfdi._cli import main

    capsys.readouterr()
    status = main(["table", str(path), "--json"])
    out, err = capsys.readouterr()
    if status != 0:
        if "unknown type 'D" in err:
            pytest.skip(f"jfdi does not read detectors yet: {err.strip()}")
        pytest.fail(f"jfdi table {path.name} --json: exit {status}: {err.strip()}")
    data = json.loads(out)
    if "arr_classes" not in data:
        pytest.skip("`jfdi table --json` has no 'arr_classes' key yet")
    return data


def _check_shape(classes):
    assert all(c == sorted(c) for c in classes)
    assert classes == sorted(classes)


@pytest.mark.parametrize("name", EXACT)
def test_arr_classes_match_the_toolbox(name, capsys):
    path = MODELS / f"{name}.toml"
    data = load(path)
    expected = fdt_isolability(data)[2]
    # The toolbox's view is exact here: removing the cancelled parameters changes nothing.
    assert fdt_mso_classes(data, analytic=True) == expected
    got = jfdi_table(path, capsys)["arr_classes"]
    _check_shape(got)
    assert got == expected


NO_IE_TOOLBOX = [["J", "b"], ["La", "Ra"], ["Le", "Re"], ["k"]]
NO_IE_ANALYTIC = [["J", "b"], ["La", "Ra"], ["Le", "Re", "k"]]


def test_dc_motor_no_ie_toolbox_is_structurally_optimistic_about_k(capsys):
    """With ie unmeasured, φ_e is an unknown and k enters only as k·φ_e. The toolbox lists k
    in the MSO that eliminates k·φ_e between the 1a and 1m relations ((Va − Ra·ia −
    La·dia/dt)·ia/ω = b·ω + J·dω/dt, no k left), and so isolates k from Le and Re. The
    two other ARRs need φ_e from the field circuit (Ve − (Re/Le)·φ_e − dφ_e/dt = 0, with
    φ_e = (Va − Ra·ia − La·dia/dt)/(k·ω) or (b·ω + J·dω/dt)/(k·ia)) and keep k, Re and Le
    together: analytically k is one class with Le and Re."""
    path = MODELS / "dc_motor_no_ie.toml"
    data = load(path)
    assert fdt_isolability(data)[2] == NO_IE_TOOLBOX
    (lumped,) = [m for m in fdt_msos(data) if m.cancelled]
    assert lumped.faults == ("J", "La", "Ra", "b", "k")
    assert lumped.analytic == ("J", "La", "Ra", "b")
    assert fdt_mso_classes(data, analytic=True) == NO_IE_ANALYTIC
    got = jfdi_table(path, capsys)["arr_classes"]
    _check_shape(got)
    assert got == NO_IE_ANALYTIC, "expected k in one class with Le and Re (k cancels from (1a, 1m))"
    assert got != NO_IE_TOOLBOX
