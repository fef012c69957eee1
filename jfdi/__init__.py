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
    "BondGraph": "._bondgraph.graph",
    "Element": "._bondgraph.graph",
    "Signal": "._bondgraph.graph",
    "BondGraphModel": "._bondgraph.compile",
    "AbstractPortHamiltonian": "._model.ph",
    "Sources": "._model.sources",
    "IsolationTable": "._bondgraph.signatures",
    "isolation_table": "._bondgraph.signatures",
    "numeric_signatures": "._bondgraph.signatures",
    "literal_signatures": "._bondgraph.signatures",
    "ARR": "._bondgraph.arrs",
    "ArrSet": "._bondgraph.arrs",
    "derive_arrs": "._bondgraph.arrs",
    "energy_signature": "._bondgraph.graph",
    "builtin_models": "._bondgraph.library",
    "load_model": "._bondgraph.library",
    "load_bond_graph": "._bondgraph.library",
    "JfdiInputError": "._errors",
    "ModelError": "._errors",
    "CausalityError": "._errors",
    "Faults": "._scenario.faults",
    "Scenario": "._scenario.faults",
    "FaultSpec": "._scenario.faults",
    "SingleRun": "._simulate.single",
    "make_faults": "._scenario.faults",
    "make_scenario": "._scenario.scenario",
    "stack_scenarios": "._scenario.scenario",
    "run_single": "._simulate.single",
    "SimConfig": "._simulate.config",
    "Detector": "._simulate.config",
    "Summary": "._simulate.loop",
    "simulate": "._simulate.loop",
    "noise_bias_weights": "._residuals.energy",
    "scenario_keys": "._scenario.noise",
    "normal_lanes": "._scenario.noise",
    "packed_normals": "._scenario.noise",
    "unpack_normals": "._scenario.noise",
    "Study": "._study.spec",
    "FamilySettings": "._detect.families",
    "family_availability": "._simulate.families",
    "ScenarioTable": "._study.generate",
    "builtin_studies": "._study.spec",
    "generate_scenarios": "._study.generate",
    "load_study": "._study.spec",
    "run_study": "._run",
    "report": "._report.report",
    "summarize": "._report.summary",
    "load_results": "._report.report",
    "plot_scenario": "._report.figures",
    "plot_table": "._report.figures",
    "study_figures": "._report.figures",
    "roc_curve": "._stats.metrics",
    "roc_auc": "._stats.metrics",
    "wilson": "._stats.metrics",
    "rate": "._stats.metrics",
    "threshold_for_far": "._stats.metrics",
    "confusion": "._stats.metrics",
    "fit_tail": "._stats.tail",
    "TailFit": "._stats.tail",
    "BadFit": "._stats.tail",
    "cpu_flags": "._xla",
    "use_cpu_flags": "._xla",
    # Recorded data (jfdi detect): detection, isolation, identification.
    "Detection": "._recorded.result",
    "detect": "._recorded.pipeline",
    "identify": "._recorded.pipeline",
    "Estimate": "._identify.recorded",
    "plot_detection": "._report.detection",
    # Sensor placement (jfdi place).
    "place": "._place.place",
    "Placement": "._place.place",
    "Candidate": "._place.candidates",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from ._bondgraph.arrs import (
        ARR as ARR,
        ArrSet as ArrSet,
        derive_arrs as derive_arrs,
    )
    from ._bondgraph.compile import BondGraphModel as BondGraphModel
    from ._bondgraph.graph import (
        BondGraph as BondGraph,
        Element as Element,
        Signal as Signal,
        energy_signature as energy_signature,
    )
    from ._bondgraph.library import (
        builtin_models as builtin_models,
        load_bond_graph as load_bond_graph,
        load_model as load_model,
    )
    from ._bondgraph.signatures import (
        IsolationTable as IsolationTable,
        isolation_table as isolation_table,
        literal_signatures as literal_signatures,
        numeric_signatures as numeric_signatures,
    )
    from ._detect.families import FamilySettings as FamilySettings
    from ._errors import (
        CausalityError as CausalityError,
        JfdiInputError as JfdiInputError,
        ModelError as ModelError,
    )
    from ._identify.recorded import Estimate as Estimate
    from ._model.ph import AbstractPortHamiltonian as AbstractPortHamiltonian
    from ._model.sources import Sources as Sources
    from ._place.candidates import Candidate as Candidate
    from ._place.place import Placement as Placement, place as place
    from ._recorded.pipeline import detect as detect, identify as identify
    from ._recorded.result import Detection as Detection
    from ._report.detection import plot_detection as plot_detection
    from ._report.figures import (
        plot_scenario as plot_scenario,
        plot_table as plot_table,
        study_figures as study_figures,
    )
    from ._report.report import load_results as load_results, report as report
    from ._report.summary import summarize as summarize
    from ._residuals.energy import noise_bias_weights as noise_bias_weights
    from ._run import run_study as run_study
    from ._scenario.faults import (
        Faults as Faults,
        FaultSpec as FaultSpec,
        Scenario as Scenario,
        make_faults as make_faults,
    )
    from ._scenario.noise import (
        normal_lanes as normal_lanes,
        packed_normals as packed_normals,
        scenario_keys as scenario_keys,
        unpack_normals as unpack_normals,
    )
    from ._scenario.scenario import (
        make_scenario as make_scenario,
        stack_scenarios as stack_scenarios,
    )
    from ._simulate.config import Detector as Detector, SimConfig as SimConfig
    from ._simulate.families import family_availability as family_availability
    from ._simulate.loop import Summary as Summary, simulate as simulate
    from ._simulate.single import SingleRun as SingleRun, run_single as run_single
    from ._stats.metrics import (
        confusion as confusion,
        rate as rate,
        roc_auc as roc_auc,
        roc_curve as roc_curve,
        threshold_for_far as threshold_for_far,
        wilson as wilson,
    )
    from ._stats.tail import BadFit as BadFit, TailFit as TailFit, fit_tail as fit_tail
    from ._study.generate import (
        ScenarioTable as ScenarioTable,
        generate_scenarios as generate_scenarios,
    )
    from ._study.spec import (
        Study as Study,
        builtin_studies as builtin_studies,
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
