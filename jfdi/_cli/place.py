"""``jfdi place``: where to put the sensors."""

from __future__ import annotations


def _names(sensors) -> str:
    return ", ".join(sensors) or "(installed sensors only)"


def place_command(args) -> int:
    from .._place.place import place

    result = place(
        args.model,
        args.candidates,
        max_sensors=args.max_sensors,
        study=args.study,
        top=args.top,
        out=args.out,
    )
    d = result.to_json()
    classes = "  ".join("{" + ", ".join(c) + "}" for c in d["max_isolation"])
    print(f"best isolation (every candidate installed): {classes}")
    print(f"minimal sets ({d['search']['examined']} sets derived):")
    for m in d["minimal_sets"]:
        print(f"  {_names(m['sensors'])}  (cost {m['cost']:g})")
    if not d["minimal_sets"]:
        print(f"  none of at most {d['max_sensors']} sensors reaches it")
    for e in d.get("ranking", []):
        delay = e["delay"]["median"]
        print(
            f"  #{e['rank']} {_names(e['sensors'])}: detection {e['detection_rate']:.3f}, "
            f"false alarms {e['false_alarm_rate']:.3f}, median delay "
            + ("none" if delay is None else f"{delay:.3g} s")
            + (" (Pareto)" if e["pareto"] else "")
        )
    print(
        f"results in {args.out}/ (placement.json"
        + (", figures/, sets/)" if "ranking" in d else ")")
    )
    return 0
