"""``cosim plot LOG.mcap [...] --out DIR``: the paper's figures as PNG from MCAP logs or sweep folders."""
from __future__ import annotations

import argparse

from cosim.log.plot import write_figures
from cosim.log.reader import read_log
from cosim.sweep.select import expand_logs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim plot``."""
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap",
                        help="one or more cosim MCAP logs or sweep folders (overlaid)")
    parser.add_argument("--where", action="append", default=[], metavar="KEY=VALUE",
                        help="of a sweep folder, only the runs where KEY=VALUE (also !=, <, >; repeatable)")
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for the PNG files")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim plot``."""
    for path in write_figures([read_log(p) for p in expand_logs(args.logs, args.where)], args.out):
        print(path)
    return 0
