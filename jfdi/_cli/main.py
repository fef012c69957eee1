"""The ``jfdi`` command line. JAX is imported inside the commands, not at start-up."""

from __future__ import annotations

import argparse
import json
import sys

from .. import _validate as V


class _UsageError(Exception):
    """A bad command line (argparse's message); ``main`` prints it as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block): ``jfdi: error: MESSAGE``."""

    def error(self, message):
        raise _UsageError(f"{message} (see {self.prog} --help)")


def _cmd_table(args) -> int:
    from .._bondgraph.library import load_model
    from .._bondgraph.signatures import isolation_table

    table = isolation_table(load_model(args.model))
    if args.json:
        print(json.dumps(table.to_json(), indent=2))
    else:
        print(table.format())
    return 0


def _cmd_simulate(args) -> int:
    _use_all_cores()
    from .simulate import simulate_command

    return simulate_command(args)


def _use_all_cores() -> None:
    # Before JAX starts: one XLA host device per core, the time loop as one function, and the
    # persistent compilation cache.
    from .._xla import use_cpu_flags

    use_cpu_flags()


def _cmd_run(args) -> int:
    _use_all_cores()
    from .study import run_command

    return run_command(args)


def _cmd_detect(args) -> int:
    _use_all_cores()
    from .detect import detect_command

    return detect_command(args)


def _cmd_place(args) -> int:
    _use_all_cores()
    from .place import place_command

    return place_command(args)


def _cmd_report(args) -> int:
    from .study import report_command

    return report_command(args)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="jfdi",
        description="Energetic fault detection and isolation on bond graph models, and Monte "
        "Carlo fault studies.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    t = sub.add_parser("table", help="print a model's fault isolation (signature) table")
    t.add_argument("model", metavar="MODEL", help="model file (.toml) or built-in model name")
    t.add_argument("--json", action="store_true", help="machine-readable output")
    t.set_defaults(func=_cmd_table)

    s = sub.add_parser("simulate", help="simulate one fault scenario and write a CSV")
    s.add_argument("model", metavar="MODEL", help="model file (.toml) or built-in model name")
    s.add_argument(
        "--t-end", type=V.arg(V.positive), required=True, metavar="T", help="horizon (s)"
    )
    s.add_argument(
        "--dt", type=V.arg(V.positive), required=True, metavar="DT", help="sampling period (s)"
    )
    s.add_argument(
        "--fault",
        action="append",
        default=[],
        type=V.arg(_fault, str),
        metavar="SPEC",
        help="PARAM=VALUE@T0 (abrupt) or PARAM=VALUE@T0:T1 (drift); a sensor or actuator: "
        "NAME:MODE=VALUE@T0[:T1] (modes bias, gain, noise / gain, offset) or NAME:stuck@T0; "
        "repeatable",
    )
    s.add_argument(
        "--noise",
        type=V.arg(V.number, low=0),
        default=0.0,
        metavar="SIGMA",
        help="measurement noise σ on every measured channel (default 0)",
    )
    s.add_argument(
        "--seed",
        type=V.arg(V.integer, int, low=0, high=V.MAX_SEED),
        default=0,
        metavar="S",
        help="noise seed",
    )
    s.add_argument(
        "--threshold",
        type=V.arg(V.positive),
        default=None,
        help="detection threshold on |R_d| in J (default: automatic, see README)",
    )
    s.add_argument(
        "--window",
        type=V.arg(V.number, low=0),
        default=None,
        help="restart window t_w of the state residuals in s (default: T/10)",
    )
    s.add_argument(
        "--parallel",
        action="store_true",
        help="state residuals from a free-running nominal model",
    )
    s.add_argument("--out", required=True, metavar="FILE.csv", help="output CSV")
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("run", help="run a Monte Carlo fault study")
    r.add_argument(
        "study",
        metavar="STUDY",
        nargs="?",
        default=None,
        help="study file (.toml) or built-in study name (default: the paper study)",
    )
    r.add_argument(
        "--out", default=None, metavar="DIR", help="results folder (default ./jfdi-results)"
    )
    r.add_argument(
        "--scenarios",
        type=V.arg(V.integer, int, low=1, high=V.MAX_SCENARIOS),
        default=None,
        metavar="N",
        help="override the study's scenario count",
    )
    r.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address, or local[:N] for a local cluster",
    )
    r.set_defaults(func=_cmd_run)

    _detect_parser(sub)
    _place_parser(sub)

    rep = sub.add_parser("report", help="rebuild a study's summary and figures from its results")
    rep.add_argument("dir", metavar="DIR")
    rep.set_defaults(func=_cmd_report)
    return p


