"""Figures: the paper's Fig. 6 for one scenario, and a study's ROC (per residual family and
for the detect rule), confusion matrix, delay histogram, family comparison per fault and
sensitivity per fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plotting import _plt, _save
from .summary import Columns


def plot_scenario(run, path=None, title: str | None = None):
    """Fig. 6 of the paper for a :class:`SingleRun`: (a) R_d, then each state, real
    (measured, solid) against the nominal computed x_H (dashed). Returns the figure, or
    writes a PNG to ``path``."""
    plt = _plt()
    tr = run.trajectory
    names = run.model.state_names
    fig, axes = plt.subplots(len(names) + 1, 1, figsize=(7, 2.0 * (len(names) + 1)), sharex=True)
    t = tr["t"]
    axes[0].plot(t, tr["R_d"], color="C3")
    axes[0].axhline(run.threshold, color="k", lw=0.6, ls=":")
    axes[0].axhline(-run.threshold, color="k", lw=0.6, ls=":")
    axes[0].set_ylabel("R_d (J)")
    axes[0].set_title(title or "a) detection residual R_d", parse_math=False)
    for f in run.faults:
        for ax in axes:
            ax.axvline(f.t0, color="0.6", lw=0.8, ls="--")
    for i, (ax, s) in enumerate(zip(axes[1:], names, strict=True)):
        ax.plot(t, tr["x_meas"][:, i], label=f"{s} (real)")
        ax.plot(t, tr["x_H"][:, i], ls="--", label=f"{s} (nominal, computed online)")
        ax.set_ylabel(s)
        ax.legend(loc="best", fontsize=7)
        ax.set_title(f"{chr(ord('b') + i)}) {s}", fontsize=9)
    axes[-1].set_xlabel("t (s)")
    label = run.isolated_label() or "no alarm"
    fig.suptitle(
        f"{run.model.name}: alarm at {run.alarm:.4g} s, isolated {{{label}}}",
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
            ", ".join(s for s in table.states if s in table.signatures[p]) or "(none)",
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


def study_figures(folder, df, summary, study, model) -> list[Path]:
    """Write the study figures into ``folder``; returns their paths."""
    plt = _plt()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = [
        _roc_figure(plt, folder / "roc.png", df, summary, study),
        _confusion_figure(plt, folder / "confusion.png", summary),
        _delays_figure(plt, folder / "delays.png", df),
    ]
    if summary.get("families"):
        written.append(_families_figure(plt, folder / "families.png", summary))
    sens = _sensitivity_figure(plt, folder / "sensitivity.png", summary)
    if sens is not None:
        written.append(sens)
    if getattr(study, "channel_targets", False):
        written.append(_targets_figure(plt, folder / "targets.png", summary))
    if "estimate_value" in df.columns:  # [identify] enabled
        from .identification import identification_figure

        identification_figure(df, folder / "identification.png")
        written.append(folder / "identification.png")
    return written


def _rule_label(summary) -> str:
    return "detect rule: " + " OR ".join(summary.get("detect") or ["energy"])


def _roc_figure(plt, path: Path, df, summary, study) -> Path:
    """(a) the ROC of each residual family and of the detect rule, each with its operating
    point at its threshold; (b) where the study has several noise levels, the rule's ROC per
    level."""
    from .._stats.metrics import roc_auc, roc_curve

    # The summary's notion of a finished scenario, so the figure agrees with summary.json.
    c = Columns.of(df)
    ok, faulty, score, noise = c.ok, c.faulty, c.score, c.noise
    levels = sorted(set(noise[ok]))
    panels = 2 if len(levels) > 1 else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 5), squeeze=False)
    ax = axes[0, 0]
    families = summary.get("families") or {}
    for i, (f, fam) in enumerate(families.items()):
        fc = Columns.of(df, f)
        fpr, tpr, _ = roc_curve(fc.score[fc.ok & fc.faulty], fc.neg)
        label = f"{f} ({fam['statistic']}): AUC {_num(fam['roc_auc']):.3f}"
        ax.plot(fpr, tpr, color=f"C{i}", lw=1.4, label=label)
        ax.plot(_num(fam["false_alarm_rate"]), _num(fam["detection_rate"]), "o", color=f"C{i}")
    fpr, tpr, _ = roc_curve(score[ok & faulty], c.neg)
    label = f"{_rule_label(summary)}: AUC {_num(summary['roc_auc']):.3f}"
    ax.plot(fpr, tpr, color="k", lw=2, ls="--" if families else "-", label=label)
    ax.plot(
        _num(summary["false_alarm_rate"]), _num(summary["detection_rate"]), "*", color="k", ms=12
    )
    if families:
        ax.plot([], [], "o", color="0.4", label="each family at its threshold")
    ax.plot([], [], "*", color="k", ms=10, label="the rule at its threshold")
    what = "by residual family" if families else "of the detect rule"
    ax.set_title(f"{study.name}: ROC {what}", parse_math=False)
    if panels > 1:
        ax = axes[0, 1]
        for v in levels:
            m = ok & (noise == v)
            if (m & faulty).any() and (m & ~faulty).any():
                f_, t_, _ = roc_curve(score[m & faulty], score[m & ~faulty])
                auc = roc_auc(score[m & faulty], score[m & ~faulty])
                ax.plot(f_, t_, lw=1, label=f"σ = {v:g} (AUC {auc:.3f})")
        ax.set_title(f"{_rule_label(summary)}, by noise level", parse_math=False)
    for ax in axes[0]:
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.8, ls=":")
        ax.set_xlabel("false-alarm rate")
        ax.set_ylabel("detection rate")
        ax.set_xlim(-0.01, 1.01)
        ax.set_ylim(-0.01, 1.01)
        ax.legend(loc="lower right", fontsize=8)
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
    """Histogram of the detect rule's delays, by fault kind."""
    delay = df["delay"].to_numpy(float)
    delay = np.where(delay >= 0, delay, np.nan)  # early alarms are not delays
    d = delay[np.isfinite(delay)]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if d.size:
        for k in ("abrupt", "drift"):
            m = np.isfinite(delay) & (df["kind"] == k).to_numpy()
            if m.any():
                ax.hist(delay[m], bins=40, alpha=0.6, label=k)
        ax.legend()
    ax.set_xlabel("detection delay (s)")
    ax.set_ylabel("scenarios")
    ax.set_title("detection delay at the study threshold")
    _save(fig, path)
    return path


