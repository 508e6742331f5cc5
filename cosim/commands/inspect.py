"""``cosim inspect LOG.mcap [--json]``: what an MCAP log (or a sweep folder) holds."""
from __future__ import annotations

import argparse

from cosim import jsonable
from cosim.log.inspect import format_summary, summarize
from cosim.log.reader import read_log
from cosim.sweep.select import is_sweep_folder
from cosim.sweep.summary import inspect_sweep


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim inspect``."""
    parser.add_argument("log", metavar="LOG.mcap", help="a cosim MCAP log, or a sweep folder (its summary)")
    parser.add_argument("--where", action="append", default=[], metavar="KEY=VALUE",
                        help="of a sweep folder, only the runs where KEY=VALUE (also !=, <, >; repeatable)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON (times in s)")
    parser.add_argument("--given", action="store_true", help="show the scenario as given instead of as run")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim inspect``."""
    if is_sweep_folder(args.log):
        print(inspect_sweep(args.log, args.where, as_json=args.json))
        return 0
    summary = summarize(read_log(args.log))
    print(jsonable.dumps(summary, indent=2) if args.json else format_summary(summary, args.given))
    return 0
