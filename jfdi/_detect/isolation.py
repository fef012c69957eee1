"""The isolation decision, vectorised over scenarios: the pattern of isolation residuals above
their thresholds, matched against the model's signature matrix, gives an isolability class.

Class indices are the decision; labels are only for display: ``"J|La|k"`` (the class's
parameters, sorted, joined by ``|``), ``"unknown"`` for a pattern no signature matches (or an
empty one), ``""`` for a scenario without an alarm. A decision is judged by comparing class
indices, never by splitting a label.
"""

from __future__ import annotations

import dataclasses

import numpy as np

UNKNOWN = -1  # class index of a pattern no signature matches (or of an empty pattern)
HEALTHY = -2  # class index of the true class of a fault-free scenario


def class_label(c) -> str:
    """The label of an isolability class (a set of parameter names)."""
    return "|".join(sorted(c))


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
    # With sensor and actuator faults (:meth:`with_channels`): each sensor's and source's
    # class index (empty: the parametric decision).
    sensor_class: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    actuator_class: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    # ``exact``: a pattern isolates the class whose signature it equals (Table I's rule);
    # ``subset`` (joint patterns of several families, where a weakly sensitive residual may
    # stay below its threshold): the class with the smallest signature containing the
    # pattern, ``UNKNOWN`` where none does or two such are equally small.
    matching: str = "exact"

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
    def with_channels(cls, table, model) -> Isolator:
        """The decision over every fault kind: classes of parameters, sensors and actuators
        with equal state-residual signatures (``fault_classes``), for studies that draw
        sensor or actuator faults."""
        from .._bondgraph.fault_signatures import fault_classes, fault_signatures
        from .._scenario.faults import sensor_names

        sensors, actuators = fault_signatures(model)
        classes = fault_classes(table, sensors, actuators)
        member = {p: i for i, c in enumerate(classes) for p in c}
        sig = {p: set(table.signatures[p]) for p in table.parameters}
        for faults in (sensors, actuators):
            sig |= {k: {s[2:] for s in v["state"]} for k, v in faults.items()}
        matrix = np.array(
            [[s in sig[sorted(c)[0]] for s in table.states] for c in classes], dtype=bool
        ).reshape(len(classes), len(table.states))
        return cls(
            classes,
            matrix,
            np.asarray([member[p] for p in model.parameter_names], np.int64),
            np.asarray([member[s] for s in sensor_names(model)], np.int64),
            np.asarray([member[s] for s in model.input_names], np.int64),
        )

    @classmethod
    def joint(cls, table, model, families: tuple[str, ...], channels: bool) -> Isolator:
        """The decision over the patterns of several families at once: the state residuals
        (``table.states``, where ``"state"`` is in ``families``), then the ARRs (where
        ``"arr"`` is), then R_d's alarm (where ``"energy"`` is); the classes are the faults
        (parameters, and with ``channels`` sensors and sources) with equal joint signatures.

        The feature order is what :meth:`classify` reads: (state…, ARR…, R_d)."""
        from .._bondgraph.fault_signatures import fault_signatures
        from .._scenario.faults import sensor_names

        arrs, energy = {}, None
        graph = getattr(model, "graph", None)
        if "arr" in families and graph is not None:
            from .._bondgraph.arrs import derive_arrs

            arrs = derive_arrs(graph).signatures()
        if "energy" in families:
            from .._bondgraph.arrs import energy_signature

            energy = energy_signature(graph) if graph is not None else set(table.parameters)
        names = list(arrs)
        states = list(table.states) if "state" in families else []

        def row(hit, arr, rd) -> tuple:
            out = [s in hit for s in states] + [a in arr for a in names]
            return tuple(out + ([rd] if energy is not None else []))

        sig = {
            p: row(
                set(table.signatures[p]),
                {a for a in names if p in arrs[a]},
                energy is not None and p in energy,
            )
            for p in table.parameters
        }
        sensors, actuators = fault_signatures(model) if channels else ({}, {})
        for faults in (sensors, actuators):
            for k, v in faults.items():
                sig[k] = row({s[2:] for s in v["state"]}, set(v["arr"]), bool(v["energy"]))
        groups: dict[tuple, set] = {}
        for k, r in sig.items():
            groups.setdefault(r, set()).add(k)
        classes = tuple(sorted((frozenset(g) for g in groups.values()), key=lambda c: sorted(c)))
        member = {p: i for i, c in enumerate(classes) for p in c}
        matrix = np.array([sig[sorted(c)[0]] for c in classes], dtype=bool)
        pick = (lambda xs: np.asarray([member[x] for x in xs], np.int64)) if channels else None
        return cls(
            classes,
            matrix.reshape(len(classes), -1),
            np.asarray([member[p] for p in model.parameter_names], np.int64),
            pick(sensor_names(model)) if channels else np.zeros(0, np.int64),
            pick(model.input_names) if channels else np.zeros(0, np.int64),
            matching="subset",
        )

    @property
    def channels(self) -> bool:
        """Whether this decision covers sensor and actuator faults (:meth:`with_channels`)."""
        return bool(self.sensor_class.size or self.actuator_class.size)

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(class_label(c) for c in self.classes)

    def patterns(self, r_max, thresholds) -> np.ndarray:
        """(scenario, feature) booleans value > threshold; ``r_max`` is (feature, scenario):
        max|r_i| per state (with :meth:`joint`: then the ARRs' statistics and R_d's)."""
        return np.asarray(r_max).T > np.asarray(thresholds)[None, :]

    def classify(self, r_max, thresholds) -> np.ndarray:
        """The isolated class index of each scenario (``UNKNOWN`` where none matches)."""
        pattern = self.patterns(r_max, thresholds)
        sig = self.signatures[None, :, :]
        if self.matching == "exact":
            match = np.all(pattern[:, None, :] == sig, axis=-1)
            found = match.any(axis=1) & pattern.any(axis=1)
            return np.where(found, match.argmax(axis=1), UNKNOWN)
        contains = np.all(~pattern[:, None, :] | sig, axis=-1)  # pattern ⊆ signature
        size = np.where(contains, self.signatures.sum(axis=1)[None, :], np.iinfo(np.int64).max)
        best = size.min(axis=1, keepdims=True)
        unique = (size == best).sum(axis=1) == 1
        found = contains.any(axis=1) & pattern.any(axis=1) & unique
        return np.where(found, size.argmin(axis=1), UNKNOWN)

    def true_class(self, param, target=None, channel=None) -> np.ndarray:
        """The class index of each scenario's faulty parameter (index; -1: healthy →
        ``HEALTHY``), or with ``target`` (1 sensor, 2 actuator; -1 healthy) and ``channel``
        of its faulty sensor or source."""
        param = np.asarray(param)
        out = np.where(param < 0, HEALTHY, self.parameter_class[np.maximum(param, 0)])
        if target is None:
            return out
        target, channel = np.asarray(target), np.maximum(np.asarray(channel), 0)
        for code, classes in ((1, self.sensor_class), (2, self.actuator_class)):
            if classes.size:
                out = np.where(target == code, classes[np.minimum(channel, classes.size - 1)], out)
        return out

    def label(self, cls, detected=None) -> np.ndarray:
        """Labels of class indices: the class's label, ``"unknown"``, ``"none"`` (healthy), or
        ``""`` where ``detected`` is false."""
        cls = np.asarray(cls)
        names = np.asarray(self.labels + ("none", "unknown"), object)
        lab = names[np.where(cls >= 0, cls, np.where(cls == HEALTHY, len(self.classes), -1))]
        return lab if detected is None else np.where(detected, lab, "")

    def class_set(self, cls: int) -> frozenset[str] | None:
        """The class of index ``cls`` as a set of parameters (``None`` for ``UNKNOWN``)."""
        return self.classes[cls] if cls >= 0 else None
