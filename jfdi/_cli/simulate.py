"""``jfdi simulate``."""

from __future__ import annotations

import math
from pathlib import Path

from .._errors import JfdiInputError


def simulate_command(args) -> int:
    from .._bondgraph.library import load_model
    from .._simulate.single import FaultSpec, run_single

    for name in ("t_end", "dt", "noise"):
        v = getattr(args, name)
        if not math.isfinite(v):
            raise JfdiInputError(f"--{name.replace('_', '-')} must be finite (got {v})")
    if args.noise < 0:
        raise JfdiInputError(f"--noise must be >= 0 (got {args.noise})")
    if args.threshold is not None and not (math.isfinite(args.threshold) and args.threshold > 0):
        raise JfdiInputError(f"--threshold must be a positive number (got {args.threshold})")
    out = Path(args.out)
    if not out.parent.is_dir():
        raise JfdiInputError(f"--out {out}: folder {out.parent} does not exist")
    if out.is_dir():
        raise JfdiInputError(f"--out {out}: is a folder; give a file name")
    model = load_model(args.model)
    faults = [FaultSpec.parse(s) for s in args.fault]
    run = run_single(
        model,
        faults,
        t_end=args.t_end,
        dt=args.dt,
        noise=args.noise,
        seed=args.seed,
        threshold=args.threshold,
        window=args.window,
        form="parallel" if args.parallel else "measured",
    )
    run.to_csv(out)
    print(f"model {model.name}: {len(run.trajectory['t'])} samples written to {out}")
    print(f"status: {run.status}")
    print(
        f"detection threshold: {run.threshold:.6g} J; max |R_d| = "
        f"{abs(run.trajectory['R_d']).max():.6g} J"
    )
    if run.detected:
        print(f"alarm at t = {run.alarm:.6g} s")
        print("residual pattern: {" + ", ".join(sorted(run.pattern)) + "}")
        print(
            "isolated class: "
            + ("unknown" if run.isolated is None else "{" + ", ".join(sorted(run.isolated)) + "}")
        )
    else:
        print("no alarm")
    return 0
