"""``cosim check [SCENARIO] [--json]``: validate a scenario and check its plant and its derived co-state."""
from __future__ import annotations

import argparse

from cosim import jsonable
from cosim.check import check
from cosim.commands._arguments import add_scenario_arguments, scenario_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``cosim check [SCENARIO] [--json]``."""
    add_scenario_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def main(args: argparse.Namespace) -> int:
    """Load, step, derive and check; exit 0 if every check passes, 1 otherwise."""
    report = check(scenario_from_args(args))
    print(jsonable.dumps(report.as_dict(), indent=2) if args.json else report.in_words())
    return 0 if report.ok else 1
