"""``jfdi detect``."""

from __future__ import annotations

from .._errors import JfdiInputError


def threshold_arg(s: str) -> tuple[str, tuple[float, ...]]:
    """``FAMILY=J`` or ``FAMILY=J1,J2,...`` → (family, numbers); checked by argparse."""
    import argparse

    family, sep, rest = s.partition("=")
    if not sep or not family.strip() or not rest.strip():
        raise argparse.ArgumentTypeError(f"expected FAMILY=J, e.g. energy=0.01 (got {s!r})")
    vals = []
    for part in rest.split(","):
        try:
            v = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{family.strip()}: not a number ({part!r})") from None
        vals.append(v)
    return family.strip(), tuple(vals)


def detect_command(args) -> int:
    from .._recorded.pipeline import detect
    from .._recorded.result import check_out
    from .._registry import FAMILIES, REGISTRY

    given = {}
    for family, vals in args.threshold:
        if family not in FAMILIES:
            raise JfdiInputError(
                f"--threshold: unknown family {family!r} (families: {', '.join(FAMILIES)})"
            )
        if family in given:
            raise JfdiInputError(f"--threshold {family}: given twice")
        one = REGISTRY[family].components == "one"
        given[family] = vals[0] if one and len(vals) == 1 else vals
    check_out(args.out)
    det = detect(
        args.model,
        args.data,
        out=args.out,
        study=args.study,
        thresholds=given,
        window=args.window,
        fit_window=args.fit_window,
        onset_window=args.onset_window,
    )
    print(f"model {det.model}: {len(det.residuals)} samples of {det.source}")
    print(f"thresholds: {det.calibration['description']}")
    for name, f in det.families.items():
        d = REGISTRY[name]
        if d.components == "one":
            if f.get("statistic", "max") == "max":
                unit = " J" if d.joules else ""
                print(
                    f"detection threshold: {f['threshold']:.6g}{unit}; "
                    f"max |{d.symbol}| = {f['score']:.6g}{unit}"
                )
        elif d.pattern == "components" and "threshold" in f:
            over = [n for n, v in f["score"].items() if v > f["threshold"][n]]
            first = "no alarm" if f["alarm"] is None else f"alarm at t = {f['alarm']:.6g} s"
            print(f"{d.words} (max): {first}; over their thresholds: {{{', '.join(over)}}}")
    for name in det.settings.get("detect", ()):
        f = det.families[name]
        one = REGISTRY[name].components == "one"
        stat = f if one else f["statistic"]
        kind = stat["statistic"] if one else stat["name"]
        when = "no alarm" if stat["alarm"] is None else f"alarm at t = {stat['alarm']:.6g} s"
        print(
            f"study rule, {name} family ({kind}): score {stat['score']:.6g}, "
            f"threshold {stat['threshold']:.6g}; {when}"
        )
    if not det.detected:
        print("no alarm")
    else:
        print(f"alarm at t = {det.alarm:.6g} s")
        print("residual pattern: {" + ", ".join(det.pattern) + "}")
        print(f"isolated class: {{{det.isolated}}}")
        for name, est in det.estimate.items():
            from .._report.style import interval_text  # digits that keep the bounds apart

            value = f"{est.value:.6g}" if est.ci95 is None else interval_text(est.value, *est.ci95)
            print(
                f"estimate {name} = {value} from t = {est.onset:.6g} s "
                f"(± {est.onset_resolution:g} s), cost {est.cost:.6g}"
            )
    if det.ignored_columns:
        print("ignored columns: " + ", ".join(det.ignored_columns))
    print(f"written: {args.out}/detection.json, residuals.parquet, figures/detection.png")
    return 0
