"""Test configuration: XLA flags, the compilation cache and float64 before JAX starts, the
hypothesis profiles, and the fixtures several test files share (a study run or a compile
each; session scope builds it once for the whole suite)."""

import os
from pathlib import Path

from jfdi import _cache, cpu_flags

# Before JAX starts: the loop compiled the way the CLI compiles it (one device in-process).
os.environ["XLA_FLAGS"] = cpu_flags(devices=1)

# One persistent compilation cache for the session, shared by both xdist workers and every
# jfdi subprocess (they inherit JFDI_CACHE_DIR): in pytest's own ignored .pytest_cache/, kept
# between sessions (JAX's keys hold the program and the versions), never the user's cache
# folder. JFDI_TEST_CACHE_DIR overrides it (off: none).
os.environ[_cache.ENV] = os.environ.get(
    "JFDI_TEST_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jfdi-xla")
)
_cache.configure()
# Figures in this process: the suite keeps both cores busy, so a figure helper process
# (jfdi/_report/worker.py) would only add its start-up; tests/test_report_worker.py turns it on.
os.environ.setdefault("JFDI_FIGURE_WORKER", "off")

import jax  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

jax.config.update("jax_enable_x64", True)

# Modest example counts: the whole suite runs on a 2-core CPU. HYPOTHESIS_PROFILE=thorough for a
# longer search.
# The suite's profile is derandomized: CI on a clean checkout runs the same examples every
# time (a new counterexample is found by the thorough profile, which stays random, and kept
# as an @example or a regression file).
settings.register_profile(
    "jfdi",
    max_examples=40,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "thorough",
    max_examples=1000,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "jfdi"))


# -- shared fixtures ------------------------------------------------------------------------------
# Each one runs or compiles something several test files use; session scope builds it once for
# the whole suite (none of them is changed by the tests that read it).

import types  # noqa: E402

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402
from helpers import BASE_STUDY, FAILING_STUDY, quiet  # noqa: E402

import jfdi  # noqa: E402
from jfdi._study import kernel  # noqa: E402


@pytest.fixture(scope="session")
def model():
    """The paper's DC motor (files with another model define their own ``model``)."""
    return jfdi.load_model("dc_motor")


@pytest.fixture(scope="module", params=jfdi.builtin_models())
def builtin(request):
    """Each built-in model in turn."""
    return jfdi.load_model(request.param)


@pytest.fixture(scope="session")
def short(model):
    """1 s at dt = 10 ms with noise: ``single`` (jitted ``simulate`` with trajectories; one
    scenario, or a states-major batch), ``vmapped`` (jitted vmap over a trailing batch axis,
    at most one trace) and ``counted`` (its traced function). One compiled configuration for
    the noise, batch and solver-failure tests."""
    config = jfdi.SimConfig.make(1.0, 1e-2, noise=True)
    # Healthy max |R_d| is ~0.02 J here (σ = 1e-3, dt = 10 ms).
    det = jfdi.Detector(jnp.asarray(0.1), jnp.asarray([1e-3, 1e-1, 1.0]))

    def run_vmapped(s):
        return jax.vmap(lambda s: jfdi.simulate(model, s, config, det)[0], in_axes=-1)(s)

    counted = eqx.debug.assert_max_traces(run_vmapped, max_traces=1)
    return types.SimpleNamespace(
        single=jax.jit(lambda s: jfdi.simulate(model, s, config, det, True)),
        vmapped=jax.jit(counted),
        counted=counted,
    )


@pytest.fixture(scope="session")
def env():
    """The environment of ``jfdi`` subprocesses: the session's compilation cache (above)."""
    e = dict(os.environ)
    e.pop("JAX_PLATFORM_NAME", None)
    return e


@pytest.fixture(scope="session")
def studies(tmp_path_factory):
    """A folder holding ``base.toml`` (``helpers.BASE_STUDY``); tests add their variants."""
    d = tmp_path_factory.mktemp("studies")
    (d / "base.toml").write_text(BASE_STUDY)
    return d


@pytest.fixture(scope="session")
def base_run(studies, tmp_path_factory):
    """The base study, uninterrupted, in this process: (results folder, summary)."""
    out = tmp_path_factory.mktemp("runs") / "base"
    summary = jfdi.run_study(studies / "base.toml", out, log=quiet)
    return out, summary


@pytest.fixture(scope="session")
def failing_run(studies, tmp_path_factory):
    """The failing study (``helpers.FAILING_STUDY``), with a kernel that counts its traces:
    (results folder, summary, the traced chunk shapes)."""
    traces = []

    def counting(*args):
        traces.append(args[1]["param"].shape)
        return kernel._chunk_kernel(*args)

    (studies / "failing.toml").write_text(FAILING_STUDY)
    out = tmp_path_factory.mktemp("runs") / "failing"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(kernel, "_kernel", eqx.filter_jit(counting))
        summary = jfdi.run_study(studies / "failing.toml", out, log=quiet)
    return out, summary, traces


# Scheduling (``-n 2 --dist loadfile``): a test file is one unit of work, given to the workers
# in collection order, except the notebooks (one unit each: together they are minutes on one
# worker). The longest units go first, so that the two workers finish together.
LONG_FIRST = (
    "test_notebooks.py",
    "test_reliability_numbers.py",
    "test_fuzz.py",
    "test_cli_cache.py",
    "test_detect_sensed.py",
    "test_detect_recorded.py",
    "test_detect_channel_candidates.py",
    "test_scenario_channel_faults.py",
    "test_detect_study_rule.py",
    "test_bondgraph_user_models.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def pytest_xdist_make_scheduler(config, log):
    if config.getoption("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class LongFirst(LoadFileScheduling):
        def _split_scope(self, nodeid):
            if nodeid.split("::")[0].endswith("/test_notebooks.py"):
                return nodeid
            return super()._split_scope(nodeid)

    # xdist would reorder the units by their test counts; the order above is by duration.
    config.option.loadscopereorder = False
    return LongFirst(config, log)


def pytest_runtest_logreport(report):
    """JFDI_TEST_DURATIONS=FILE: each test's phase durations appended to FILE (tab-separated
    node id, phase, seconds), to keep LONG_FIRST current."""
    path = os.environ.get("JFDI_TEST_DURATIONS")
    if path and not hasattr(report, "node"):  # a worker's (the controller's copy has .node)
        with open(path, "a") as f:
            f.write(f"{report.nodeid}\t{report.when}\t{report.duration:.3f}\n")
