"""Figures: the paper's Fig. 6 for one scenario, and a study's ROC (per residual family and
for the detect rule), confusion matrix, delay histogram, family comparison per fault and
sensitivity per fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._validate import DEFAULT_DETECT
from .plotting import _plt, _save
from .style import (
    FEW_HATCH,
    FEW_LABEL,
    bars,
    delay_bins,
    fa_axis,
    few,
    few_legend,
    greek,
    legend_outside,
    log_axis,
    log_delay_axis,
    model_units,
    state_label,
)
from .summary import Columns


def plot_scenario(run, path=None, title: str | None = None):
    """Fig. 6 of the paper for a :class:`SingleRun`: (a) R_d with its threshold and the alarm,
    then each state, real (measured, solid) against the nominal computed x_H (dashed), in its
    unit. Returns the figure, or writes a PNG to ``path``."""
    plt = _plt()
    tr = run.trajectory
    names = run.model.state_names
    units = model_units(run.model)
    fig, axes = plt.subplots(
        len(names) + 1, 1, figsize=(8, 1.9 * (len(names) + 1)), sharex=True, layout="constrained"
    )
    t = tr["t"]
    axes[0].plot(t, tr["R_d"], color="C3", lw=1.0, label="R_d")
    for sign in (1, -1):
        axes[0].axhline(sign * run.threshold, color="k", lw=0.6, ls=":")
    axes[0].plot([], [], color="k", lw=0.6, ls=":", label=f"threshold ±{run.threshold:.3g} J")
    axes[0].set_ylabel("R_d (J)")
    axes[0].set_title(title or "a) detection residual R_d", fontsize=9, parse_math=False)
    for ax in axes:
        for f in run.faults:
            ax.axvline(f.t0, color="0.6", lw=0.8, ls="--")
        if run.detected:
            ax.axvline(run.alarm, color="C3", lw=0.9, ls="-.")
    if run.faults:
        axes[0].plot([], [], color="0.6", lw=0.8, ls="--", label="fault onset")
    if run.detected:
        k = int(np.searchsorted(t, run.alarm))
        y = tr["R_d"][min(k, len(t) - 1)]
        axes[0].plot([run.alarm], [y], "v", color="C3", ms=7, label=f"alarm at {run.alarm:.4g} s")
    legend_outside(axes[0])
    for i, (ax, s) in enumerate(zip(axes[1:], names, strict=True)):
        g = greek(s)
        ax.plot(t, tr["x_meas"][:, i], lw=1.0, label=f"{g} (real)")
        ax.plot(t, tr["x_H"][:, i], ls="--", lw=1.0, label=f"{g} (nominal, computed online)")
        ax.set_ylabel(state_label(s, units[s]))
        legend_outside(ax)
        ax.set_title(f"{chr(ord('b') + i)}) {g}", fontsize=9, parse_math=False)
    axes[-1].set_xlabel("t (s)")
    what = f"alarm at {run.alarm:.4g} s, isolated {{{run.isolated_label()}}}"
    fig.suptitle(
        f"{run.model.name}: {what if run.detected else 'no alarm'}",
        fontsize=10,
        parse_math=False,  # names are the user's text, not mathtext
    )
    if path is None:
        return fig
    _save(fig, path)
    return None


def plot_table(table, path=None):
    """The isolation table as a figure (the paper's Table I), with the isolability classes.
    Returns the figure, or writes a PNG to ``path``."""
    plt = _plt()
    rows = [
        [
            p,
            ", ".join(greek(s) for s in table.states if s in table.signatures[p]) or "(none)",
            "{" + ", ".join(sorted(table.class_of_parameter(p))) + "}",
        ]
        for p in table.parameters
    ]
    fig, ax = plt.subplots(figsize=(6, 0.4 * len(rows) + 1))
    ax.axis("off")
    t = ax.table(
        cellText=rows,
        colLabels=["Fault on", "affects states", "class"],
        loc="center",
        cellLoc="left",
    )
    t.scale(1, 1.4)
    ax.set_title(f"Isolation table: {table.model}", parse_math=False)
    if path is None:
        return fig
    _save(fig, path)
    return None


def study_figures(folder, df, summary, study, model, worker=None) -> list[Path]:
    """Write the study figures into ``folder``; returns their paths. With ``worker`` (a
    started :class:`~.worker.FigureWorker`) the figures drawn from the summary alone
    (:data:`SUMMARY_FIGURES`) are sent to it, and its ``finish`` returns theirs."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    wanted = summary_figures(summary, study)
    if worker is not None:  # first: the helper draws while this process imports pyplot
        worker.submit(summary, {name: folder / f"{name}.png" for name in wanted})
    plt = _plt()
    written = [
        _roc_figure(plt, folder / "roc.png", df, summary, study),
        _delays_figure(plt, folder / "delays.png", df),
    ]
    for name in wanted if worker is None else ():
        path = SUMMARY_FIGURES[name](plt, folder / f"{name}.png", summary)
        if path is not None:  # the sensitivity grid: none to draw
            written.append(path)
    if "estimate_value" in df.columns:  # [identify] enabled
        from .identification import identification_figure

        identification_figure(df, folder / "identification.png")
        written.append(folder / "identification.png")
    return written


def summary_figures(summary, study) -> list[str]:
    """The names of the study's figures drawn from its summary alone, in the order they are
    drawn (each ``SUMMARY_FIGURES[name](plt, path, summary)``)."""
    names = ["confusion"]
    if summary.get("families"):
        names.append("families")
    names.append("sensitivity")
    if getattr(study, "channel_targets", False):
        names.append("targets")
    return names


def _rule_label(summary) -> str:
    return "detect rule: " + " OR ".join(summary.get("detect") or DEFAULT_DETECT)


def _roc_figure(plt, path: Path, df, summary, study) -> Path:
    """(a) the ROC of each residual family and of the detect rule, each with its operating
    point at its threshold; (b) where the study has several noise levels, the rule's ROC per
    level. The false-alarm axis follows :func:`~.style.fa_axis` (log for a target ≤ 1 %)."""
    from .._stats.metrics import roc_auc, roc_curve

    # The summary's notion of a finished scenario, so the figure agrees with summary.json.
    c = Columns.of(df)
    ok, faulty, score, noise = c.ok, c.faulty, c.score, c.noise
    levels = sorted(set(noise[ok]))
    panels = 2 if len(levels) > 1 else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.6 * panels, 5), squeeze=False)
    target = summary.get("target_false_alarm")
    floors = [fa_axis(ax, target, summary["healthy"]) for ax in axes[0]]
    ax, lo = axes[0, 0], floors[0]
    families = summary.get("families") or {}
    for i, (f, fam) in enumerate(families.items()):
        fc = Columns.of(df, f)
        fpr, tpr, _ = roc_curve(fc.score[fc.ok & fc.faulty], fc.neg)
        label = f"{f} ({fam['statistic']}): AUC {_num(fam['roc_auc']):.3f}"
        ax.plot(np.maximum(fpr, lo), tpr, color=f"C{i}", lw=1.4, label=label)
        point = max(_num(fam["false_alarm_rate"]), lo), _num(fam["detection_rate"])
        ax.plot(*point, "o", color=f"C{i}")
    fpr, tpr, _ = roc_curve(score[ok & faulty], c.neg)
    label = f"{_rule_label(summary)}: AUC {_num(summary['roc_auc']):.3f}"
    ax.plot(np.maximum(fpr, lo), tpr, color="k", lw=2, ls="--" if families else "-", label=label)
    fa, dr = _num(summary["false_alarm_rate"]), _num(summary["detection_rate"])
    ax.plot(max(fa, lo), dr, "*", color="k", ms=12)
    if families:
        ax.plot([], [], "o", color="0.4", label="each family at its threshold")
    ax.plot([], [], "*", color="k", ms=10, label=f"the rule: FA {fa:.3g}, DR {dr:.3g}")
    counts = f"n = {summary['healthy']} healthy, {summary['faulty']} faulty"
    what = "by residual family" if families else "of the detect rule"
    ax.set_title(f"{study.name}: ROC {what}\n({counts})", fontsize=10, parse_math=False)
    if panels > 1:
        ax, lo = axes[0, 1], floors[1]
        for v in levels:
            m = ok & (noise == v)
            if (m & faulty).any() and (m & ~faulty).any():
                f_, t_, _ = roc_curve(score[m & faulty], score[m & ~faulty])
                auc = roc_auc(score[m & faulty], score[m & ~faulty])
                n = f"n = {int((m & ~faulty).sum())}/{int((m & faulty).sum())}"
                ax.plot(np.maximum(f_, lo), t_, lw=1, label=f"σ = {v:g}: AUC {auc:.3f}, {n}")
        ax.set_title(
            f"{_rule_label(summary)}, by noise level\n(n = healthy/faulty)",
            fontsize=10,
            parse_math=False,
        )
    for ax in axes[0]:
        if target is not None:
            ax.axvline(target, color="0.5", lw=0.8, ls=":", label=f"target {target:.3g}")
        ax.set_ylabel("detection rate")
        ax.set_ylim(-0.01, 1.01)
        ax.legend(loc="lower right", fontsize=7)
    _save(fig, path)
    return path


