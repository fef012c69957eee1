"""``jfdi run`` and ``jfdi report``."""

from __future__ import annotations


def run_command(args) -> int:
    from .._run import run_study

    study = args.study if args.study is not None else "paper_dc_motor"
    out = args.out if args.out is not None else "jfdi-results"
    run_study(study, out, scenarios=args.scenarios, scheduler=args.scheduler)
    print(f"results in {out}/ (scenarios.parquet, summary.json, figures/)")
    return 0


def report_command(args) -> int:
    from .._report.report import report

    report(args.dir)
    return 0
