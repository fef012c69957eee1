"""Bond graph vocabulary: element types, the keys each type takes in a model file, and the
element, signal and bond records a graph is made of."""

from __future__ import annotations

import dataclasses

SOURCES = ("Se", "Sf")
STORAGES = ("I", "C")
TWO_PORTS = ("TF", "GY")
JUNCTIONS = ("0", "1")
DETECTORS = ("De", "Df")  # effort / flow detectors: measure a junction's common variable
ELEMENT_TYPES = (*SOURCES, *STORAGES, "R", *TWO_PORTS, *JUNCTIONS, *DETECTORS)
SIGNALS = ("constant", "step", "sine", "square")

KEYS = {
    "Se": {"type", "value", "signal", "before", "at", "amplitude", "frequency", "phase", "duty"},
    "I": {"type", "value", "state", "initial", "process_noise", "unit"},
    "R": {"type", "value"},
    "TF": {"type", "value", "modulated_by"},
    "0": {"type"},
    "De": {"type", "noise", "derivative"},
}
KEYS["Sf"] = KEYS["Se"]
KEYS["C"] = KEYS["I"]
KEYS["GY"] = KEYS["TF"]
KEYS["1"] = KEYS["0"]
KEYS["Df"] = KEYS["De"]
TOP_KEYS = {"name", "description", "bonds", "elements"}


@dataclasses.dataclass(frozen=True)
class Signal:
    """A source's signal: ``constant`` (``value``), ``step`` (``before`` until ``at``, then
    ``value``), ``sine`` (``value + amplitude·sin(2π·frequency·t + phase)``) or ``square``
    (``value ± amplitude``: + while frac(frequency·t + phase/2π) < ``duty``)."""

    kind: str = "constant"
    value: float = 0.0
    before: float = 0.0
    at: float = 0.0
    amplitude: float = 0.0
    frequency: float = 0.0
    phase: float = 0.0
    duty: float = 0.5


@dataclasses.dataclass(frozen=True)
class Element:
    """One bond graph element. ``value`` is the parameter (I, C, R, TF, GY) or, for sources,
    held in ``signal``. Detectors (De, Df) carry ``noise``, their channel's noise σ relative
    to the study's level, and ``derivative``: whether they read the variable's rate of
    change."""

    name: str
    type: str
    value: float | None = None
    state: str | None = None
    initial: float = 0.0
    modulated_by: str | None = None
    signal: Signal | None = None
    noise: float = 1.0
    derivative: bool = False
    process_noise: float = 1.0  # I, C: the factor on its state's process-noise σ (0: none)
    # I, C: its state's unit, as figures print it (None: undeclared). Presentation only: out
    # of equality and repr, so a model's digest (results' model_sha256) does not change.
    unit: str | None = dataclasses.field(default=None, compare=False, repr=False)


@dataclasses.dataclass(frozen=True)
class Bond:
    """A bond; power is positive from ``source`` to ``target``."""

    index: int
    source: str
    target: str
