"""What several verbs parse alike: the scenario with its overrides, a node's place in a run,
and argparse types for counts and durations."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from cosim.scenario import Scenario, load_scenario, parse_override
from cosim.service.nodes.common import NodeConfig
from cosim.service.reports import ReportWriter
from cosim.service.transport import NODES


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


def add_node_arguments(parser: argparse.ArgumentParser, *, optional_recorder: bool = True) -> None:
    """The arguments of a node verb: the scenario, the run id and the zenoh endpoints."""
    add_scenario_arguments(parser)
    parser.add_argument("--run-id", required=True, help="the run's id (same for every node of the run)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; default: the "
                             "scenario's, else loopback with a free port)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint of a peer, e.g. tcp/10.0.0.2:7447 (repeatable)")
    parser.add_argument("--wait-for-viewer", action="store_true",
                        help="the start barrier also waits for a live viewer (cosim view --from-start); "
                             "its loss still ends nothing")
    parser.add_argument("--pin", action="store_true",
                        help="once started, compute on the CPUs cosim run gives this node (on two CPUs: the "
                             "plant and the controller share the first, the recorder gets the second)")
    parser.add_argument("--report-fd", type=int, default=None, metavar="FD",
                        help="report the result (and the recorder's progress) as JSON lines on this open file "
                             "descriptor instead of the result line on stdout (how cosim run hears from its nodes)")
    if optional_recorder:
        parser.add_argument("--without", action="append", default=[], choices=("recorder",),
                            help="run without this node (no log)")


def config_from_args(args: argparse.Namespace, log_path: str | Path | None = None) -> NodeConfig:
    """The node's configuration from its command line."""
    scenario = scenario_from_args(args, log_path)
    peers = tuple(p for p in NODES if p not in getattr(args, "without", ()))
    watchers = ("viewer",) if args.wait_for_viewer else ()
    return NodeConfig(scenario, args.run_id, tuple(args.listen), tuple(args.connect), peers, watchers, args.pin)


def reports_from_args(args: argparse.Namespace) -> ReportWriter | None:
    """Where a node verb reports to (``--report-fd``), None for its result line on stdout."""
    return None if args.report_fd is None else ReportWriter(args.report_fd)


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
