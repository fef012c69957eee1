"""The rule every figure follows, in one place: delays on log axes; false-alarm rates on log
axes where the target is ≤ 1 %; a count with every rate and median; an estimate from fewer
than ``FEW`` events hatched grey and labelled ``FEW_LABEL``; a unit on every physical axis
(the state's declared unit, else its energy variable's SI default: ``state_units``); Greek
names where a state is named after a Greek letter (``phi_a`` → ``φ_a``)."""

from __future__ import annotations

import functools
import math

import numpy as np

FEW = 10  # fewer events than this: the estimate is drawn hatched and labelled FEW_LABEL
FEW_LABEL = f"n < {FEW}"
FEW_HATCH = "////"
FEW_COLOUR = "0.82"
LOG_FA_TARGET = 0.01  # a false-alarm axis is logarithmic where the target is at most this

_GREEK = (
    "alpha beta gamma delta epsilon zeta eta theta iota kappa lambda mu nu xi omicron pi rho "
    "sigma tau upsilon phi chi psi omega"
).split()
GREEK = {n: chr(0x3B1 + i + (i > 16)) for i, n in enumerate(_GREEK)}  # skips final sigma
GREEK |= {n.capitalize(): chr(0x391 + i + (i > 16)) for i, n in enumerate(_GREEK)}


def greek(name: str) -> str:
    """``name`` with a leading Greek letter's name written as the letter (``phi_a`` → ``φ_a``,
    ``omega`` → ``ω``); other names unchanged."""
    head, sep, tail = name.partition("_")
    return GREEK[head] + sep + tail if head in GREEK else name


def state_label(name: str, unit: str | None) -> str:
    """An axis label for a state: its Greek name and unit, ``φ_a (Wb)``."""
    return f"{greek(name)} ({unit or 'SI'})"


def model_units(model) -> dict[str, str]:
    """{state: unit} of a model (:meth:`state_units`; "SI" where a model has none)."""
    units = getattr(model, "state_units", None)
    values = units() if units is not None else ("SI",) * len(model.state_names)
    return dict(zip(model.state_names, values, strict=True))


def few(n) -> bool:
    """Whether an estimate from ``n`` events is too few to trust."""
    return n is not None and 0 < n < FEW


def counted(text: str, n) -> str:
    """``text`` with its count (``0.93 (n=140)``)."""
    return f"{text} (n={n})"


def bars(ax, x, values, n, width, colour, label=None, fmt="{:.2f}"):
    """Bars of ``values``, each with its count ``n`` printed above it (``none`` where the
    value is missing), those from fewer than FEW events hatched grey (:func:`few_legend`)."""
    values = np.asarray([np.nan if v is None else v for v in values], float)
    heights = np.where(np.isfinite(values), values, 0.0)
    faces = [FEW_COLOUR if few(k) else colour for k in n]
    drawn = ax.bar(x, heights, width, color=faces, edgecolor=colour, lw=0.6, label=label)
    for patch, k, v, xv in zip(drawn.patches, n, values, x, strict=True):
        if few(k):
            patch.set_hatch(FEW_HATCH)
            patch.set_gid("few")
        text = f"{fmt.format(v)}\nn={k}" if np.isfinite(v) else f"none\nn={k}"
        y = v if np.isfinite(v) else _floor(ax)
        at = {"xytext": (0, 2), "textcoords": "offset points", "ha": "center", "va": "bottom"}
        ax.annotate(text, (xv, y), fontsize=6, linespacing=0.95, **at)
    return drawn


def _floor(ax) -> float:
    return ax.get_ylim()[0] if ax.get_yscale() == "log" else 0.0


def few_legend(ax, handles=None, **kw):
    """A legend with a hatched-grey entry ``FEW_LABEL`` added (where any patch is marked)."""
    from matplotlib.patches import Patch

    handles = list(handles if handles is not None else ax.get_legend_handles_labels()[0])
    marked = any(p.get_gid() == "few" for p in ax.patches)
    if marked:
        handles.append(
            Patch(facecolor=FEW_COLOUR, edgecolor="0.4", hatch=FEW_HATCH, label=FEW_LABEL)
        )
    return ax.legend(handles=handles, **kw) if handles else None


@functools.cache
def _plain_log_formatter():
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):
        """matplotlib's choice of log ticks to label, each labelled as a plain number."""

        def __call__(self, x, pos=None):
            return super().__call__(x, pos) and self.fix_minus(f"{x:g}")

    return Plain


def log_axis(ax, axis: str = "y") -> None:
    """A logarithmic axis whose ticks read as plain numbers (``0.01``, ``0.2``, ``1``, ``1e-05``),
    on matplotlib's own choice of ticks to label. Its default labels are mathtext (``10⁻²``),
    whose parser a fresh process must build first: most of a report's log axes' cost
    (measured: benchmarks/README.md)."""
    plain = _plain_log_formatter()
    getattr(ax, f"set_{axis}scale")("log")
    part = getattr(ax, f"{axis}axis")
    part.set_major_formatter(plain())
    part.set_minor_formatter(plain(labelOnlyBase=False))