def _grouped_confusion(conf) -> tuple[np.ndarray, list[str], list[str]]:
    """The confusion matrix with the hypotheses of several classes (labels joined by ``+``)
    merged into one row and column per size (``2 classes``), each merged row labelled with
    its exact isolations (the diagonal it merges); ``(matrix, row labels, column labels)``."""
    labels = list(conf["labels"])
    mat = np.asarray(conf["matrix"], float)
    group = [lab if "+" not in lab else f"{lab.count('+') + 1} classes" for lab in labels]
    names = list(dict.fromkeys(group))
    if names == labels:
        return mat, labels, labels
    g = np.asarray([[gi == n for gi in group] for n in names], float)
    merged = g @ mat @ g.T
    rows = []
    for i, n in enumerate(names):
        if n in labels:
            rows.append(n)
            continue
        inside = g[i] > 0
        exact = int(np.diag(mat)[inside].sum())
        rows.append(f"{n} (exact {exact}/{int(mat[inside].sum())})")
    return merged, rows, names


def _confusion_figure(plt, path: Path, summary) -> Path:
    """The class-level confusion matrix: counts, coloured by row fraction (simultaneous
    faults: one row and column per number of classes, :func:`_grouped_confusion`)."""
    mat, rows_l, cols_l = _grouped_confusion(summary["confusion"])
    rows = mat.sum(axis=1, keepdims=True)
    frac = np.divide(mat, rows, out=np.zeros_like(mat), where=rows > 0)
    fig, ax = plt.subplots(figsize=(1.1 * len(cols_l) + 2, 0.9 * len(rows_l) + 1.5))
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    for i in range(mat.shape[0]):
        for j in range(mat.shape[1]):
            if mat[i, j]:
                ax.text(
                    j,
                    i,
                    f"{int(mat[i, j])}",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="w" if frac[i, j] > 0.6 else "k",
                )
    ax.set_xticks(range(len(cols_l)), cols_l, rotation=45, ha="right")
    ax.set_yticks(range(len(rows_l)), rows_l)
    ax.set_xlabel("isolated class")
    ax.set_ylabel("true class")
    ax.set_title("isolation confusion (counts; colour: row fraction)")
    _save(fig, path)
    return path


