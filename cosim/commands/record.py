"""``cosim record``: the recorder node alone (on this host or another)."""
from __future__ import annotations

import argparse
from collections.abc import Mapping

from cosim import jsonable
from cosim.commands._nodes import add_node_arguments, config_from_args, reports_from_args
from cosim.service.nodes.entry import node_process

#: Prefix of a progress line on stdout (``--progress``; JSON follows).
PROGRESS_PREFIX = "cosim-progress "


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim record``."""
    add_node_arguments(parser, optional_recorder=False)
    parser.add_argument("--log", default=None, metavar="PATH", help="MCAP file to write (default: logs/<run-id>.mcap)")
    parser.add_argument("--progress", action="store_true", help="print progress lines (JSON) on stdout")


def main(args: argparse.Namespace) -> int:
    """``cosim record``: run the recorder node; exit status 0 if the run completed and the log is whole."""
    config = config_from_args(args, log_path=args.log)
    return node_process("recorder", config, reports_from_args(args), progress=_print_progress if args.progress else None)


def _print_progress(values: Mapping[str, float]) -> None:
    print(PROGRESS_PREFIX + jsonable.dumps(values), flush=True)
