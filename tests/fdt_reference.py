"""An independent structural reference for the analytical redundancy relations (ARRs) of a bond
graph with detectors: faultdiagnosistoolbox (Frisk, Krysander, Åslund; Linköping).

Nothing of jfdi is used: the model file (a dict from ``tomllib``) is turned here, element by
element, into the toolbox's symbolic ``DiagnosisModel``:

* unknown variables: the effort ``e<i>`` and flow ``f<i>`` of every power bond ``i`` (bonds
  numbered in file order, detector bonds left out), every storage state ``x_<state>`` and its
  derivative ``dx_<state>`` (and ``df<i>`` for a detector with ``derivative = true``);
* known variables: source values ``u_<source>`` and detector readings ``y_<detector>``;
* equations (sympy expressions ``= 0`` or ``fdt.DiffConstraint``), each named for debugging:
  a source sets its bond's effort (Se) or flow (Sf); R: e = R·f; I: e = dx, f = x/I, dx = d/dt x;
  C: f = dx, e = x/C, dx = d/dt x; TF: e1 = m·e2, f2 = m·f1; GY: e1 = r·f2, e2 = r·f1 (bond 1
  points in, bond 2 out; ``modulated_by``: the modulus is value × that state); a 0-junction:
  one common effort (n − 1 equalities) and flows summing to zero (+ for bonds pointing in);
  a 1-junction: one common flow and efforts summing to zero; a De (on a 0-junction) reads the
  common effort, a Df (on a 1-junction) the common flow, or its rate of change with
  ``derivative = true``;
* faults: one fault signal ``f_<parameter>`` per parameter (R, I, C, TF, GY element), added to
  every equation that parameter enters (R: its one relation; I/C: the constitutive relation
  f = x/I or e = x/C; TF/GY: both port relations). Sources and detectors get no fault.

:func:`fdt_isolability` runs the toolbox's structural single-fault isolability analysis
(``IsolabilityAnalysis(causality='mixed')``) and groups the parameters into classes;
:func:`fdt_msos` lists the minimal structurally overdetermined (MSO) sets with their faults,
and, per MSO, the parameters that cancel from it analytically (a modulus θ of a TF/GY whose
modulating state enters the MSO only as θ·x): there the toolbox's structural view is
optimistic, and ``analytic=True`` in :func:`fdt_mso_classes` gives the exact classes.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import sympy as sym

DETECTORS = ("De", "Df")
PARAMETRIC = ("R", "I", "C", "TF", "GY")


@dataclasses.dataclass
class Reference:
    """The toolbox model and what it was built from: ``names[k]`` names equation ``k`` (e.g.
    ``"R:Ra"``, ``"1:1a flows"``, ``"Df:w"``), ``faults`` maps fault variable → parameter,
    ``bonds[i]`` is power bond ``i`` as ``(source, target)``, ``lumps`` maps each two-port
    modulated by a state to ``(its equations, the state's unknown)``."""

    model: Any
    names: list[str]
    faults: dict[str, str]
    bonds: list[tuple[str, str]]
    lumps: dict[str, tuple[list[int], str]]


def _fdt():
    import faultdiagnosistoolbox as fdt

    return fdt


def fdt_reference(data: dict) -> Reference:
    """Build the toolbox model of a parsed model file (see the module docstring)."""
    fdt = _fdt()
    elements: dict[str, dict] = data["elements"]
    kind = {name: spec["type"] for name, spec in elements.items()}
    power: list[tuple[str, str]] = []
    detector_of: dict[str, list[str]] = {}  # junction -> detectors attached to it
    for src, dst in data["bonds"]:
        if kind[src] in DETECTORS or kind[dst] in DETECTORS:
            det, junction = (src, dst) if kind[src] in DETECTORS else (dst, src)
            detector_of.setdefault(junction, []).append(det)
        else:
            power.append((src, dst))
    e = [sym.Symbol(f"e{i}") for i in range(len(power))]
    f = [sym.Symbol(f"f{i}") for i in range(len(power))]
    x_names = [str(s) for s in (*e, *f)]
    z_names: list[str] = []
    f_names: list[str] = []
    faults: dict[str, str] = {}
    rels: list = []
    names: list[str] = []
    lumps: dict[str, tuple[list[int], str]] = {}

    def rel(name, expr):
        names.append(name)
        rels.append(expr)

    def ins(n):
        return [i for i, b in enumerate(power) if b[1] == n]

    def outs(n):
        return [i for i, b in enumerate(power) if b[0] == n]

    def state(s):
        return sym.Symbol(f"x_{s}")

    for name, spec in elements.items():
        t = spec["type"]
        fault = 0
        if t in PARAMETRIC:
            fault = sym.Symbol(f"f_{name}")
            f_names.append(str(fault))
            faults[str(fault)] = name
        par = sym.Symbol(f"P_{name}", positive=True)
        if t in ("Se", "Sf"):
            (b,) = outs(name)
            u = sym.Symbol(f"u_{name}")
            z_names.append(str(u))
            rel(f"{t}:{name}", (e if t == "Se" else f)[b] - u)
        elif t == "R":
            (b,) = ins(name)
            rel(f"R:{name}", e[b] - par * f[b] + fault)
        elif t in ("I", "C"):
            (b,) = ins(name)
            s = spec.get("state", name)
            x, dx = state(s), sym.Symbol(f"dx_{s}")
            x_names += [str(x), str(dx)]
            # I: e = dp/dt, f = p/I.  C: f = dq/dt, e = q/C.
            rate, co = (e[b], f[b]) if t == "I" else (f[b], e[b])
            rel(f"{t}:{name} rate", rate - dx)
            rel(f"{t}:{name}", co - x / par + fault)
            rel(f"{t}:{name} d/dt", fdt.DiffConstraint(str(dx), str(x)))
        elif t in ("TF", "GY"):
            (b1,) = ins(name)
            (b2,) = outs(name)
            m = par * (state(spec["modulated_by"]) if "modulated_by" in spec else 1)
            if "modulated_by" in spec:
                lumps[name] = ([len(rels), len(rels) + 1], str(state(spec["modulated_by"])))
            if t == "TF":
                rel(f"TF:{name} efforts", e[b1] - m * e[b2] + fault)
                rel(f"TF:{name} flows", f[b2] - m * f[b1] + fault)
            else:
                rel(f"GY:{name} port 1", e[b1] - m * f[b2] + fault)
                rel(f"GY:{name} port 2", e[b2] - m * f[b1] + fault)
        elif t in ("0", "1"):
            bonds = ins(name) + outs(name)
            common, summed = (e, f) if t == "0" else (f, e)
            for k, b in enumerate(bonds[1:]):
                rel(f"{t}:{name} equal {k + 1}", common[bonds[0]] - common[b])
            rel(
                f"{t}:{name} sum",
                sum(summed[b] for b in ins(name)) - sum(summed[b] for b in outs(name)),
            )
            for det in detector_of.get(name, []):
                dspec = elements[det]
                want = "De" if t == "0" else "Df"
                if dspec["type"] != want:
                    raise ValueError(f"{dspec['type']} {det!r} on a {t}-junction {name!r}")
                y = sym.Symbol(f"y_{det}")
                z_names.append(str(y))
                read = common[bonds[0]]
                if dspec.get("derivative", False):
                    dread = sym.Symbol(f"d{read}")
                    x_names.append(str(dread))
                    rel(f"{want}:{det} d/dt", fdt.DiffConstraint(str(dread), str(read)))
                    read = dread
                rel(f"{want}:{det}", y - read)
        elif t not in DETECTORS:
            raise ValueError(f"element {name!r}: unknown type {t!r}")
    for junction, dets in detector_of.items():
        if kind[junction] not in ("0", "1"):
            raise ValueError(f"detector {dets[0]!r} is not on a junction ({junction!r})")
    model = fdt.DiagnosisModel(
        {"type": "Symbolic", "x": x_names, "f": f_names, "z": z_names, "rels": rels},
        name=data.get("name", ""),
    )
    return Reference(model, names, faults, power, lumps)


def fdt_model(data: dict):
    """The toolbox's ``DiagnosisModel`` of a parsed model file."""
    return fdt_reference(data).model


@dataclasses.dataclass(frozen=True)
class Mso:
    """One MSO set: its equation names, its structural fault set (the toolbox's view), and the
    parameters that cancel from it analytically: a TF/GY modulus θ whose modulating state x
    enters the MSO only through θ's own two port equations, where θ and x only appear as the
    product θ·x (one unknown, so a change of θ is absorbed by x)."""

    equations: tuple[str, ...]
    faults: tuple[str, ...]
    cancelled: tuple[str, ...]

    @property
    def analytic(self) -> tuple[str, ...]:
        return tuple(p for p in self.faults if p not in self.cancelled)


def fdt_msos(data: dict) -> list[Mso]:
    """The MSO sets (``model.MSO()``) with their fault sets, sorted by fault set."""
    ref = fdt_reference(data)
    X, F = ref.model.X, ref.model.F
    out = []
    for mso in ref.model.MSO():
        rows = set(int(k) for k in mso)
        hit = np.any(F[list(rows), :], axis=0)
        faults = sorted(ref.faults[fv] for fv, h in zip(ref.model.f, hit, strict=True) if h)
        cancelled = []
        for name, (eqs, x) in ref.lumps.items():
            col = ref.model.x.index(x)
            uses = {k for k in rows if X[k, col]}
            if name in faults and uses and uses <= set(eqs):
                cancelled.append(name)
        out.append(
            Mso(
                tuple(sorted(ref.names[k] for k in rows)),
                tuple(faults),
                tuple(sorted(cancelled)),
            )
        )
    return sorted(out, key=lambda m: (m.faults, m.equations))


def fdt_mso_fault_sets(data: dict, analytic: bool = False) -> list[list[str]]:
    """The distinct fault sets of the MSO sets (``analytic``: less the cancelled parameters),
    sorted by size, then by name."""
    sets = {m.analytic if analytic else m.faults for m in fdt_msos(data)}
    return [list(s) for s in sorted(sets, key=lambda s: (len(s), s))]


def fdt_mso_classes(data: dict, analytic: bool = False) -> list[list[str]]:
    """Classes from the fault signatures over all MSO sets (``analytic``: less the cancelled
    parameters): parameters with the same signature, those in no MSO as one group."""
    sets = [set(m.analytic if analytic else m.faults) for m in fdt_msos(data)]
    params = [p for p, spec in data["elements"].items() if spec["type"] in PARAMETRIC]
    groups: dict[tuple, list[str]] = {}
    for p in params:
        groups.setdefault(tuple(p in s for s in sets), []).append(p)
    return sorted(sorted(g) for g in groups.values())


def fdt_detectable(data: dict, causality: str = "mixed") -> list[str]:
    """Parameters whose fault is structurally detectable: one of the fault's equations lies in
    the overdetermined part M+ (``dmperm.Mplus``). (The toolbox's own
    ``DetectabilityAnalysis`` assumes one equation per fault.)"""
    import faultdiagnosistoolbox.dmperm as dmperm

    ref = fdt_reference(data)
    plus = set(int(k) for k in dmperm.Mplus(ref.model.X, causality=causality))
    return sorted(
        ref.faults[fv]
        for j, fv in enumerate(ref.model.f)
        if plus & set(int(k) for k in np.flatnonzero(ref.model.F[:, j]))
    )


def fdt_isolability(
    data: dict, causality: str = "mixed"
) -> tuple[list[str], np.ndarray, list[list[str]]]:
    """Structural single-fault isolability by the toolbox.

    **Returns** ``(names, IM, classes)``: ``names`` the parameters, in the model's fault order;
    ``IM[i, j]`` (bool) is True when a fault on ``names[i]`` is isolable from one on
    ``names[j]`` (a test is sensitive to i and not to j); ``classes`` the parameters grouped by
    mutual non-isolability (a sorted list of sorted lists), the undetectable ones in one group.

    The toolbox's convention is the other way round, whatever its docstring says: its
    ``IsolabilityAnalysis`` starts from ones and, for each fault j, zeroes ``im[i, j]`` for
    every fault i still in M+ once j's equations are removed, so ``im[i, j] = 1`` means i is
    NOT isolable from j (the diagonal is 1). ``IM`` here is its negation. An undetectable
    fault is isolable from nothing, so undetectable faults are mutually non-isolable and come
    out as one class; the detectable/undetectable split is checked against
    :func:`fdt_detectable` all the same.
    """
    ref = fdt_reference(data)
    names = [ref.faults[fv] for fv in ref.model.f]
    not_isolable = np.asarray(ref.model.IsolabilityAnalysis(causality=causality), dtype=bool)
    im = ~not_isolable
    detectable = set(fdt_detectable(data, causality))
    same = not_isolable & not_isolable.T
    classes: list[list[str]] = []
    seen: set[int] = set()
    for i in range(len(names)):
        if i in seen:
            continue
        group = [j for j in range(len(names)) if same[i, j]]
        # Mutual non-isolability must be an equivalence here (a partition into classes).
        for j in group:
            if sorted(np.flatnonzero(same[j])) != group:
                raise AssertionError(f"non-isolability is not transitive at {names[j]!r}")
        if len({names[j] in detectable for j in group}) != 1:
            raise AssertionError(f"class {[names[j] for j in group]} mixes detectabilities")
        seen.update(group)
        classes.append(sorted(names[j] for j in group))
    return names, im, sorted(classes)


def load(path) -> dict:
    """A model file, parsed."""
    import tomllib

    with open(path, "rb") as fh:
        return tomllib.load(fh)
