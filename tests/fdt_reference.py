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

:func:`fdt_sensor_placement` is the structural sensor placement (which candidate De/Df
detectors to add for the isolability, resp. detectability, all of them reach), by brute force
over the candidate subsets; :func:`fdt_sensor_placement_toolbox` is the toolbox's own
algorithm (``SensorPlacementIsolability``), with switches for the two flaws found in it; the
first one's docstring says where and why the two differ.
"""

from __future__ import annotations

import contextlib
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


# -- sensor placement -----------------------------------------------------------------------------


def without_detectors(data: dict) -> dict:
    """The model file with its detectors and their bonds taken away."""
    kind = {n: s["type"] for n, s in data["elements"].items()}
    return {
        **data,
        "elements": {n: s for n, s in data["elements"].items() if s["type"] not in DETECTORS},
        "bonds": [b for b in data["bonds"] if not {kind[b[0]], kind[b[1]]} & set(DETECTORS)],
    }


def junction_candidates(data: dict) -> dict[str, tuple[str, str]]:
    """One candidate ``c_J`` on each junction J no detector reads (a De on a 0-junction, a
    Df on a 1-junction)."""
    kind = {n: s["type"] for n, s in data["elements"].items()}
    read = {j for b in data["bonds"] for j in b if {kind[b[0]], kind[b[1]]} & set(DETECTORS)}
    return {
        f"c_{j}": ("De" if k == "0" else "Df", j)
        for j, k in kind.items()
        if k in ("0", "1") and j not in read
    }


def with_detectors(data: dict, chosen: dict[str, tuple[str, str]]) -> dict:
    """A copy of the model dict with the detectors ``chosen`` ({name: (type, junction)}) added:
    an element ``{"type": type}`` and a bond ``[junction, name]`` each."""
    out = {**data, "elements": dict(data["elements"]), "bonds": list(data["bonds"])}
    for name, (kind, junction) in chosen.items():
        out["elements"][name] = {"type": kind}
        out["bonds"].append([junction, name])
    return out


def candidate_variables(
    data: dict, candidates: dict[str, tuple[str, str]], bond: int = 0
) -> dict[str, str]:
    """The toolbox variable each candidate measures ({candidate: variable}): a De on 0-junction
    j the effort ``e<i>``, a Df on 1-junction j the flow ``f<i>``, ``i`` the junction's power
    bond ``bonds[bond]`` (its bonds in, then out, in file order; ``bond=0`` is the variable
    the reference's own detector equation reads; every bond of j carries the same value).
    Refused (ValueError): a name the model already has, a type other than De/Df, a De off a
    0-junction or a Df off a 1-junction, two candidates on the same variable."""
    elements = data["elements"]
    kind = {name: spec["type"] for name, spec in elements.items()}
    power = [
        (s, d) for s, d in data["bonds"] if kind[s] not in DETECTORS and kind[d] not in DETECTORS
    ]
    out: dict[str, str] = {}
    for name, (det, junction) in candidates.items():
        if name in elements:
            raise ValueError(f"candidate {name!r}: the model already has an element of that name")
        want = {"De": "0", "Df": "1"}.get(det)
        if want is None:
            raise ValueError(f"candidate {name!r}: type {det!r} is not De or Df")
        if kind.get(junction) != want:
            raise ValueError(f"candidate {name!r}: a {det} needs a {want}-junction: {junction!r}")
        ins = [i for i, b in enumerate(power) if b[1] == junction]
        outs = [i for i, b in enumerate(power) if b[0] == junction]
        bonds = ins + outs
        out[name] = f"{'e' if det == 'De' else 'f'}{bonds[bond]}"
    by_var: dict[str, list[str]] = {}
    for name, var in out.items():
        by_var.setdefault(var, []).append(name)
    for var, names in by_var.items():
        if len(names) > 1:
            raise ValueError(f"candidates {sorted(names)} both measure {var}")
    return out


def _minimal(sets) -> list[list[str]]:
    """The inclusion-minimal ones of ``sets`` (duplicates dropped), as sorted lists sorted by
    (size, names)."""
    distinct = {frozenset(s) for s in sets}
    keep = [s for s in distinct if not any(t < s for t in distinct)]
    return sorted((sorted(s) for s in keep), key=lambda s: (len(s), s))


def fdt_sensor_placement(
    data: dict, candidates: dict[str, tuple[str, str]], *, toolbox_reading: bool = False
) -> dict:
    """Structural sensor placement: which of the ``candidates`` to install.

    ``candidates``: {sensor name: ("De" | "Df", junction name)}. The model's own detectors in
    ``data`` stay installed; new sensors are fault-free. **Returns** ``{"isolation": [...],
    "detection": [...], "max_classes": [...]}``: ``max_classes`` the :func:`fdt_isolability`
    classes with every candidate installed (a sorted list of sorted parameter lists);
    ``detection`` every inclusion-minimal candidate set (a sorted list of names) with the
    :func:`fdt_detectable` set of every candidate; ``isolation`` every minimal set with the
    classes *and* the detectable set of every candidate; both sorted by (size, names).
    ``[[]]``: nothing to install (the model's own detectors reach it already, or no candidate
    adds anything). Adding a fault-free sensor never takes an equation out of M+, so all the
    candidates together reach the most that can be reached.

    Computed by brute force: every subset of the candidates added to the model dict
    (:func:`with_detectors`). *Isolation includes detection*: classes alone do not tell a
    group of undetectable parameters from a detected class of non-isolable ones (the series
    RLC circuit is one class {C1, L1, R1} with and without its current sensor: by classes
    alone, the empty set would do); the toolbox too builds every isolation solution on a
    detection solution.

    **The toolbox's own algorithm** (:func:`fdt_sensor_placement_toolbox`, Krysander & Frisk
    2008), read in ``SensorPlacement.py`` and ``MHS.py`` (0.12.5), disagrees with this in
    three ways. The first two are flaws, fixed there by switches (both on by default):

    * ``SensPlaceM0`` keeps, in the just-determined part, the detectability sets (a fault's
      block and the blocks computed from it) of the *maximal* fault blocks only (no other
      fault block computed from them): a lower fault's set is a subset of the upper one's, so
      hitting it detects both. ``DetectabilitySets`` then intersects the kept sets with the
      possible locations P and drops the empty ones as unreachable. Where the kept lower set
      misses P, the dropped upper set, which may meet P, is lost. The DC motor (candidates
      ia, w, ie): decoupling Ra with w installed, La's set {e1, e2, φ_a, dφ_a} misses P and
      J's, which holds the armature current, was dropped, so the toolbox finds {w, ie}
      enough; but {w, ie} leaves {J, La, Ra, b, k} one class and only {ia, w, ie} gives
      {J, b}, {La, Ra}, {k}. Switch ``every_fault_block``.
    * It reads each fault from one equation (``np.where(F[:, fi])[0][0]``, here the first);
      a TF or GY modulus enters both port relations. A flow source on a TF (Sf → TF → 1
      with I, R and a Df): only the flow relation is redundant; the effort relation, always
      just-determined, is the one read, so the modulus is found undetectable by any sensor.
      Switch ``split_faults``: a fault in several equations becomes an unknown ``d_<fault>``
      there and one equation ``d_<fault> = fault``; exact for detectability (the new
      equation is in M+ iff one of the fault's equations is). The TF needs both switches:
      split alone, the new equation's set is dropped the first way (below R's and L's).
    * Its isolability, even so fixed, is another reading. (a) It asks every pair one way
      (fault i isolable from j: i detectable without j's equation), and the isolability
      matrix of :func:`fdt_isolability` can grow, one way, after the classes are reached.
      (b) It decouples a split fault by leaving ``d_<fault>`` free in its port relations,
      where ``IsolabilityAnalysis`` and :func:`fdt_isolability` remove them: a free ``d``
      leaves their power balance e1·f1 = e2·f2, whatever the modulus, which no MSO of the
      reference's structure (the fault in both relations) shows decoupled. A chain Sf → 0
      (C0, De) → TF m1 → 1 (I1) → TF m2 → 0 (C2) with candidates q1 (Df on the 1) and h2
      (De on the last 0): the toolbox finds {h2} enough, m1 isolable from m2 through m2's
      power balance (a valid residual: m2 cancels from it); here every MSO with m1 has m2
      ({C0}, {C2}, {I1}, {m1, m2}), q1 alone leaves {C2, I1, m2}, and only {q1, h2} gives
      five classes. Both differences need a TF or GY: without one, both readings gave the
      same sets on every random model tried (some 600 of ``tests/strategies.py``, up to four
      junctions, a candidate on each junction without a detector).

    ``toolbox_reading=True`` is the brute force in the toolbox's reading: a candidate set
    reaches the isolation of all candidates when the toolbox's ``IsolabilityAnalysis`` of
    the model with every fault in one equation (``d_<fault>``, as above) and
    :func:`fdt_detectable` are those of all candidates. It equals
    :func:`fdt_sensor_placement_toolbox` (fixed) on every random model tried: the three
    differences are all there is. The default, which this reference defends, is the
    reading of :func:`fdt_isolability` and :func:`fdt_mso_classes`, the classes jfdi's ARR
    classes are held to: a placement reference for ``jfdi place`` must reach those.

    A model with an underdetermined part (which the toolbox's placement refuses) is answered
    all the same: M+ and the classes are defined there too.
    """
    candidate_variables(data, candidates)  # the same refusals as the toolbox way
    names = sorted(candidates)
    reached = {}
    for mask in range(1 << len(names)):
        chosen = {n: candidates[n] for k, n in enumerate(names) if mask >> k & 1}
        model = with_detectors(data, chosen)
        if toolbox_reading:
            split = _one_equation_per_fault(fdt_model(model))
            isolation = np.asarray(split.IsolabilityAnalysis(), dtype=bool).tobytes()
        else:
            isolation = fdt_isolability(model)[2]
        reached[frozenset(chosen)] = (isolation, fdt_detectable(model))
    full = reached[frozenset(names)]
    return {
        "isolation": _minimal(s for s, got in reached.items() if got == full),
        "detection": _minimal(s for s, (_, d) in reached.items() if d == full[1]),
        "max_classes": fdt_isolability(with_detectors(data, candidates))[2],
    }


def _one_equation_per_fault(model):
    """The structural model with each fault in one equation: a fault ``f`` in several
    equations is replaced there by a new unknown ``d_<f>``, and one equation ``d_<f> = f``
    added (the toolbox's sensor placement reads a fault from its first equation only)."""
    fdt = _fdt()
    X, F, Z, x = model.X.copy(), model.F.copy(), model.Z.copy(), list(model.x)
    for j, fv in enumerate(model.f):
        rows = np.flatnonzero(F[:, j])
        if len(rows) < 2:
            continue
        col = np.zeros((X.shape[0], 1), dtype=X.dtype)
        col[rows, 0] = 1
        X = np.hstack((X, col))
        x.append(f"d_{fv}")
        F[rows, j] = 0
        X = np.vstack((X, np.eye(1, X.shape[1], X.shape[1] - 1, dtype=X.dtype)))
        F = np.vstack((F, np.eye(1, F.shape[1], j, dtype=F.dtype)))
        Z = np.vstack((Z, np.zeros((1, Z.shape[1]), dtype=Z.dtype)))
    return fdt.DiagnosisModel(
        {"type": "MatrixStruc", "X": X, "F": F, "Z": Z, "x": x, "f": model.f, "z": model.z},
        name=model.name,
    )


@contextlib.contextmanager
def _every_fault_block():
    """The toolbox's ``SensPlaceM0`` with the detectability set of every fault block of the
    just-determined part, not of the maximal ones only (see :func:`fdt_sensor_placement`)."""
    import faultdiagnosistoolbox.SensorPlacement as sp

    def every(X, F):
        dm = sp.GetDMParts(X)
        order = sp.BlockAndFaultOrder(X, F, dm)["blockorder"]
        first = {int(np.flatnonzero(F[:, j])[0]) for j in range(F.shape[1])}
        blocks = [b for b, blk in enumerate(dm.M0) if first & {int(e) for e in blk.row}]
        return [sp.FbDetectability(order, b, dm) for b in blocks]

    shipped = sp.SensPlaceM0
    sp.SensPlaceM0 = every
    try:
        yield
    finally:
        sp.SensPlaceM0 = shipped


def fdt_sensor_placement_toolbox(
    data: dict,
    candidates: dict[str, tuple[str, str]],
    *,
    every_fault_block: bool = True,
    split_faults: bool = True,
    bond: int = 0,
) -> dict:
    """:func:`fdt_sensor_placement` by the toolbox's own algorithm: the candidates' variables
    (:func:`candidate_variables`, ``bond`` picks which of the junction's bonds) as
    ``PossibleSensorLocations``, ``SensorLocationsWithFaults()`` (new sensors fault-free),
    then ``SensorPlacementIsolability()`` (full isolability asked for: the toolbox drops the
    pairs no sensor in P can separate, so its sets reach the maximal isolability within P)
    and ``SensorPlacementDetectability()``; ``max_classes`` is :func:`fdt_isolability` with
    every candidate installed. The returned sets are indices into ``model.x``, mapped back to
    candidate names. An empty detectability answer means every fault is detected already,
    an empty hitting set (``[[]]``) that nothing is needed or nothing helps: ``[[]]`` both.
    The isolability answer (one hitting-set run per detectability solution, only duplicates
    removed) is reduced to its minimal sets.

    ``every_fault_block`` and ``split_faults`` fix the two flaws of the shipped algorithm;
    both off: the toolbox as shipped. Fixed, it still reads isolability its own way (see
    :func:`fdt_sensor_placement`, and its ``toolbox_reading``). Refused
    (ValueError) like :func:`candidate_variables`, and where the model has an underdetermined
    part (the toolbox prints and returns None there).
    """
    var_of = candidate_variables(data, candidates, bond)
    name_of = {v: n for n, v in var_of.items()}
    model = fdt_model(data)
    if split_faults:
        model = _one_equation_per_fault(model)
    if model.IsUnderdetermined():
        raise ValueError(f"model {data.get('name', '')!r} has an underdetermined part")
    if var_of:
        model.PossibleSensorLocations(list(var_of.values()))
    else:  # the toolbox reads x[0] to tell names from indices
        model.P = np.array([], dtype=np.int64)
    # Every candidate maps to a variable and back (PossibleSensorLocations drops unknown names).
    if sorted(model.x[int(k)] for k in model.P) != sorted(var_of.values()):
        raise AssertionError(f"sensor locations {list(model.P)}: not the candidates' {var_of}")
    model.SensorLocationsWithFaults()

    def names(idx_sets):
        return [[name_of[model.x[int(k)]] for k in s] for s in idx_sets]

    with _every_fault_block() if every_fault_block else contextlib.nullcontext():
        _, detection = model.SensorPlacementDetectability()
        _, isolation = model.SensorPlacementIsolability()
    return {
        "isolation": _minimal(names(isolation)) if len(isolation) else [[]],
        "detection": _minimal(names(detection)) if len(detection) else [[]],
        "max_classes": fdt_isolability(with_detectors(data, candidates))[2],
    }