def _delays_figure(plt, path: Path, df) -> Path:
    """Histogram of the detect rule's delays by fault kind, on log-spaced bins (a delay of
    0, an alarm on the onset's sample, in the lowest bin), each kind's median marked; a kind
    with fewer than FEW delays hatched."""
    delay = df["delay"].to_numpy(float)
    delay = np.where(delay >= 0, delay, np.nan)  # early alarms are not delays
    fin = np.isfinite(delay)
    edges = delay_bins(delay[fin])
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for i, k in enumerate(("abrupt", "drift")):
        m = fin & (df["kind"] == k).to_numpy()
        if not m.any():
            continue
        d = np.maximum(delay[m], edges[0])
        n, med = int(m.sum()), float(np.median(delay[m]))
        label = f"{k}: median {med:.3g} s (n={n})"
        _, _, patches = ax.hist(d, bins=edges, alpha=0.6, color=f"C{i}", label=label)
        if few(n):
            for p in patches:
                p.set_hatch(FEW_HATCH)
                p.set_gid("few")
        ax.axvline(max(med, edges[0]), color=f"C{i}", lw=1.2, ls="--")
    log_axis(ax, "x")
    ax.set_xlim(edges[0], edges[-1])
    ax.set_xlabel("detection delay (s, log bins)")
    ax.set_ylabel("scenarios (count)")
    ax.yaxis.get_major_locator().set_params(integer=True)
    if fin.any():
        few_legend(ax, fontsize=8)
    else:
        ax.text(0.5, 0.5, "no detection", transform=ax.transAxes, ha="center")
    ax.set_title(f"detection delay at the study threshold (dashed: median; n={int(fin.sum())})")
    _save(fig, path)
    return path


