"""The placement figure: each ranked sensor set's cost against its detection rate (with its
95 % interval) and its median delay (log axis), the Pareto front marked and labelled."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plotting import _plt, _save
from .style import FEW_LABEL, few, log_delay_axis


def _spread(costs) -> np.ndarray:
    """x positions: sets of equal cost side by side around their cost, within ±0.3 of the
    smallest gap between costs (1 where all are equal)."""
    x = np.asarray(costs, float)
    levels = np.unique(x)
    gap = float(np.min(np.diff(levels))) if levels.size > 1 else 1.0
    out = x.copy()
    for c in levels:
        idx = np.flatnonzero(x == c)
        step = 0.6 * gap / max(idx.size, 2)
        out[idx] = c + step * (np.arange(idx.size) - (idx.size - 1) / 2)
    return out


def _key_text(ranking) -> str:
    """The legend of the set numbers: each ranked set, its cost, rate and delay."""
    lines = ["#rank sensors (cost): detection rate (n), median delay (n)"]
    for e in sorted(ranking, key=lambda e: e["rank"]):
        names = "+".join(e["sensors"]) or "(installed only)"
        d, n = e["delay"]["median"], e["delay"]["n"]
        delay = "none" if d is None else f"{d:.3g} s (n={n}{', ' + FEW_LABEL if few(n) else ''})"
        mark = "*" if e["pareto"] else " "
        lines.append(
            f"#{e['rank']}{mark} {names} ({e['cost']:g}): {e['detection_rate']:.3f} "
            f"(n={e.get('faulty')}), {delay}"
        )
    lines.append("* on the Pareto front")
    return "\n".join(lines)


def placement_figure(path, placement: dict) -> Path:
    """Write ``figures/placement.png`` from placement.json's ``ranking``."""
    plt = _plt()
    ranking = placement["ranking"]
    x = _spread([e["cost"] for e in ranking])
    fig, (ax_d, ax_t) = plt.subplots(1, 2, figsize=(15.0, 4.4))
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
        label = f"#{e['rank']}"
        lo, hi = e["detection_ci95"] or (e["detection_rate"], e["detection_rate"])
        rate = e["detection_rate"] or 0.0
        ax_d.errorbar([xi], [rate], yerr=[[rate - lo], [hi - rate]], capsize=3, **style)
        up = 6 if e["rank"] % 2 else -11  # neighbours' numbers alternate above and below
        ax_d.annotate(label, (xi, rate), xytext=(-4, up), textcoords="offset points", fontsize=7)
        d = e["delay"]["median"]
        if d is not None and d > 0:
            ax_t.plot([xi], [d], **style)
            ax_t.annotate(label, (xi, d), xytext=(5, 3), textcoords="offset points", fontsize=7)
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
    fig.subplots_adjust(right=0.74, wspace=0.25)
    fig.text(0.755, 0.5, _key_text(ranking), fontsize=7, va="center", family="monospace")
    ax_t.set_title("b) median delay of the detected faults", fontsize=9, loc="left")
    path = Path(path)
    _save(fig, path)
    return path
