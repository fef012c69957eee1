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

    @classmethod
    def of(cls, table, parameter_names) -> Isolator:
        """The decision of an :class:`IsolationTable` for a model with ``parameter_names``."""
        member = {p: i for i, c in enumerate(table.classes) for p in c}
        return cls(
            tuple(table.classes),
            table.signature_matrix(),
            np.asarray([member[p] for p in parameter_names], np.int64),
        )

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(class_label(c) for c in self.classes)

    def patterns(self, r_max, thresholds) -> np.ndarray:
        """(scenario, state) booleans max|r_i| > threshold_i; ``r_max`` is (state, scenario)."""
        return np.asarray(r_max).T > np.asarray(thresholds)[None, :]

    def classify(self, r_max, thresholds) -> np.ndarray:
        """The isolated class index of each scenario (``UNKNOWN`` where none matches)."""
        pattern = self.patterns(r_max, thresholds)
        match = np.all(pattern[:, None, :] == self.signatures[None, :, :], axis=-1)
        found = match.any(axis=1) & pattern.any(axis=1)
        return np.where(found, match.argmax(axis=1), UNKNOWN)

    def true_class(self, param) -> np.ndarray:
        """The class index of each scenario's faulty parameter (index; -1: healthy →
        ``HEALTHY``)."""
        param = np.asarray(param)
        return np.where(param < 0, HEALTHY, self.parameter_class[np.maximum(param, 0)])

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