def _families_figure(plt, path: Path, summary) -> Path:
    """Detection rate (top) and median delay (bottom, log) of each residual family, alone at
    its threshold, over all faults and per faulted parameter (grouped bars, each with its
    count; the detect rule's too where it combines several families)."""
    bars_ = {
        f"{f} ({fam['statistic']}, FA {_pct(fam['false_alarm_rate'])})": (fam, fam["by_fault"])
        for f, fam in summary["families"].items()
    }
    if len(summary.get("detect") or []) > 1:
        rule = f"{_rule_label(summary)} (FA {_pct(summary['false_alarm_rate'])})"
        bars_[rule] = (summary, summary["by_fault"])
    faults = sorted({p for _, by in bars_.values() for p in by})
    n = {p: max(by[p]["n"] for _, by in bars_.values() if p in by) for p in faults}
    groups = ["all faults", *faults]
    labels = [f"all\n(n={summary['faulty']})", *(f"{p}\n(n={n[p]})" for p in faults)]
    width = 0.8 / len(bars_)
    x = np.arange(len(groups))
    size = (max(8.0, 0.45 * len(groups) * len(bars_) + 2.5), 7.5)
    fig, axes = plt.subplots(2, 1, figsize=size, layout="constrained")
    delays = [
        v
        for top, by in bars_.values()
        for v in [top["delay"]["median"], *(b.get("median_delay") for b in by.values())]
    ]
    log_delay_axis(axes[1], delays, label="median delay (s, log)")
    for i, (name, (top, by)) in enumerate(bars_.items()):
        rate = [top["detection_rate"], *(by.get(p, {}).get("detection_rate") for p in faults)]
        n_rate = [top["faulty"], *(by.get(p, {}).get("n", 0) for p in faults)]
        delay = [top["delay"]["median"], *(by.get(p, {}).get("median_delay") for p in faults)]
        n_delay = [top["delay"]["n"], *(_delays(by.get(p, {})) for p in faults)]
        xi = x - 0.4 + width * (i + 0.5)
        colour = "k" if name.startswith("detect rule") else f"C{i}"
        bars(axes[0], xi, rate, n_rate, width, colour, label=name)
        bars(axes[1], xi, delay, n_delay, width, colour, fmt="{:.2g}")
    for ax in axes:
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_xlim(-0.6, len(groups) - 0.4)
        ax.axvline(0.5, color="0.6", lw=0.8)  # all faults | per parameter
    axes[0].set_ylim(0, 1.45)  # room for the counts and the legend above the bars
    axes[0].set_yticks(np.linspace(0, 1, 6))
    axes[0].set_ylabel("detection rate")
    few_legend(axes[0], fontsize=8, loc="upper center", ncol=min(len(bars_) + 1, 3), frameon=False)
    fig.suptitle(
        "each residual family alone at its threshold (FA: its false-alarm rate; "
        "n: scenarios for a rate, delays for a median)",
        fontsize=10,
    )
    axes[1].set_xlabel("faulted parameter (n: faulty scenarios)")
    few_legend(axes[1], handles=[], fontsize=8, loc="upper right")
    _save(fig, path)
    return path


def _delays(entry: dict):
    """The number of delays behind a breakdown's median (results from before it was stored:
    the detected count, from n and the rate)."""
    if "delays" in entry:
        return entry["delays"]
    r = entry.get("detection_rate")
    return None if r is None else round(entry.get("n", 0) * r)


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f} %"


def _sensitivity_figure(plt, path: Path, summary) -> Path | None:
    """Detection probability of the detect rule over |magnitude| bin × noise level, one panel
    per faulted parameter, each cell with its scenario count (None: no grid to draw, i.e. no
    faulty scenario, or one magnitude bin at one noise level)."""
    sens = summary["sensitivity"]
    by = sens.get("by_fault") or {}
    bins, levels = sens["magnitude_bins"], sens["noise"]
    if not (by and bins and levels) or len(bins) * len(levels) == 1:  # one number per fault
        return None
    # Three panels a row at most, cells sized to their two-line text: the figure stays about a
    # page wide, so the counts are readable where a notebook shows it scaled to its column.
    cols = min(3, len(by))
    rows = -(-len(by) // cols)
    w, h = 0.62 * len(levels) + 0.9, 0.36 * len(bins) + 0.9
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(w * cols + 1.6, h * rows + 0.6),
        squeeze=False,
        sharey=True,
        layout="constrained",  # the colour bar next to the panels, ticks clear of titles
    )
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")  # grey: no scenario in the cell
    im = None
    for idx, (fault, cell) in enumerate(by.items()):
        ax = axes.flat[idx]
        g = np.array([[_num(v) for v in row] for row in cell["detection"]], float)
        k = np.asarray(cell["n"], int)
        im = ax.imshow(g, cmap=cmap, vmin=0, vmax=1, aspect="auto", origin="lower")
        for (i, j), cnt in np.ndenumerate(k):
            if few(cnt):
                ax.add_patch(_few_cell(j, i))
            text = f"{g[i, j]:.2f}\nn={cnt}" if cnt else "–"
            dark = cnt and g[i, j] < 0.6
            label = ax.text(
                j, i, text, ha="center", va="center", fontsize=7, color="w" if dark else "k"
            )
            label.set_in_layout(False)  # inside its cell: the layout need not measure it
        ax.set_title(f"{fault} (n={int(k.sum())})", fontsize=9, parse_math=False)
        ax.set_xticks(range(len(levels)), [f"{v:g}" for v in levels], fontsize=7)
        if idx + cols >= len(by):  # the lowest panel of its column
            ax.set_xlabel("noise σ", fontsize=8)
    for ax in axes.flat[len(by) :]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_yticks(range(len(bins)), bins, fontsize=7)
        ax.set_ylabel("|relative magnitude|", fontsize=8)
    fig.colorbar(im, ax=axes, label="detection probability", shrink=0.8, aspect=30)
    marked = any(p.get_gid() == "few" for ax in axes.flat for p in ax.patches)
    note = f"; hatched: {FEW_LABEL}" if marked else ""
    fig.suptitle(
        f"detection probability by fault ({_rule_label(summary)}; n: scenarios{note})",
        fontsize=10,
    )
    _save(fig, path)
    return path


