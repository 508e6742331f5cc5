"""What several verbs parse alike: the scenario with its overrides, and argparse types for
counts and durations (a node's place in a run: :mod:`._nodes`)."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from cosim.scenario import Scenario, load_scenario, parse_override


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario and its overrides, as every verb that runs or checks one takes them."""
    parser.add_argument("scenario", nargs="?", default=None,
                        help="scenario TOML file or shipped name (default: the paper's example)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                        help="override a scenario key, e.g. --set run.x0=[30,45] --set controller.P=[100,350] "
                             "(dotted keys; VALUE is a TOML value; repeatable)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated time [s] (the same as --set run.duration=S)")
    parser.add_argument("--plant", default=None, metavar="PLANT",
                        help="'fmu:<path>' or 'python:<module:Class>' (the same as --set plant=PLANT)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                        help="lockstep: the plant waits for each control (deterministic); realtime: the plant "
                             "keeps the wall clock and holds the last control when one is late")


def scenario_from_args(args: argparse.Namespace, log_path: str | Path | None = None) -> Scenario:
    """Load the scenario named on the command line with its ``--set`` and flag overrides, in that order."""
    overrides = dict(parse_override(text) for text in args.settings)
    flags = {"run.duration": args.duration, "plant": args.plant, "run.mode": args.mode, "log.path": log_path}
    overrides |= {key: value for key, value in flags.items() if value is not None}
    return load_scenario(args.scenario, overrides)


def positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return value


def positive_duration(text: str) -> float:
    """An argparse type: a positive, finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value
