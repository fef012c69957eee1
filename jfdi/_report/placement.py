"""The placement figure: each ranked sensor set's cost against its detection rate (with its
95 % interval) and its median delay (log axis), the Pareto front marked and labelled."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plotting import _plt, _save
from .style import FEW_LABEL, few, log_delay_axis


def _spread(costs) -> np.ndarray:
    """x positions: sets of equal cost side by side around their cost."""
    x = np.asarray(costs, float)
    out = x.copy()
    for c in np.unique(x):
        idx = np.flatnonzero(x == c)
        out[idx] = c + 0.12 * (np.arange(idx.size) - (idx.size - 1) / 2)
    return out


def placement_figure(path, placement: dict) -> Path:
    """Write ``figures/placement.png`` from placement.json's ``ranking``."""
    plt = _plt()
    ranking = placement["ranking"]
    x = _spread([e["cost"] for e in ranking])
    fig, (ax_d, ax_t) = plt.subplots(1, 2, figsize=(11.5, 4.4))
    delays = [e["delay"]["median"] for e in ranking]
    log_delay_axis(ax_t, delays, label="median detection delay (s)")
    for xi, e in zip(x, ranking, strict=True):
        front = e["pareto"]
        style = dict(
            marker="o",
            ms=9 if front else 7,
            color="C3" if front else "0.55",
            mfc="C3" if front else "white",
            zorder=3,
        )
        label = f"#{e['rank']} " + ("+".join(e["sensors"]) or "(installed only)")
        lo, hi = e["detection_ci95"] or (e["detection_rate"], e["detection_rate"])
        rate = e["detection_rate"] or 0.0
        ax_d.errorbar([xi], [rate], yerr=[[rate - lo], [hi - rate]], capsize=3, **style)
        ax_d.annotate(label, (xi, rate), xytext=(6, 4), textcoords="offset points", fontsize=7)
        d = e["delay"]["median"]
        if d is not None and d > 0:
            ax_t.plot([xi], [d], **style)
            n = e["delay"]["n"]
            text = label + (f" (n={n}, {FEW_LABEL})" if few(n) else f" (n={n})")
            ax_t.annotate(text, (xi, d), xytext=(6, 4), textcoords="offset points", fontsize=7)
    order = np.argsort(x)
    front = [i for i in order if ranking[i]["pareto"]]
    ax_d.plot(x[front], [ranking[i]["detection_rate"] or 0 for i in front], "--", color="C3")
    timed = [i for i in front if (delays[i] or 0) > 0]
    ax_t.plot(x[timed], [delays[i] for i in timed], "--", color="C3", label="Pareto front")
    n = ranking[0].get("faulty")
    ax_d.set_ylim(-0.03, 1.08)
    ax_d.set_ylabel("detection rate" + (f" (n={n} faulty runs per set)" if n else ""))
    for ax in (ax_d, ax_t):
        ax.set_xlabel("sensor cost (installed sensors: 0)")
        ax.grid(alpha=0.3)
    ax_t.plot([], [], "o", color="0.55", mfc="white", label="dominated")
    ax_t.legend(fontsize=7, loc="upper right")
    target = placement.get("target_false_alarm")
    fig.suptitle(
        f"{placement['model']}: which sensors, for what cost, how fast"
        + (f" (each set calibrated to {target:g} false alarms)" if target else ""),
        fontsize=10,
    )
    ax_d.set_title("a) detection rate (95 % interval)", fontsize=9, loc="left")
    ax_t.set_title("b) median delay of the detected faults", fontsize=9, loc="left")
    path = Path(path)
    _save(fig, path)
    return path