def _few_cell(j: int, i: int):
    """A hatched overlay on grid cell (row ``i``, column ``j``): an estimate from few runs."""
    from matplotlib.patches import Rectangle

    return Rectangle(
        (j - 0.5, i - 0.5), 1, 1, fill=False, hatch=FEW_HATCH, edgecolor="0.55", lw=0, gid="few"
    )


def _num(v) -> float:
    return np.nan if v is None else float(v)


def _targets_figure(plt, path: Path, summary) -> Path:
    """Detection rate and median delay (log) per fault target (parameters: those the detect
    rule can see, ``visible``) and per target and mode (a sensor's and an actuator's modes
    apart), each bar with its count."""
    by_t = summary["by_target"]
    left = {}
    for k, v in by_t.items():
        vis = v.get("visible") if k == "parameter" else None
        name = k if not (vis and vis["excluded"]) else f"{k}\n(not {', '.join(vis['excluded'])})"
        left[name] = vis or v
    right = {f"{t}\n{m}": e for t, v in by_t.items() for m, e in v.get("by_mode", {}).items()} or {
        m: e for m, e in summary["by_mode"].items()
    }  # results from before by_mode
    groups = [("target", left), ("target and mode", right)]
    fig, axes = plt.subplots(
        2,
        2,
        figsize=(4.0 + 0.75 * (len(left) + len(right)), 6.5),
        sharey="row",
        width_ratios=[max(len(left), 2), max(len(right), 2)],
        layout="constrained",
    )
    every = [e.get("median_delay") for g in (left, right) for e in g.values()]
    log_delay_axis(axes[1, 0], every, label="median delay (s, log)")
    for col, (what, by) in enumerate(groups):
        names = list(by)
        x = np.arange(len(names))
        n = [by[k]["n"] for k in names]
        bars(axes[0, col], x, [by[k]["detection_rate"] for k in names], n, 0.7, "tab:blue")
        delay = [by[k]["median_delay"] for k in names]
        n_delay = [_delays(by[k]) for k in names]
        bars(axes[1, col], x, delay, n_delay, 0.7, "tab:orange", fmt="{:.2g}")
        for ax in axes[:, col]:
            ax.set_xticks(x, names, fontsize=7)
        axes[0, col].set_title(f"by {what} (n: scenarios)", fontsize=9)
        axes[1, col].set_title(f"by {what} (n: delays)", fontsize=9)
        axes[1, col].set_xlabel(what)
    axes[0, 0].set_ylabel("detection rate")
    axes[0, 0].set_ylim(0, 1.25)
    axes[0, 0].set_yticks(np.linspace(0, 1, 6))
    for ax in axes.flat:
        few_legend(ax, handles=[], fontsize=7, loc="upper right")
    fig.suptitle("detection by fault target and mode (study threshold)", fontsize=10)
    _save(fig, path)
    return path


# The figures a summary alone draws (JSON in, PNG out): a second process can draw them.
SUMMARY_FIGURES = {
    "confusion": _confusion_figure,
    "families": _families_figure,
    "sensitivity": _sensitivity_figure,
    "targets": _targets_figure,
}
