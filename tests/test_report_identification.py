"""The identification figure (jfdi._report.identification): sizes recovered from the
scenarios.parquet columns alone (against hand-computed values), one panel pair per faulted
parameter with n and coverage in its title, the PNG written; no identified rows."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from jfdi._report.identification import _columns, identification_figure


def _frame():
    rng = np.random.default_rng(0)
    rows = []
    for fault, plant, n in (("b", 0.5, 30), ("Re", 10.0, 20)):
        m = rng.choice([-0.4, -0.2, 0.3, 0.5], n)
        true = plant * (1 + m)
        sd = 1e-3 * plant * np.ones(n)
        est = true + sd * rng.normal(size=n) * 1.5
        rows.append(
            pd.DataFrame(
                {
                    "fault": fault,
                    "magnitude": m,
                    "estimate_value": est,
                    "estimate_sd": sd,
                    "estimate_rel_error": (est - true) / (true - plant),
                    "estimate_ok": np.abs(est - true) <= 1.96 * sd,
                }
            )
        )
    healthy = pd.DataFrame(
        {
            "fault": ["none"] * 3,
            "magnitude": 0.0,
            "estimate_value": np.nan,
            "estimate_sd": np.nan,
            "estimate_rel_error": np.nan,
            "estimate_ok": False,
        }
    )
    return pd.concat([*rows, healthy], ignore_index=True)


def test_columns_recover_the_sizes():
    frame = _frame()
    c = _columns(frame)
    assert list(c) == ["Re", "b"]  # the healthy rows have no estimate
    b = frame[frame.fault == "b"]
    np.testing.assert_allclose(c["b"]["true"], 100 * b.magnitude)
    np.testing.assert_allclose(c["b"]["estimate"], 100 * (b.estimate_value / 0.5 - 1), rtol=1e-9)
    np.testing.assert_allclose(c["b"]["half"], 100 * 1.959963984540054 * 1e-3, rtol=1e-9)
    np.testing.assert_allclose(c["b"]["error"], 100 * b.estimate_rel_error)


def test_figure(tmp_path):
    frame = _frame()
    fig = identification_figure(frame)
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    for fault in ("b", "Re"):
        g = frame[frame.fault == fault]
        want = f"{fault}: n = {len(g)}, coverage {100 * g.estimate_ok.mean():.1f} %"
        assert want in titles
    assert sum("|error| median" in t for t in titles) == 2
    path = tmp_path / "identification.png"
    assert identification_figure(frame, path) is None
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_figure_without_estimates(tmp_path):
    frame = _frame()
    frame["estimate_value"] = np.nan
    path = tmp_path / "none.png"
    identification_figure(frame, path)
    assert path.stat().st_size > 0


@pytest.mark.parametrize("k", [5])
def test_many_parameters_wrap(k):
    frame = _frame()
    parts = [frame[frame.fault == "b"].assign(fault=f"p{i}") for i in range(k)]
    fig = identification_figure(pd.concat(parts, ignore_index=True))
    assert sum("coverage" in ax.get_title() for ax in fig.axes) == k
