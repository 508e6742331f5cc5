"""``cosim scenarios [--show NAME]``: the shipped scenarios, each with one line of what it shows."""
from __future__ import annotations

import argparse

from cosim.errors import ConfigError
from cosim.scenario.catalogue import descriptions
from cosim.scenario.load import load_source, shipped_scenarios


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim scenarios``."""
    parser.add_argument("--show", metavar="NAME", help="print the TOML of one shipped scenario (a starting point)")


def main(args: argparse.Namespace) -> int:
    """List the shipped scenarios, or print one."""
    if args.show:
        file = load_source(args.show) if args.show in shipped_scenarios() else None
        if file is None:
            raise ConfigError(f"no shipped scenario {args.show!r}; shipped: {', '.join(shipped_scenarios())}")
        print(file.read_text(encoding="utf-8"), end="")
        return 0
    entries = descriptions()
    width = max(map(len, entries))
    for name, description in entries.items():
        print(f"{name:<{width}}  {description}")
    print("\nrun one with `cosim run NAME`; copy one with `cosim scenarios --show NAME > mine.toml`")
    return 0
