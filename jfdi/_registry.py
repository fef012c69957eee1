"""The registries of the residual families, of their statistics and of the fault targets: what
every stage needs to know of a family, a statistic or a target, written once.

A family is one kind of residual with its own statistic and threshold (the glossary's
*residual family*). Its descriptor is JAX-free, so validation, the study file, the store, the
summary, the figures and ``jfdi detect`` read the same facts as the time loop: where it runs,
how many components it has, how its integrals restart, how its statistic is normalised, where
its given threshold lives and what it adds to the joint isolation pattern. Here, below every
stage (as :mod:`jfdi._validate`), so that every stage imports it downward.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Family:
    """A residual family's descriptor.

    - ``name``: its key (``[detector.NAME]``, ``score_NAME``, ``families.NAME``).
    - ``symbol``: its residual in words (``R_d``, ``r_i``, ``ARR_i``: the summary's units);
      ``words``: its residuals in a sentence (``jfdi detect``'s lines, figure titles).
    - ``trajectory``: the name of its residuals in a recorded trajectory (``jfdi simulate``,
      the replay); ``column``: the prefix of their columns (``jfdi simulate``'s CSV,
      ``residuals.parquet``) before each component's name (a one-residual family's column
      is its symbol).
    - ``needs``: what it runs on: ``"states"`` (the measured states: every model without
      detectors, a sensed model whose detectors determine every state) or ``"arrs"`` (a
      sensed model with at least one realisable ARR).
    - ``components``: one residual (``"one"``), one per state (``"states"``) or one per ARR
      (``"arrs"``).
    - ``restarts``: its integrals restart every window (R_d, the paper's energy balance,
      never does); ``lag``: the sample after a restart sample that starts the new integral.
    - ``always``: its part runs on every model that meets its needs (the default rule and
      the isolation read it); else only where a rule names it (a study's ``detect``,
      ``jfdi detect --study``), so that no run pays for a residual it does not read.
    - ``white``: its residual is already one value per sample, not an integral (a filter's
      innovation): the statistics that read increments read it as it is.
    - ``joules``: its ``max`` statistic stays in the residual's own unit (R_d in joules,
      the paper's threshold), not divided by the healthy spread.
    - ``directed``: the ``directed`` statistic can read its residuals' sensitivities.
    - ``pattern``: what it adds to the joint isolation pattern: ``"isolation"`` (max|r_i|
      over the isolation thresholds), ``"components"`` (each component's statistic over
      the family's threshold) or ``"alarm"`` (the family's alarm, one bit).
    - ``order``: its place in the joint pattern (lowest first).
    - ``own_threshold``: its given threshold is ``[detector.NAME] threshold`` (else
      ``[detector] threshold``: the energy family's, the paper's).
    - ``part``: ``"module:function"``, the builder of its loop part from a
      :class:`~jfdi._residuals.protocol.PartContext` (imported when a loop is built, so
      this registry stays JAX-free; ``None`` from it: the family has nothing to run).
    - ``options``: the keys of its ``[detector.NAME]`` table beyond the statistic's, the
      settings of its part, each a σ per state (one number, or one per state, ≥ 0; the
      Kalman filter's noise: ``PartContext.options``).
    - ``signature``: ``"module:function"``, the builder of its
      :class:`~jfdi._bondgraph.fault_signatures.FamilySignature` (``(model, table,
      channels)``): its components and which of them each parameter, sensor and source
      fault reaches (the isolation table, the joint decision, the blind parameters).
    """

    name: str
    symbol: str
    words: str
    trajectory: str
    column: str
    needs: str
    components: str
    restarts: bool = True
    lag: int = 0
    white: bool = False
    always: bool = True
    joules: bool = False
    directed: bool = False
    pattern: str = "components"
    order: int = 0
    own_threshold: bool = True
    part: str = ""
    signature: str = ""
    options: tuple[str, ...] = ()


REGISTRY: dict[str, Family] = {
    f.name: f
    for f in (
        Family(
            "energy",
            "R_d",
            "the energy residual R_d",
            "R_d",
            "",
            "states",
            "one",
            restarts=False,
            joules=True,
            pattern="alarm",
            order=2,
            own_threshold=False,
            part="jfdi._residuals.energy:energy_part",
            signature="jfdi._bondgraph.fault_signatures:energy_family_signature",
        ),
        Family(
            "state",
            "r_i",
            "state residuals",
            "r",
            "r_",
            "states",
            "states",
            pattern="isolation",
            order=0,
            part="jfdi._residuals.state:state_part",
            signature="jfdi._bondgraph.fault_signatures:state_family_signature",
        ),
        Family(
            "arr",
            "ARR_i",
            "ARR residuals",
            "arr",
            "arr_",
            "arrs",
            "arrs",
            lag=1,
            directed=True,
            order=1,
            part="jfdi._residuals.arr:arr_part",
            signature="jfdi._bondgraph.fault_signatures:arr_family_signature",
        ),
        Family(
            "kalman",
            "nu_i",
            "Kalman innovations",
            "nu",
            "nu_",
            "states",
            "states",
            white=True,
            always=False,
            order=3,
            part="jfdi._residuals.kalman:kalman_part",
            signature="jfdi._residuals.kalman:kalman_signature",
            options=("measurement_sigma", "process_sigma"),
        ),
    )
}


@dataclasses.dataclass(frozen=True)
class Statistic:
    """A residual statistic's descriptor (``[detector.FAMILY] statistic``).

    - ``name``: its key; ``text``: what its score measures, ``{r}`` standing for the
      residual (the summary's units).
    - ``increments``: it reads the residual's increments Δr (else r itself: the paper's max).
    - ``window``: it needs a window (s); ``accumulates``: its value is a sum over samples
      (CUSUM), so a normalised one must run with the spreads in the loop, not be scaled
      afterwards; ``designed``: it is designed for one fault (``parameter``, ``magnitude``)
      and reads the residuals' sensitivities.
    - ``part``: ``"module:function"``, the builder of its loop part (``make(threshold, dt,
      window, scale, drift)`` in samples and arrays: ``jfdi._detect.statistics``).
    """

    name: str
    text: str
    increments: bool
    window: bool = False
    accumulates: bool = False
    designed: bool = False
    part: str = ""


STATISTIC_REGISTRY: dict[str, Statistic] = {
    s.name: s
    for s in (
        Statistic("max", "max |{r}|", False, part="jfdi._detect.statistics:max_part"),
        Statistic(
            "mean",
            "max |moving mean of Δ{r}|",
            True,
            window=True,
            part="jfdi._detect.statistics:mean_part",
        ),
        Statistic(
            "cusum",
            "CUSUM of Δ{r}",
            True,
            accumulates=True,
            part="jfdi._detect.statistics:cusum_part",
        ),
        Statistic(
            "directed",
            "CUSUM of the log-likelihood ratio of {parameter} × (1 + {magnitude:g}) in Δ{r}",
            True,
            accumulates=True,
            designed=True,
            part="jfdi._detect.statistics:directed_part",
        ),
    )
}
STATISTICS = tuple(STATISTIC_REGISTRY)


@dataclasses.dataclass(frozen=True)
class FaultTarget:
    """A fault target's descriptor: what a fault acts on.

    - ``name``: its word (the ``target`` column, ``sensor_faults``-style keys, messages);
      ``key``: its plural, a study's ``[faults] targets`` entry and the ``[faults]`` key
      that lists the names it draws from.
    - ``code``: its code in a study's scenario arrays (``target``; -1 healthy) and in the
      identification's candidate rows: the registry's order.
    - ``names``: ``"module:function"`` of the names a fault can hit on a model
      (``function(model)``); ``words``: what the model calls them in messages.
    - ``modes``: the modes it takes (a channel fault's :class:`~jfdi._scenario.faults.Mode`
      labels; a parameter's fault is its new value, mode ``parameter``); ``drawn``: the
      modes a study draws by default (``[faults] NAME_modes``); ``identified``: those whose
      size identification fits (stuck has no size; a noise fault changes no mean).
    - ``channel``: it acts on a signal (a sensor's reading, a source's output: the loop's
      channel faults, a scenario's attribute ``name``), not on the plant's parameters.
    """

    name: str
    key: str
    code: int
    names: str
    words: str
    modes: tuple[str, ...]
    drawn: tuple[str, ...] = ()
    identified: tuple[str, ...] = ()
    channel: bool = True

    @property
    def modes_key(self) -> str:
        """The study's ``[faults]`` key of the modes it draws."""
        return f"{self.name}_modes"


TARGET_REGISTRY: dict[str, FaultTarget] = {
    t.name: t
    for t in (
        FaultTarget(
            "parameter",
            "parameters",
            0,
            "jfdi._model.ph:parameter_names",
            "parameters",
            ("parameter",),
            channel=False,
        ),
        FaultTarget(
            "sensor",
            "sensors",
            1,
            "jfdi._model.ph:sensor_names",
            "sensors",
            ("bias", "gain", "stuck", "noise"),
            drawn=("bias", "gain", "stuck"),
            identified=("bias", "gain"),
        ),
        FaultTarget(
            "actuator",
            "actuators",
            2,
            "jfdi._model.ph:source_names",
            "sources",
            ("gain", "offset", "stuck"),
            drawn=("gain", "stuck"),
            identified=("gain", "offset"),
        ),
    )
}


# The residual families, in the order every output lists them (summary keys, columns, messages).
FAMILIES = tuple(REGISTRY)
# The order of the joint isolation pattern's features.
PATTERN_ORDER = tuple(sorted(FAMILIES, key=lambda n: REGISTRY[n].order))
DIRECTED_FAMILIES = tuple(n for n, f in REGISTRY.items() if f.directed)
# The family whose residuals isolate when a rule names no isolating family (the paper's).
ISOLATING = next(n for n, f in REGISTRY.items() if f.pattern == "isolation")
# The family the time loop's monitor alarms on (the paper's R_d; detection.json's alarm
# without a study rule among others).
MONITORED = next(n for n, f in REGISTRY.items() if f.pattern == "alarm")
# What a non-finite lane of a family part's ``checks`` is, lowest priority first (a run's
# status names the most upstream failure): a residual, or the energy balance (R_d, the
# supplied energy). jfdi._simulate.status gives each its status code.
CHECKS = ("residual", "energy")
# What a family's component is called in messages, by its ``components`` kind.
COMPONENT_WORDS = {"states": "state", "arrs": "ARR"}
# The fault targets by code (a study's ``target`` array indexes it), and those on a signal.
TARGET_LABELS = tuple(sorted(TARGET_REGISTRY, key=lambda n: TARGET_REGISTRY[n].code))
CHANNEL_TARGETS = tuple(n for n in TARGET_LABELS if TARGET_REGISTRY[n].channel)


def wanted(family: str, asked) -> bool:
    """Whether ``family`` runs where the model meets its needs: always, or where ``asked``
    (a rule's families) names it (``Family.always``)."""
    return REGISTRY[family].always or family in asked


def _resolve(path: str):
    import importlib

    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def part_builder(family: str):
    """The builder function of ``family``'s loop part (its registry ``part``)."""
    return _resolve(REGISTRY[family].part)


def signature_builder(family: str):
    """The builder function of ``family``'s fault signature (its registry ``signature``)."""
    return _resolve(REGISTRY[family].signature)


def statistic_builder(statistic: str):
    """The builder function of ``statistic``'s loop part (its registry ``part``)."""
    return _resolve(STATISTIC_REGISTRY[statistic].part)


def target_names(target: str, model) -> tuple[str, ...]:
    """The names on ``model`` a fault of ``target`` can hit (its registry ``names``)."""
    return tuple(_resolve(TARGET_REGISTRY[target].names)(model))
