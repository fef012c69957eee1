"""The figure of a detection on recorded data, after the paper's Fig. 6: (a) R_d with its
threshold and the alarm, (b) the state residuals over their thresholds, then each state
measured against the nominal model's computed state (and the identified fault's fit). A
sensed model's figure adds its ARR residuals over their thresholds (and has no R_d and
state panels when its readings do not determine every state); with a study's rule, a panel
of its families' running scores over their thresholds."""

from __future__ import annotations

import io

from .._registry import ISOLATING, MONITORED, REGISTRY
from .plotting import _plt
from .style import greek, interval_text, legend_outside, state_label, symlog_axis


def plot_detection(det, path=None):
    """The figure of a :class:`~jfdi._recorded.result.Detection`; a PNG at ``path`` if given, else
    the figure is returned."""
    plt = _plt()
    res = det.residuals
    t = res["t"].to_numpy()
    names = [c[len("x_H_") :] for c in res.columns if c.startswith("x_H_")]
    # The paper's two panels (R_d, the state residuals) where they ran; one panel per
    # family of per-component thresholds (a sensed model's ARRs).
    energy = MONITORED in det.families
    others = [
        f
        for f, e in det.families.items()
        if REGISTRY[f].pattern == "components" and "threshold" in e
    ]
    rule = _rule_thresholds(det, res)
    rows = len(names) + 2 * energy + len(others) + bool(rule)
    fig, axes = plt.subplots(
        rows, 1, figsize=(9, 2.0 * rows), sharex=True, squeeze=False, layout="constrained"
    )
    axes = list(axes[:, 0])
    k = 2 * energy  # the panels: R_d and the state residuals, the others', the states
    if energy:
        _energy_panels(det, axes[:k], t, res, names)
    for i, f in enumerate(others):
        _components_panel(axes[k + i], t, res, f, det.families[f]["threshold"])
    if rule:
        _rule_panel(axes[k + len(others)], t, res, rule)
    _state_panels(det, axes[k + len(others) + bool(rule) :], t, res, names)
    if det.alarm is not None:
        for ax in axes:
            ax.axvline(det.alarm, color="C3", lw=0.8, ls="--", zorder=0)
    best = next(iter(det.estimate.values()), None)
    if best is not None:
        for ax in axes:
            ax.axvline(best.onset, color="0.5", lw=0.8, ls="-.", zorder=0)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(_title(det, best), fontsize=10, parse_math=False)
    if path is None:
        return fig
    from .plotting import _save

    _save(fig, path)
    return None


def _rule_thresholds(det, res) -> dict:
    """{family: (statistic, threshold)} of a study's rule applied to the record."""
    out = {}
    for name, fam in det.families.items():
        if f"statistic_{name}" not in res:
            continue
        if REGISTRY[name].components == "one":
            out[name] = (fam["statistic"], fam["threshold"])
        else:
            out[name] = (fam["statistic"]["name"], fam["statistic"]["threshold"])
    return out


def _rule_panel(ax, t, res, rule: dict):
    for i, (name, (stat, thr)) in enumerate(rule.items()):
        y = res[f"statistic_{name}"] / thr
        ax.plot(t, y, color=f"C{i}", lw=0.9, label=f"{name} ({stat}) / {thr:.3g}")
    ax.axhline(1, color="k", lw=0.6, ls=":")
    symlog_axis(ax, 1.0, [res[f"statistic_{n}"] / thr for n, (_, thr) in rule.items()])
    ax.set_ylabel("score / threshold\n(ratio, symlog)", fontsize=8)
    legend_outside(ax)
    ax.set_title("the study's detection rule: running scores", fontsize=9, parse_math=False)


def _components_panel(ax, t, res, family: str, thr: dict):
    d = REGISTRY[family]
    for i, (a, v) in enumerate(thr.items()):
        col = d.column + a
        ax.plot(t, res[col] / v, color=f"C{i}", lw=0.9, label=f"{col} / {v:.3g}")
    for s in (1, -1):
        ax.axhline(s, color="k", lw=0.6, ls=":")
    symlog_axis(ax, 1.0, [res[d.column + a] / v for a, v in thr.items()])
    ax.set_ylabel(f"{d.symbol} / threshold\n(ratio, symlog)", fontsize=8)
    legend_outside(ax)
    ax.set_title(f"{d.words} over their thresholds", fontsize=9, parse_math=False)


def _energy_panels(det, axes, t, res, names):
    thr = det.families[MONITORED]["threshold"]
    ax = axes[0]
    ax.plot(t, res["R_d"], color="C3", lw=1.0)
    for s in (1, -1):
        ax.axhline(s * thr, color="k", lw=0.6, ls=":")
    symlog_axis(ax, thr, res["R_d"])  # the threshold and a large R_d on one axis
    ax.set_ylabel("R_d (J, symlog)", fontsize=8)
    title = f"a) detection residual R_d (threshold ±{thr:.3g} J)"
    ax.set_title(title, fontsize=9, parse_math=False)
    ax = axes[1]
    iso = det.families[ISOLATING]["threshold"]
    for i, s in enumerate(names):
        label = f"r_{greek(s)} / {iso[s]:.3g} {det.units.get(s, 'SI')}"
        ax.plot(t, res[f"r_{s}"] / iso[s], color=f"C{i}", lw=0.9, label=label)
    for s in (1, -1):
        ax.axhline(s, color="k", lw=0.6, ls=":")
    symlog_axis(ax, 1.0, [res[f"r_{s}"] / iso[s] for s in names])
    ax.set_ylabel("r_i / threshold_i\n(ratio, symlog)", fontsize=8)
    legend_outside(ax)
    ax.set_title("b) state residuals over their thresholds", fontsize=9, parse_math=False)


def _state_panels(det, axes, t, res, names):
    fit = det.fitted
    for i, (ax, s) in enumerate(zip(axes, names, strict=True)):
        g = greek(s)
        ax.plot(det.measured["t"], det.measured[s], lw=1.0, label=f"{g} (measured)")
        ax.plot(t, res[f"x_H_{s}"], ls="--", lw=1.0, label=f"{g} (nominal model, computed online)")
        if fit is not None:
            ax.plot(
                fit["t"],
                fit["channels"][i],
                ls=":",
                lw=1.4,
                color="k",
                label=f"{g} (fitted {fit['parameter']} fault)",
            )
        ax.set_ylabel(state_label(s, det.units.get(s)), fontsize=8)
        legend_outside(ax)
        ax.set_title(f"{chr(ord('c') + i)}) {g}", fontsize=9, parse_math=False)


def _title(det, best) -> str:
    if det.alarm is None:
        return f"{det.model}: no alarm"
    text = f"{det.model}: alarm at {det.alarm:.6g} s (dashed), isolated {{{det.isolated}}}"
    if best is not None:
        if best.ci95 is not None:
            value = interval_text(best.value, *best.ci95)
        else:
            value = f"{best.value:.6g}"
        text += f"\nidentified {best.parameter} = {value}"
        text += f" from {best.onset:.6g} s (dash-dot)"
    return text


def detection_png(det) -> bytes:
    """The figure of :func:`plot_detection` as PNG bytes (written by the caller)."""
    fig = plot_detection(det)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()
