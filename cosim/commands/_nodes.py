"""What the three node verbs (``cosim plant | controller | record``) parse alike: the scenario,
the run id, the zenoh endpoints and where the node reports to."""
from __future__ import annotations

import argparse
from pathlib import Path

from cosim.commands._arguments import add_scenario_arguments, scenario_from_args
from cosim.service.nodes.common import NodeConfig
from cosim.service.reports import ReportWriter
from cosim.service.transport import NODES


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
