"""Figures: the paper's Fig. 6 for one scenario, and a study's ROC, confusion matrix, delay
histogram and sensitivity heatmap."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .._io import atomic_write_bytes
from .summary import Columns


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    atomic_write_bytes(path, buf.getvalue())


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
    written = []
    # The summary's notion of a finished scenario, so the figures agree with summary.json.
    c = Columns.of(df)
    ok, faulty, score, noise = c.ok, c.faulty, c.score, c.noise
    from .._stats.metrics import roc_auc, roc_curve

    # ROC, overall and per noise level.
    fig, ax = plt.subplots(figsize=(5, 5))
    fpr, tpr, _ = roc_curve(score[ok & faulty], score[ok & ~faulty])
    auc = np.nan if summary["roc_auc"] is None else summary["roc_auc"]  # 0.0 is an AUC
    ax.plot(fpr, tpr, color="k", lw=2, label=f"all (AUC {auc:.3f})")
    levels = sorted(set(noise[ok]))
    if len(levels) > 1:
        for v in levels:
            m = ok & (noise == v)
            if (m & faulty).any() and (m & ~faulty).any():
                f, t, _ = roc_curve(score[m & faulty], score[m & ~faulty])
                auc = roc_auc(score[m & faulty], score[m & ~faulty])
                ax.plot(f, t, lw=1, label=f"σ = {v:g} (AUC {auc:.3f})")
    ax.plot([0, 1], [0, 1], color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("false-alarm rate")
    ax.set_ylabel("detection rate")
    ax.set_title(f"{study.name}: ROC of max|R_d|", parse_math=False)
    ax.legend(loc="lower right", fontsize=8)
    _save(fig, folder / "roc.png")
    written.append(folder / "roc.png")

    # Confusion matrix (class level).
    conf = summary["confusion"]
    mat = np.asarray(conf["matrix"], float)
    rows = mat.sum(axis=1, keepdims=True)
    frac = np.divide(mat, rows, out=np.zeros_like(mat), where=rows > 0)
    fig, ax = plt.subplots(figsize=(1.1 * len(conf["labels"]) + 2, 0.9 * len(conf["labels"]) + 1.5))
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
    ax.set_xticks(range(len(conf["labels"])), conf["labels"], rotation=45, ha="right")
    ax.set_yticks(range(len(conf["labels"])), conf["labels"])
    ax.set_xlabel("isolated class")
    ax.set_ylabel("true class")
    ax.set_title("isolation confusion (counts; colour: row fraction)")
    _save(fig, folder / "confusion.png")
    written.append(folder / "confusion.png")

    # Detection delays.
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
    _save(fig, folder / "delays.png")
    written.append(folder / "delays.png")

    # Sensitivity heatmap (magnitude × noise), where the study has both axes.
    sens = summary["sensitivity"]
    g = np.asarray(sens["detection"], dtype=float) if sens["detection"] else np.zeros((0, 0))
    if g.size and g.shape[0] > 1 and g.shape[1] > 1:
        fig, ax = plt.subplots(figsize=(1.2 * g.shape[1] + 3, 0.5 * g.shape[0] + 2))
        im = ax.imshow(g, cmap="viridis", vmin=0, vmax=1, aspect="auto", origin="lower")
        ax.set_xticks(range(g.shape[1]), [f"{v:g}" for v in sens["noise"]])
        ax.set_yticks(range(g.shape[0]), sens["magnitude_bins"])
        ax.set_xlabel("noise σ")
        ax.set_ylabel("|relative fault magnitude|")
        fig.colorbar(im, ax=ax, label="detection probability")
        ax.set_title("detection probability")
        _save(fig, folder / "sensitivity.png")
        written.append(folder / "sensitivity.png")
    if getattr(study, "channel_targets", False):
        written.append(_targets_figure(plt, folder / "targets.png", summary))
    return written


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
