"""`rtctl list [WHAT]`: what a run can be given: scenarios, controllers, faults, drivers, configs."""

from __future__ import annotations

import argparse

KINDS = ("scenarios", "controllers", "faults", "drivers", "configs")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="list the shipped scenarios and configs, the controllers, faults and drivers",
                       description="List what the other commands accept by name, one per line with a "
                                   "short description. Without WHAT: every kind, under a heading each.")
    p.add_argument("what", nargs="?", choices=KINDS, help="one kind only (default: all)")
    p.set_defaults(func=main)


def entries(kind: str) -> list[tuple[str, str]]:
    """(name, description) pairs of one kind."""
    if kind == "scenarios":
        from rtctl.reference.scenario import load_scenario, scenario_names

        out = []
        for name in scenario_names():
            s = load_scenario(name)
            out.append((name, f"{s.description} ({s.duration_s:g} s, {s.evaluation} metrics)"))
        return out
    if kind == "controllers":
        from rtctl.controllers import CONTROLLER_NAMES
        from rtctl.studies.plotting import LABELS

        return [(n, LABELS.get(n, n)) for n in CONTROLLER_NAMES]
    if kind == "faults":
        from rtctl.hil.plant.faults import FAULT_DESCRIPTIONS, FAULT_NAMES

        return [(n, FAULT_DESCRIPTIONS[n]) for n in FAULT_NAMES]
    if kind == "drivers":
        from rtctl.drivers.registry import BACKENDS, DRIVER_NAMES

        return [(n, f"{BACKENDS[n][0]}.{BACKENDS[n][1]}") for n in DRIVER_NAMES]
    from rtctl.config import configs_dir, load_config

    out = []
    for p in sorted(configs_dir().glob("*.yaml")):
        cfg = load_config(p)
        out.append((p.name, f"driver {cfg.driver.name}, {cfg.loop.rate_hz:g} Hz"))
    return out


def main(args: argparse.Namespace) -> int:
    kinds = [args.what] if args.what else list(KINDS)
    for i, kind in enumerate(kinds):
        rows = entries(kind)
        if len(kinds) > 1:
            print(("\n" if i else "") + f"{kind}:")
        width = max((len(n) for n, _ in rows), default=0)
        for name, text in rows:
            print(f"{'  ' if len(kinds) > 1 else ''}{name.ljust(width)}  {text}")
    return 0
