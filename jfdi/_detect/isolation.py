"""The isolation decision, vectorised over scenarios: the pattern of state residuals above
their thresholds, matched against the model's signature matrix, gives an isolability class.

Class indices are the decision; labels are only for display: ``"J|La|k"`` (the class's
parameters, sorted, joined by ``|``), ``"unknown"`` for a pattern no signature matches (or an
empty one), ``""`` for a scenario without an alarm. A decision is judged by comparing class
indices, never by splitting a label.

**Several faults at once** (the union rule, :meth:`Isolator.up_to`): the decision's
*hypotheses* are the sets of up to ``max_faults`` distinct classes, the expected pattern of
one the union of its classes' signatures (each family's residuals that any of its faults
lights). A pattern isolates the hypothesis with the fewest faults that explains it (the
parsimonious diagnosis); equally few that explain it are ``unknown``. Hypothesis indices
start with the single classes, in class order, so with ``max_faults = 1`` a hypothesis
index is a class index and the decision is the single-fault one. A hypothesis of several
classes is labelled by its classes' labels joined by ``+`` (``"Le|Re+b"``).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools

import numpy as np

from .._registry import (
    CHANNEL_TARGETS,
    ISOLATING,
    PATTERN_ORDER,
    TARGET_REGISTRY,
    target_names,
)

UNKNOWN = -1  # class index of a pattern no signature matches (or of an empty pattern)
HEALTHY = -2  # class index of the true class of a fault-free scenario


def class_label(c) -> str:
    """The label of an isolability class (a set of parameter names)."""
    return "|".join(sorted(c))


def hypothesis_label(classes) -> str:
    """The label of a hypothesis (classes, in the decision's class order): its classes'
    labels joined by ``+``."""
    return "+".join(class_label(c) for c in classes)


@dataclasses.dataclass(frozen=True)
class Isolator:
    """A model's isolation decision.

    - ``classes``: the isolability classes (sets of parameters), in the table's order.
    - ``signatures``: (class, state) booleans: the states each class's faults touch.
    - ``parameter_class``: the class index of each model parameter (model order).
    """

    classes: tuple[frozenset[str], ...]
    signatures: np.ndarray
    parameter_class: np.ndarray
    # With sensor and actuator faults (:meth:`with_channels`): {channel target: each of its
    # names' class index} (empty: the parametric decision).
    channel_class: dict = dataclasses.field(default_factory=dict)
    # ``exact``: a pattern isolates the class whose signature it equals (Table I's rule);
    # ``subset`` (joint patterns of several families, where a weakly sensitive residual may
    # stay below its threshold): the class with the smallest signature containing the
    # pattern, ``UNKNOWN`` where none does or two such are equally small.
    matching: str = "exact"
    # The largest number of simultaneous faults the decision considers (:meth:`up_to`).
    max_faults: int = 1

    @classmethod
    def of(cls, table, parameter_names) -> Isolator:
        """The decision of an :class:`IsolationTable` for a model with ``parameter_names``."""
        member = {p: i for i, c in enumerate(table.classes) for p in c}
        return cls(
            tuple(table.classes),
            table.signature_matrix(),
            np.asarray([member[p] for p in parameter_names], np.int64),
        )

    @classmethod
    def of_arrs(cls, model) -> tuple[Isolator, tuple[str, ...]]:
        """The ARR isolation decision of a sensed ``model`` and its ARR names (lane order):
        classes ``derive_arrs(model).classes``, each class's signature the ARRs containing
        its parameters."""
        from .._bondgraph.arrs import derive_arrs

        arrs = derive_arrs(model)
        names = arrs.names
        sig = arrs.signatures()
        classes = tuple(arrs.classes)
        table = np.array([[bool(sig[a] & c) for a in names] for c in classes], bool)
        member = {p: i for i, c in enumerate(classes) for p in c}
        pc = np.asarray([member.get(p, -1) for p in model.parameter_names], np.int64)
        return cls(classes, table.reshape(len(classes), len(names)), pc), names

    @classmethod
    def with_channels(cls, table, model) -> Isolator:
        """The decision over every fault kind: classes of parameters, sensors and actuators
        with equal state-residual signatures (``fault_classes``), for studies that draw
        sensor or actuator faults."""
        from .._bondgraph.fault_signatures import fault_classes, fault_signatures

        channel_faults = fault_signatures(model)
        classes = fault_classes(table, channel_faults)
        member = {p: i for i, c in enumerate(classes) for p in c}
        sig = {p: set(table.signatures[p]) for p in table.parameters}
        for faults in channel_faults.values():
            sig |= {k: {s[2:] for s in v[ISOLATING]} for k, v in faults.items()}
        matrix = np.array(
            [[s in sig[sorted(c)[0]] for s in table.states] for c in classes], dtype=bool
        ).reshape(len(classes), len(table.states))
        return cls(
            classes,
            matrix,
            np.asarray([member[p] for p in model.parameter_names], np.int64),
            {
                t: np.asarray([member[s] for s in target_names(t, model)], np.int64)
                for t in CHANNEL_TARGETS
            },
        )

    @classmethod
    def joint(cls, table, model, families: tuple[str, ...], channels: bool) -> Isolator:
        """The decision over the patterns of several families at once: each family's
        components (its registry ``signature``), the families in
        :data:`~jfdi._registry.PATTERN_ORDER` (the feature order :meth:`classify` reads:
        state…, ARR…, R_d); the classes are the faults (parameters, and with ``channels``
        sensors and sources) with equal joint signatures."""
        from .._bondgraph.fault_signatures import family_signature

        sigs = [family_signature(f, model, table, channels) for f in PATTERN_ORDER if f in families]

        def row(hits) -> tuple:
            return tuple(c in hits(s) for s in sigs for c in s.components)

        sig = {p: row(lambda s, p=p: s.parameters[p]) for p in table.parameters}
        for t in CHANNEL_TARGETS if channels else ():
            sig |= {k: row(lambda s, t=t, k=k: s.channels[t][k]) for k in target_names(t, model)}
        groups: dict[tuple, set] = {}
        for k, r in sig.items():
            groups.setdefault(r, set()).add(k)
        classes = tuple(sorted((frozenset(g) for g in groups.values()), key=lambda c: sorted(c)))
        member = {p: i for i, c in enumerate(classes) for p in c}
        matrix = np.array([sig[sorted(c)[0]] for c in classes], dtype=bool)
        channel_class = {
            t: np.asarray([member[x] for x in target_names(t, model)], np.int64)
            for t in (CHANNEL_TARGETS if channels else ())
        }
        return cls(
            classes,
            matrix.reshape(len(classes), -1),
            np.asarray([member[p] for p in model.parameter_names], np.int64),
            channel_class,
            matching="subset",
        )

    @property
    def channels(self) -> bool:
        """Whether this decision covers sensor and actuator faults (:meth:`with_channels`)."""
        return any(c.size for c in self.channel_class.values())

    @property
    def labels(self) -> tuple[str, ...]:
        """The classes' labels."""
        return tuple(class_label(c) for c in self.classes)

    def up_to(self, n: int) -> Isolator:
        """This decision over hypotheses of up to ``n`` simultaneous faults (the union rule:
        module docstring)."""
        return dataclasses.replace(self, max_faults=max(1, int(n)))

    @functools.cached_property
    def hypotheses(self) -> tuple[tuple[int, ...], ...]:
        """The hypotheses as tuples of class indices: the single classes, then the pairs, …
        up to ``max_faults`` classes (combinations in lexicographic order)."""
        n = len(self.classes)
        out: list[tuple[int, ...]] = []
        for k in range(1, min(self.max_faults, n) + 1):
            out += itertools.combinations(range(n), k)
        return tuple(out)

    @functools.cached_property
    def members(self) -> np.ndarray:
        """(hypothesis, class) booleans: the classes each hypothesis holds."""
        m = np.zeros((len(self.hypotheses), len(self.classes)), bool)
        for i, h in enumerate(self.hypotheses):
            m[i, list(h)] = True
        return m

    @functools.cached_property
    def hypothesis_signatures(self) -> np.ndarray:
        """(hypothesis, feature) booleans: the union of its classes' signatures."""
        sig = np.asarray(self.signatures, bool).reshape(len(self.classes), -1)
        return (self.members.astype(np.int64) @ sig.astype(np.int64)) > 0

    @functools.cached_property
    def hypothesis_labels(self) -> tuple[str, ...]:
        return tuple(hypothesis_label([self.classes[i] for i in h]) for h in self.hypotheses)

    @functools.cached_property
    def _hypothesis_index(self) -> dict:
        return {h: i for i, h in enumerate(self.hypotheses)}

    def patterns(self, r_max, thresholds) -> np.ndarray:
        """(scenario, feature) booleans value > threshold; ``r_max`` is (feature, scenario):
        max|r_i| per state (with :meth:`joint`: then the ARRs' statistics and R_d's)."""
        return np.asarray(r_max).T > np.asarray(thresholds)[None, :]

    def classify(self, r_max, thresholds) -> np.ndarray:
        """The isolated hypothesis index of each scenario (``UNKNOWN`` where none matches;
        with ``max_faults = 1`` a class index), decided once per distinct pattern."""
        pattern = self.patterns(r_max, thresholds)
        if pattern.shape[0] == 0 or pattern.shape[1] == 0:
            return np.full(pattern.shape[0], UNKNOWN, np.int64)
        uniq, inv = np.unique(pattern, axis=0, return_inverse=True)
        decided = np.asarray([self._decide(p) for p in uniq], np.int64)
        return decided[np.asarray(inv).reshape(-1)]

    def _decide(self, pattern: np.ndarray) -> int:
        """One pattern's hypothesis. ``exact``: among the hypotheses whose signature equals
        the pattern, the one with the fewest faults; ``subset``: among those whose signature
        contains it, the smallest signature, then the fewest faults. ``UNKNOWN`` for an empty
        pattern, none, or two equally good."""
        if not pattern.any():
            return UNKNOWN
        sig = self.hypothesis_signatures
        faults = self.members.sum(axis=1)
        if self.matching == "exact":
            fits, key = np.all(sig == pattern[None, :], axis=1), faults
        else:
            fits = np.all(~pattern[None, :] | sig, axis=1)  # pattern ⊆ signature
            key = sig.sum(axis=1) * (self.max_faults + 1) + faults
        if not fits.any():
            return UNKNOWN
        key = np.where(fits, key, np.iinfo(np.int64).max)
        best = key.min()
        return int(key.argmin()) if (key == best).sum() == 1 else UNKNOWN

    def true_class(self, param, target=None, channel=None) -> np.ndarray:
        """The class index of each scenario's faulty parameter (index; -1: healthy →
        ``HEALTHY``), or with ``target`` (the target's registry code; -1 healthy) and
        ``channel`` of its faulty sensor or source."""
        param = np.asarray(param)
        out = np.where(param < 0, HEALTHY, self.parameter_class[np.maximum(param, 0)])
        if target is None:
            return out
        target, channel = np.asarray(target), np.maximum(np.asarray(channel), 0)
        for t, classes in self.channel_class.items():
            code = TARGET_REGISTRY[t].code
            if classes.size:
                out = np.where(target == code, classes[np.minimum(channel, classes.size - 1)], out)
        return out

    def true_hypothesis(self, classes) -> np.ndarray:
        """The true hypothesis of each scenario from the class indices of its faults
        (:meth:`true_class` of each fault slot, ``(slot, scenario)``; ``HEALTHY`` where a
        slot has no fault): the set of their distinct classes (``HEALTHY`` without any)."""
        classes = np.atleast_2d(np.asarray(classes))
        if classes.shape[0] == 1:  # one fault: its class (a single class's hypothesis index)
            return classes[0].astype(np.int64)
        out = np.full(classes.shape[1], HEALTHY, np.int64)
        for j in range(classes.shape[1]):
            h = tuple(sorted({int(c) for c in classes[:, j] if c >= 0}))
            if h:
                out[j] = self._hypothesis_index[h]
        return out

    def covers(self, isolated, true) -> np.ndarray:
        """Whether each isolated hypothesis holds every class of the true one (every true
        fault inside the isolated classes: the isolation accuracy's test); false where
        either is ``UNKNOWN`` or ``HEALTHY``."""
        isolated, true = np.asarray(isolated), np.asarray(true)
        ok = (isolated >= 0) & (true >= 0)
        m = self.members
        got, want = m[np.maximum(isolated, 0)], m[np.maximum(true, 0)]
        return ok & np.all(~want | got, axis=-1)

    def label(self, cls, detected=None) -> np.ndarray:
        """Labels of hypothesis (class) indices: the hypothesis's label, ``"unknown"``,
        ``"none"`` (healthy), or ``""`` where ``detected`` is false."""
        cls = np.asarray(cls)
        names = np.asarray(self.hypothesis_labels + ("none", "unknown"), object)
        n = len(self.hypotheses)
        lab = names[np.where(cls >= 0, cls, np.where(cls == HEALTHY, n, -1))]
        return lab if detected is None else np.where(detected, lab, "")

    def class_set(self, cls: int) -> frozenset[str] | None:
        """The hypothesis (class) of index ``cls`` as a set of faults, the union of its
        classes (``None`` for ``UNKNOWN``)."""
        if cls < 0:
            return None
        return frozenset().union(*(self.classes[i] for i in self.hypotheses[cls]))

    def class_sets(self, cls: int) -> tuple[frozenset[str], ...]:
        """The classes of hypothesis ``cls`` (empty for ``UNKNOWN``)."""
        return tuple(self.classes[i] for i in self.hypotheses[cls]) if cls >= 0 else ()
