"""The identification figure of a study (``figures/identification.png``): estimated against
true fault size per faulted parameter, and the estimates' errors against their 95 % intervals.

Sizes are relative to the plant's value before the fault, from scenarios.parquet's columns
alone: the true one is ``magnitude`` (m), the estimated one m̂ = m·(1 + rel), rel =
``estimate_rel_error`` = (estimate − true)/(true − plant); the interval's half-width,
1.96·``estimate_sd``, is in the same units over the plant value, estimate/(1 + m̂).
"""

from __future__ import annotations

import numpy as np

from .plotting import _plt, _save

Z95 = 1.959963984540054
MAX_COLUMNS = 4  # panels per row
MAX_BARS = 150  # points per panel drawn with their own interval (more: a band)


def _columns(frame) -> dict:
    """The identified rows' relative sizes (%), errors (% of the fault's change) and 95 %
    half-widths in both units, grouped by fault."""
    ok = np.isfinite(frame["estimate_value"].to_numpy(float))
    rows = frame[ok]
    out = {}
    for fault, g in rows.groupby("fault", sort=True, observed=True):
        m = g["magnitude"].to_numpy(float)
        rel = g["estimate_rel_error"].to_numpy(float)
        est = g["estimate_value"].to_numpy(float)
        sd = g["estimate_sd"].to_numpy(float)
        m_hat = m * (1 + rel)
        with np.errstate(divide="ignore", invalid="ignore"):
            plant = est / (1 + m_hat)
            half = Z95 * sd / np.abs(plant)  # relative to the plant value
            half_rel = half / np.abs(m)  # relative to the fault's change
        out[str(fault)] = {
            "true": 100 * m,
            "estimate": 100 * m_hat,
            "half": 100 * half,
            "error": 100 * rel,
            "half_error": 100 * half_rel,
            "covered": g["estimate_ok"].to_numpy(bool),
        }
    return out


def _band(x, half, bins: int = 24):
    """The median of ``half`` in bins of ``x``, at the bins' edges (NaN where empty)."""
    edges = np.linspace(np.nanmin(x), np.nanmax(x), bins + 1)
    which = np.clip(np.digitize(x, edges) - 1, 0, bins - 1)
    med = np.array(
        [np.nanmedian(half[which == b]) if np.any(which == b) else np.nan for b in range(bins)]
    )
    return np.repeat(edges, 2)[1:-1], np.repeat(med, 2)


def identification_figure(frame, path=None):
    """Estimated against true fault size (% of the plant value) per faulted parameter, the
    y = x line, 95 % intervals as bars, n and the intervals' coverage in each title; below
    each, the error in % of the fault's change against the true size, with its interval
    (points outside it in red; over ``MAX_BARS`` points, the intervals' median half-width
    per bin as a band). ``frame``: scenarios.parquet's rows (``fault``,
    ``magnitude`` and the estimate columns; rows without an estimate are left out). Returns
    the figure, or writes a PNG to ``path``."""
    plt = _plt()
    groups = _columns(frame)
    if not groups:
        fig, ax = plt.subplots(figsize=(5, 2))
        ax.axis("off")
        ax.text(0.5, 0.5, "no identified scenarios", ha="center", va="center")
        return fig if path is None else _save(fig, path)
    k = len(groups)
    ncol = min(k, MAX_COLUMNS)
    nrow = -(-k // ncol)
    fig, axes = plt.subplots(
        2 * nrow,
        ncol,
        figsize=(3.1 * ncol, 5.2 * nrow),
        squeeze=False,
        gridspec_kw={"height_ratios": [1.6, 1] * nrow},
    )
    for i, (fault, c) in enumerate(groups.items()):
        top, bottom = axes[2 * (i // ncol), i % ncol], axes[2 * (i // ncol) + 1, i % ncol]
        cover = c["covered"]
        colors = np.where(cover, "C0", "C3")
        lim = np.nanmax(np.abs(np.concatenate([c["true"], c["estimate"]]))) * 1.08
        top.plot([-lim, lim], [-lim, lim], color="0.5", lw=0.8, zorder=0)
        if cover.size <= MAX_BARS:
            top.errorbar(c["true"], c["estimate"], yerr=c["half"], fmt="none", ecolor="0.7", lw=0.6)
        top.scatter(c["true"], c["estimate"], s=7, c=colors, lw=0)
        top.set_xlim(-lim, lim)
        top.set_ylim(-lim, lim)
        top.set_aspect("equal")
        top.set_title(
            f"{fault}: n = {cover.size}, coverage {100 * cover.mean():.1f} %",
            fontsize=9,
            parse_math=False,  # names are the user's text
        )
        top.set_xlabel("true change (% of plant value)", fontsize=8)
        top.set_ylabel("estimated change (%)", fontsize=8)
        err = c["error"]
        bottom.axhline(0, color="0.5", lw=0.8, zorder=0)
        if cover.size <= MAX_BARS:
            bottom.errorbar(c["true"], err, yerr=c["half_error"], fmt="none", ecolor="0.75", lw=0.6)
        else:  # many points: the intervals' typical half-width as a band
            x, half = _band(c["true"], c["half_error"])
            bottom.fill_between(x, -half, half, color="0.85", lw=0, where=np.isfinite(half))
        bottom.scatter(c["true"], err, s=7, c=colors, lw=0)
        med = np.nanmedian(np.abs(err))
        p90 = np.nanquantile(np.abs(err), 0.9)
        bottom.set_title(f"|error| median {med:.2g} %, p90 {p90:.2g} %", fontsize=8)
        bottom.set_xlim(-lim, lim)
        span = np.nanquantile(np.abs(err) + np.nan_to_num(c["half_error"]), 0.98) * 1.3
        if np.isfinite(span) and span > 0:
            bottom.set_ylim(-span, span)
        bottom.set_xlabel("true change (% of plant value)", fontsize=8)
        bottom.set_ylabel("error (% of the change)", fontsize=7)
        for ax in (top, bottom):
            ax.tick_params(labelsize=7)
    for j in range(k, nrow * ncol):
        axes[2 * (j // ncol), j % ncol].axis("off")
        axes[2 * (j // ncol) + 1, j % ncol].axis("off")
    total = sum(c["covered"].size for c in groups.values())
    covered = sum(int(c["covered"].sum()) for c in groups.values())
    fig.suptitle(
        f"Identification: {total} scenarios, the true value inside the 95 % interval in "
        f"{100 * covered / total:.1f} % (blue; red: outside)",
        fontsize=10,
    )
    fig.tight_layout()
    if path is None:
        return fig
    _save(fig, path)
    return None