def log_delay_axis(ax, values=(), axis: str = "y", label: str = "detection delay (s)"):
    """A logarithmic delay axis (seconds) spanning the finite positive ``values``."""
    v = np.asarray([np.nan if x is None else x for x in values], float)
    v = v[np.isfinite(v) & (v > 0)]
    lo, hi = (v.min() / 3, v.max() * 6) if v.size else (1e-3, 1.0)
    log_axis(ax, axis)
    getattr(ax, f"set_{axis}lim")(lo, hi)
    getattr(ax, f"set_{axis}label")(label)


def delay_bins(delays, per_decade: int = 6) -> np.ndarray:
    """Log-spaced histogram edges over the positive ``delays`` (``per_decade`` bins a
    decade)."""
    d = np.asarray(delays, float)
    d = d[np.isfinite(d) & (d > 0)]
    if not d.size:
        return np.logspace(-3, 0, 3 * per_decade + 1)
    lo, hi = math.floor(np.log10(d.min()) * per_decade), math.ceil(np.log10(d.max()) * per_decade)
    return 10.0 ** (np.arange(lo, max(hi, lo + 1) + 1) / per_decade)


def fa_axis(ax, target, n_healthy: int, axis: str = "x", label: str = "false-alarm rate"):
    """A false-alarm axis: logarithmic where ``target`` ≤ LOG_FA_TARGET, down to half of one
    healthy run's share (``fa_floor``: where a rate of 0 is drawn); else linear 0 to 1.
    Returns the floor (0 on a linear axis)."""
    if target is None or target > LOG_FA_TARGET:
        getattr(ax, f"set_{axis}lim")(-0.01, 1.01)
        getattr(ax, f"set_{axis}label")(label)
        return 0.0
    floor = fa_floor(n_healthy)
    log_axis(ax, axis)
    getattr(ax, f"set_{axis}lim")(floor * 0.8, 1.05)
    getattr(ax, f"set_{axis}label")(f"{label} (log; 0 drawn at {floor:.2g})")
    return floor


def fa_floor(n_healthy: int) -> float:
    return 0.5 / max(int(n_healthy), 1)


def interval_text(value: float, lo: float, hi: float) -> str:
    """``value (95 %: lo to hi)`` with decimals down to a twentieth of the interval's width
    (at least 3 significant digits), so the three numbers read apart: ``1.000002 (95 %:
    0.999985 to 1.000019)``."""
    width, mag = abs(hi - lo), abs(value)
    if not (math.isfinite(width) and math.isfinite(value) and width > 1e-9 * mag > 0):
        return f"{value:.6g} (95 %: {lo:.6g} to {hi:.6g})"
    places = max(math.ceil(-math.log10(width / 20)), 2 - math.floor(math.log10(mag)))
    if 1e-3 <= mag < 1e6:
        a, v, b = (f"{x:.{max(places, 0)}f}" for x in (lo, value, hi))
    else:
        sig = min(15, max(3, places + math.floor(math.log10(mag)) + 1))
        a, v, b = (f"{x:.{sig}g}" for x in (lo, value, hi))
    return f"{v} (95 %: {a} to {b})"


def symlog_axis(ax, linthresh: float, values, axis: str = "y"):
    """A symmetric log axis, linear within ±``linthresh``, with ticks only at 0, ±linthresh
    and at most three decades a side above it, spaced so no two labels print over each
    other."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    v = np.asarray(values, float)
    top = np.nanmax(np.abs(v)) if v.size and np.isfinite(v).any() else linthresh
    getattr(ax, f"set_{axis}scale")("symlog", linthresh=linthresh, linscale=1.5)
    low = math.log10(linthresh)
    last = math.ceil(math.log10(max(top, linthresh)))
    step = max(1, math.ceil((last - low) / 3))  # decades between labels
    first = math.ceil(low + 0.75 * step)  # clear of the threshold's own label
    mags = [linthresh, *(10.0**k for k in range(first, last + 1, step))]
    ticks = sorted({0.0, *mags, *(-m for m in mags)})
    part = getattr(ax, f"{axis}axis")
    part.set_major_locator(FixedLocator(ticks))
    part.set_minor_locator(NullLocator())
    part.set_major_formatter(FuncFormatter(lambda x, _: _tick(x)))
    ax.tick_params(axis=axis, labelsize=8)


def _tick(x: float) -> str:
    if x == 0:
        return "0"
    if 1 <= abs(x) < 1e5:
        return f"{x:.0f}"
    if 1e-4 <= abs(x) < 1:
        return f"{x:.2g}"
    return f"{x:.0e}".replace("e+0", "e").replace("e-0", "e-")


def legend_outside(ax, **kw):
    """The axes' legend to the right of it, clear of the data."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, **kw)
