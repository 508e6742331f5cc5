"""``cosim sweep FILE [--address ADDR] [--workers N] [--resume DIR]``: a sweep on Ray, summed up.

The sweep file and every run's scenario are validated before Ray starts (a problem: one line
per problem, exit status 2, nothing started). Then the progress bar, and at the end the
summary (:mod:`cosim.sweep.summary`). Ctrl-C stops the workers, keeps every finished row and log, and
prints the command that finishes the sweep (exit status 130).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cosim.commands._arguments import positive_int
from cosim.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim sweep``."""
    parser.add_argument("file", nargs="?", metavar="FILE", help="the sweep file (TOML; default with --resume: "
                        "the one in DIR)")
    parser.add_argument("--address", metavar="ADDR", help="an existing Ray cluster: HOST:6379, or ray://HOST:10001 "
                        "through Ray Client (default: a local Ray started here, loopback only)")
    parser.add_argument("--workers", type=positive_int, metavar="N", help="local: CPUs of the Ray started here "
                        "(default: every core); cluster: at most N runs at once")
    parser.add_argument("--resume", metavar="DIR", help="finish the sweep in DIR (logs/sweeps/<id>): run only "
                        "the runs without a row")
    parser.add_argument("--runtime-env", metavar="JSON", help="Ray runtime environment for the workers, e.g. "
                        "'{\"working_dir\": \".\"}' (see the README's Sweeps)")
    parser.add_argument("--out", metavar="DIR", help="folder of new sweep folders (default: <[log] dir>/sweeps)")
    parser.add_argument("--json", action="store_true", help="print the table as JSON lines instead of the summary")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim sweep``."""
    from cosim import jsonable
    from cosim.sweep.driver import GIVEN, open_sweep, read_record
    from cosim.sweep.summary import format_summary

    file = args.file
    if file is None:
        if args.resume is None:
            raise ConfigError("give a sweep file (cosim sweep sweep.toml) or a sweep folder to finish (--resume DIR)")
        file = Path(args.resume) / GIVEN
    runtime_env = None
    if args.runtime_env:
        try:
            runtime_env = json.loads(args.runtime_env)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"--runtime-env is not JSON ({exc}); write e.g. '{{\"working_dir\": \".\"}}'") from None
    sweep = open_sweep(file, resume=args.resume, root=args.out)
    if args.address is not None:
        from cosim.sweep.engine import check_address

        check_address(args.address)  # before the line below: a dead address is this command's only line
    def started() -> None:  # once Ray runs: a cluster that cannot be joined gives the error line alone
        print(f"cosim sweep: {len(sweep.plan.runs)} runs into {sweep.folder}", file=sys.stderr, flush=True)

    try:
        result = sweep.run(workers=args.workers, address=args.address, runtime_env=runtime_env,
                           progress=not args.json, started=started)
    except KeyboardInterrupt:
        print(f"cosim sweep: interrupted; the finished rows and logs are in {sweep.folder}; finish with\n"
              f"  cosim sweep --resume {sweep.folder}", file=sys.stderr, flush=True)
        return 130
    if args.json:
        for row in result.rows:
            print(jsonable.dumps(row))
    else:
        print(format_summary(result.folder, result.rows, read_record(result.folder), result.wall_s), flush=True)
    return 0 if all(row["status"] == "ok" for row in result.rows) else 1
