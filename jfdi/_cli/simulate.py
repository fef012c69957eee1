"""``jfdi simulate``."""

from __future__ import annotations

from pathlib import Path

from .. import _validate as V
from .._errors import JfdiInputError
from .._io import writable_folder


def simulate_command(args) -> int:
    from .._bondgraph.library import load_model
    from .._scenario.faults import FaultSpec, check_faults
    from .._simulate.single import run_single

    # Each flag's type and range are checked by argparse (jfdi._validate); here what needs
    # several flags, the output path, and the model.
    if args.dt > args.t_end:
        raise JfdiInputError(f"--dt {args.dt} must not exceed --t-end {args.t_end}")
    if args.window is not None:
        try:
            V.window(args.window, args.dt, args.t_end, dt_name="--dt", t_end_name="--t-end")
        except V.Invalid as e:
            raise JfdiInputError(f"--window: {e}") from None
    out = Path(args.out)
    if out.is_dir():
        raise JfdiInputError(f"--out {out}: is a folder; give a file name")
    writable_folder(out.parent, f"--out {out}: folder")
    if not out.parent.is_dir():
        raise JfdiInputError(f"--out {out}: folder {out.parent} does not exist")
    model = load_model(args.model)
    faults = [FaultSpec.parse(s) for s in args.fault]
    check_faults(model, faults, args.t_end, where="--fault")  # named as the flag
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
    if run.sensed:
        print(f"measured: the detectors {', '.join(model.detector_names)}")
    if not run.families:
        print(run.unavailable())
        return 0
    print(
        f"detection threshold: {run.threshold:.6g} J; max |R_d| = "
        f"{abs(run.trajectory['R_d']).max():.6g} J"
    )
    if run.detected:
        print(f"alarm at t = {run.alarm:.6g} s")
        print("residual pattern: {" + ", ".join(sorted(run.pattern)) + "}")
        classes = run.isolated_classes
        what = "isolated classes: " if len(classes) > 1 else "isolated class: "
        sets = " + ".join("{" + ", ".join(sorted(c)) + "}" for c in classes)
        print(what + (sets or "unknown"))
    else:
        print("no alarm")
    return 0