def _place_parser(sub) -> None:
    pl = sub.add_parser(
        "place", help="find the smallest sensor sets that isolate every isolable fault"
    )
    pl.add_argument("model", metavar="MODEL", help="model file (.toml) or built-in model name")
    pl.add_argument("--out", required=True, metavar="DIR", help="output folder")
    pl.add_argument(
        "--candidates",
        default=None,
        metavar="SPEC",
        help="NAME=De@JUNCTION or NAME=Df@JUNCTION[:cost=C][:noise=F][:derivative], "
        "comma-separated, or a .toml file of [candidates.NAME] tables (default: a De on "
        "every 0-junction, a Df on every 1-junction)",
    )
    pl.add_argument(
        "--max-sensors",
        type=V.arg(V.integer, int, low=1),
        default=None,
        metavar="K",
        help="the largest candidate set considered (default: all)",
    )
    pl.add_argument(
        "--study",
        default=None,
        metavar="STUDY",
        help="rank the minimal sets by running this study (file or built-in name) with each",
    )
    pl.add_argument(
        "--top",
        type=V.arg(V.integer, int, low=1),
        default=8,
        metavar="N",
        help="minimal sets ranked with --study (default 8)",
    )
    pl.set_defaults(func=_cmd_place)


def _detect_parser(sub) -> None:
    from .detect import threshold_arg

    d = sub.add_parser(
        "detect", help="detect, isolate and identify a fault in recorded measurements"
    )
    d.add_argument("model", metavar="MODEL", help="model file (.toml) or built-in model name")
    d.add_argument("data", metavar="DATA", help="CSV or Parquet: t and the measured channels")
    d.add_argument("--out", required=True, metavar="DIR", help="output folder")
    d.add_argument(
        "--study",
        default=None,
        metavar="STUDY",
        help="take thresholds and detector settings "
        "from a study (file or built-in name; calibrated as jfdi run does)",
    )
    d.add_argument(
        "--threshold",
        action="append",
        default=[],
        type=threshold_arg,
        metavar="FAMILY=J",
        help="energy=J (on |R_d|) or state=J[,J...] (state residuals); repeatable",
    )
    d.add_argument(
        "--window",
        type=V.arg(V.number, low=0),
        default=None,
        metavar="S",
        help="restart window of the state residuals in s (default: T/10)",
    )
    d.add_argument(
        "--fit-window",
        type=V.arg(V.positive),
        default=None,
        metavar="S",
        help="identification: fit up to S s after the alarm (default: to the end)",
    )
    d.add_argument(
        "--onset-window",
        type=V.arg(V.positive),
        default=None,
        metavar="S",
        help="identification: search the onset up to S s before the alarm (default: T/10)",
    )
    d.set_defaults(func=_cmd_detect)


def _fault(s: str) -> str:
    """A ``--fault`` spec, checked by the study files' rule (names, finite numbers)."""
    V.any_fault_spec(s)
    return s


def main(argv: list[str] | None = None) -> int:
    import time

    started = time.time()  # a run's start-up phase (its timings) counts from here
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
        print(f"jfdi: error: {e}", file=sys.stderr)
        return 2
    if args.command is None:
        parser.print_help()
        return 0
    from .._errors import JfdiInputError
    from .._timings import process_started

    process_started(started)
    try:
        status = args.func(args)
        sys.stdout.flush()  # here, not at exit: a closed pipe is handled below
        return status
    except BrokenPipeError:
        # The reader of stdout left (`jfdi simulate … | head -1`): stop quietly, as a Unix
        # tool killed by SIGPIPE does (exit status 128 + 13), files already written stay.
        _detach_stdout()
        return 141
    except JfdiInputError as e:
        print(f"jfdi: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        # A file problem not caught where it happened: still one line, naming the file.
        where = f"{e.filename}: " if e.filename else ""
        print(f"jfdi: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jfdi: interrupted", file=sys.stderr)
        return 130
    finally:
        process_started(None)  # an in-process call leaves no start for a later run


def _detach_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's final flush cannot fail again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
