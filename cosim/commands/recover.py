"""``cosim recover BROKEN.mcap FIXED.mcap``: salvage an MCAP log whose writer was killed."""
from __future__ import annotations

import argparse

from cosim.log.recover import recover


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim recover``."""
    parser.add_argument("broken", metavar="BROKEN.mcap", help="log whose writer was killed")
    parser.add_argument("fixed", metavar="FIXED.mcap", help="new, finished log to write")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim recover``."""
    report = recover(args.broken, args.fixed)
    if report.complete:
        print(f"{args.broken} was complete; copied it to {args.fixed}")
    else:
        for chunk in report.lost:
            print(f"lost a damaged chunk: {chunk.in_words()}; every intact chunk after it is kept")
        if report.stopped != "footer":
            lost = report.bytes_total - report.bytes_salvaged
            print(f"read {args.broken} up to byte {report.bytes_salvaged} of {report.bytes_total} "
                  f"({lost} bytes lost at the end; stopped at: {report.stopped})")
    for topic, count in report.counts.items():
        print(f"  {topic}: {count} messages")
    print(f"  metadata: {', '.join(report.metadata) or 'none'}")
    print(f"wrote {args.fixed}")
    return 0
