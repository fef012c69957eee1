"""The tail figure: each tail fit's healthy scores as an empirical exceedance curve on log
axes, the fitted generalised Pareto tail, the target and the threshold with its interval."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._stats.tail import exceedance
from .plotting import _plt, _save
from .style import log_axis


def score_label(name: str, summary: dict) -> str:
    """The x axis of fit ``name``: what its score measures, with its unit (the summary's
    ``families.NAME.score``; the joint score is dimensionless)."""
    if name == "joint":
        return "joint score: max_f score_f / threshold_f (1: a family's threshold)"
    what = summary.get("families", {}).get(name, {}).get("score")
    return f"{name} score: {what}" if what else f"{name} score"


def tail_figure(path, summary: dict, resolved: dict) -> Path:
    """Write ``figures/tail.png`` from resolved.json's fits (one panel per fit)."""
    plt = _plt()
    fits = resolved["tail"]
    fig, axes = plt.subplots(1, len(fits), figsize=(5.4 * len(fits), 4.6), squeeze=False)
    for ax, (name, fit) in zip(axes[0], fits.items(), strict=True):
        s = np.sort(np.asarray(fit["scores"], float))[::-1]
        n = fit["runs"]
        # P(score > s_(i)) ≈ i/(n + 1) for the i-th largest (plotting positions).
        ax.step(
            s,
            np.arange(1, s.size + 1) / (n + 1),
            where="post",
            color="k",
            lw=1.2,
            label=f"healthy scores ({n} runs)",
        )
        z, (lo, hi) = fit["threshold"], fit["threshold_ci95"]
        top = hi if hi is not None else 2 * z - fit["level"]  # null: unbounded above
        grid = np.linspace(fit["level"], max(top, s[0]) * 1.02, 300)
        ax.plot(
            grid,
            exceedance(grid, fit),
            color="C0",
            lw=1.6,
            label=f"GPD tail (shape {fit['shape']:.3g}, {fit['exceedances']} excesses)",
        )
        ax.axhline(fit["target"], color="C3", ls="--", lw=1, label=f"target {fit['target']:g}")
        ax.axvline(z, color="C2", lw=1.4, label=f"threshold {z:.4g}")
        ax.axvspan(lo, top, color="C2", alpha=0.15, label="its 95 % interval")
        ax.axvline(fit["level"], color="0.6", ls=":", lw=1, label="level")
        log_axis(ax, "y")
        ax.set_xlabel(score_label(name, summary))
        ax.set_ylabel("P(score > x)")
        ax.set_ylim(min(fit["target"], 1 / (n + 1)) / 10, 1.5)
        ax.set_title(f"{summary.get('study', '')}: {name} tail", parse_math=False)
        ax.legend(fontsize=7, loc="lower left")
    _save(fig, Path(path))
    return Path(path)
