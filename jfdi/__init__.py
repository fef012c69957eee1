"""jfdi: energetic fault detection and isolation (Fantuzzi & Secchi) on bond graph /
port-Hamiltonian models, and JAX-vectorized Monte Carlo studies of it.

Importing ``jfdi`` enables float64 in JAX (``jax_enable_x64``): energy residuals integrate
power over 10⁴ samples and the method's correctness is stated in float64. Studies offer a
float32 fast path explicitly.

The public API is re-exported here. Submodules load on first use, so that ``jfdi --help`` does
not pay for importing JAX.
"""

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_EXPORTS = {
    "BondGraph": "._bondgraph",
    "Element": "._bondgraph",
    "Signal": "._bondgraph",
    "BondGraphModel": "._bgmodel",
    "AbstractPortHamiltonian": "._ph",
    "Sources": "._sources",
    "IsolationTable": "._isolation",
    "isolation_table": "._isolation",
    "numeric_signatures": "._isolation",
    "literal_signatures": "._isolation",
    "builtin_models": "._models",
    "load_model": "._models",
    "load_bond_graph": "._models",
    "JfdiInputError": "._errors",
    "ModelError": "._errors",
    "CausalityError": "._errors",
    "Faults": "._scenario",
    "Scenario": "._scenario",
    "FaultSpec": "._single",
    "SingleRun": "._single",
    "make_faults": "._single",
    "make_scenario": "._single",
    "stack_scenarios": "._single",
    "run_single": "._single",
    "SimConfig": "._simulate",
    "Detector": "._simulate",
    "Summary": "._simulate",
    "simulate": "._simulate",
    "noise_bias_weights": "._simulate",
    "scenario_keys": "._random",
    "Study": "._study",
    "ScenarioTable": "._study",
    "builtin_studies": "._study",
    "generate_scenarios": "._study",
    "load_study": "._study",
    "run_study": "._engine",
    "report": "._report",
    "summarize": "._report",
    "load_results": "._report",
    "plot_scenario": "._figures",
    "plot_table": "._figures",
    "study_figures": "._figures",
    "roc_curve": "._metrics",
    "roc_auc": "._metrics",
    "wilson": "._metrics",
    "rate": "._metrics",
    "threshold_for_far": "._metrics",
    "confusion": "._metrics",
    "cpu_flags": "._xla",
    "use_cpu_flags": "._xla",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from ._bgmodel import BondGraphModel as BondGraphModel
    from ._bondgraph import BondGraph as BondGraph, Element as Element, Signal as Signal
    from ._engine import run_study as run_study
    from ._errors import (
        CausalityError as CausalityError,
        JfdiInputError as JfdiInputError,
        ModelError as ModelError,
    )
    from ._figures import (
        plot_scenario as plot_scenario,
        plot_table as plot_table,
        study_figures as study_figures,
    )
    from ._isolation import (
        IsolationTable as IsolationTable,
        isolation_table as isolation_table,
        literal_signatures as literal_signatures,
        numeric_signatures as numeric_signatures,
    )
    from ._metrics import (
        confusion as confusion,
        rate as rate,
        roc_auc as roc_auc,
        roc_curve as roc_curve,
        threshold_for_far as threshold_for_far,
        wilson as wilson,
    )
    from ._models import (
        builtin_models as builtin_models,
        load_bond_graph as load_bond_graph,
        load_model as load_model,
    )
    from ._ph import AbstractPortHamiltonian as AbstractPortHamiltonian
    from ._random import scenario_keys as scenario_keys
    from ._report import load_results as load_results, report as report, summarize as summarize
    from ._scenario import Faults as Faults, Scenario as Scenario
    from ._simulate import (
        Detector as Detector,
        SimConfig as SimConfig,
        Summary as Summary,
        noise_bias_weights as noise_bias_weights,
        simulate as simulate,
    )
    from ._single import (
        FaultSpec as FaultSpec,
        SingleRun as SingleRun,
        make_faults as make_faults,
        make_scenario as make_scenario,
        run_single as run_single,
        stack_scenarios as stack_scenarios,
    )
    from ._sources import Sources as Sources
    from ._study import (
        ScenarioTable as ScenarioTable,
        Study as Study,
        builtin_studies as builtin_studies,
        generate_scenarios as generate_scenarios,
        load_study as load_study,
    )
    from ._xla import cpu_flags as cpu_flags, use_cpu_flags as use_cpu_flags


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jfdi' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
