"""``cosim record``: the recorder node alone (on this host or another)."""
from __future__ import annotations

import argparse

from cosim.commands._arguments import add_node_arguments, config_from_args
from cosim.service.nodes import common, recorder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim record``."""
    add_node_arguments(parser, optional_recorder=False)
    parser.add_argument("--log", default=None, metavar="PATH", help="MCAP file to write (default: logs/<run-id>.mcap)")
    parser.add_argument("--progress", action="store_true", help="print progress lines (JSON) on stdout")


def main(args: argparse.Namespace) -> int:
    """``cosim record``: run the recorder node; exit status 0 if the run completed and the log is whole."""
    recorder.enter_process()
    return common.report(recorder.run(config_from_args(args, log_path=args.log), progress=args.progress))