def _families_figure(plt, path: Path, summary) -> Path:
    """Detection rate (top) and median delay (bottom) of each residual family, alone at its
    threshold, over all faults and per faulted parameter (grouped bars; the detect rule's
    too where it combines several families)."""
    bars = {
        f"{f} ({fam['statistic']}, FA {_pct(fam['false_alarm_rate'])})": (fam, fam["by_fault"])
        for f, fam in summary["families"].items()
    }
    if len(summary.get("detect") or []) > 1:
        rule = f"{_rule_label(summary)} (FA {_pct(summary['false_alarm_rate'])})"
        bars[rule] = (summary, summary["by_fault"])
    faults = sorted({p for _, by in bars.values() for p in by})
    n = {p: max(by[p]["n"] for _, by in bars.values() if p in by) for p in faults}
    groups = ["all faults", *faults]
    labels = [f"all\n(n={summary['faulty']})", *(f"{p}\n(n={n[p]})" for p in faults)]
    width = 0.8 / len(bars)
    x = np.arange(len(groups))
    size = (max(7.0, 0.3 * len(groups) * len(bars) + 2.5), 6.5)
    fig, axes = plt.subplots(2, 1, figsize=size, layout="constrained")
    for i, (name, (top, by)) in enumerate(bars.items()):
        rate = [_num(top["detection_rate"])]
        rate += [_num(by.get(p, {}).get("detection_rate")) for p in faults]
        delay = [_num(top["delay"]["median"])]
        delay += [_num(by.get(p, {}).get("median_delay")) for p in faults]
        xi = x - 0.4 + width * (i + 0.5)
        colour = "k" if name.startswith("detect rule") else f"C{i}"
        axes[0].bar(xi, rate, width, color=colour, label=name)
        axes[1].bar(xi, delay, width, color=colour)
        # A zero rate or no delay would be a missing bar: say so.
        for xv, rv, dv in zip(xi, rate, delay, strict=True):
            if rv == 0:
                axes[0].text(xv, 0, "0", ha="center", va="bottom", fontsize=7)
            if not np.isfinite(dv):
                axes[1].text(xv, 0, "none", rotation=90, ha="center", va="bottom", fontsize=7)
    for ax in axes:
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_xlim(-0.6, len(groups) - 0.4)
        ax.axvline(0.5, color="0.6", lw=0.8)  # all faults | per parameter
    axes[0].set_ylim(0, 1.3)  # room for the legend above the bars
    axes[0].set_yticks(np.linspace(0, 1, 6))
    axes[0].set_ylabel("detection rate")
    axes[0].legend(fontsize=8, loc="upper center", ncol=min(len(bars), 2), frameon=False)
    fig.suptitle("each residual family alone at its threshold (FA: its false-alarm rate)")
    axes[1].set_ylabel("median delay (s)")
    axes[1].set_xlabel("faulted parameter (n: faulty scenarios)")
    _save(fig, path)
    return path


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
    cols = min(4, len(by))
    rows = -(-len(by) // cols)
    w, h = 0.9 * len(levels) + 1.0, 0.42 * len(bins) + 1.0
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
            text = f"{g[i, j]:.2f}\nn={cnt}" if cnt else "–"
            dark = cnt and g[i, j] < 0.6
            ax.text(j, i, text, ha="center", va="center", fontsize=6.5, color="w" if dark else "k")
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
    fig.suptitle(f"detection probability by fault ({_rule_label(summary)})", fontsize=10)
    _save(fig, path)
    return path


def _num(v) -> float:
    return np.nan if v is None else float(v)


def _targets_figure(plt, path: Path, summary) -> Path:
    """Detection rate and median delay per fault target and per mode (``by_target``,
    ``by_mode``), side by side."""
    groups = [("target", summary["by_target"]), ("mode", summary["by_mode"])]
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.5), sharey="row")
    for col, (what, by) in enumerate(groups):
        names = list(by)
        rate = [
            np.nan if by[k]["detection_rate"] is None else by[k]["detection_rate"] for k in names
        ]
        delay = [np.nan if by[k]["median_delay"] is None else by[k]["median_delay"] for k in names]
        x = np.arange(len(names))
        axes[0, col].bar(x, rate, color="tab:blue")
        axes[1, col].bar(x, delay, color="tab:orange")
        for ax in axes[:, col]:
            ax.set_xticks(x, [f"{k}\n(n={by[k]['n']})" for k in names], fontsize=8)
        axes[0, col].set_title(f"by {what}")
        axes[1, col].set_xlabel(what)
    axes[0, 0].set_ylabel("detection rate")
    axes[0, 0].set_ylim(0, 1.05)
    axes[1, 0].set_ylabel("median delay (s)")
    fig.suptitle("detection by fault target and mode (study threshold)")
    _save(fig, path)
    return path
