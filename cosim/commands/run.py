"""``cosim run``: a scenario as three zenoh processes, summed up; ``--view`` follows it live."""
from __future__ import annotations

import argparse
import sys

from cosim.commands._arguments import add_scenario_arguments, scenario_from_args
from cosim.service.launch import run


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim run``."""
    add_scenario_arguments(parser)
    parser.add_argument("--log", default=None, metavar="PATH", help="MCAP file to write (default: logs/<run-id>.mcap)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout (times in s)")
    parser.add_argument("--view", nargs="?", const="window", metavar="window|serve|LIVE.rrd",
                        help="follow the run live in Rerun: a viewer window (the default), a web viewer "
                             "(serve; its URL printed) or a recording of the live view (a .rrd path)")
    parser.add_argument("--from-start", action="store_true",
                        help="the nodes wait for a viewer (--view's, or a cosim view joining with the printed "
                             "command, within [transport] timeout_s), so it shows sample 0")
    parser.add_argument("--listen", default=None, metavar="ADDR",
                        help="address the nodes listen on, so a viewer on another host can join: HOST or "
                             "PROTO/HOST:PORT, e.g. 10.0.0.2 or tcp/10.0.0.2:0 (port 0: picked free; default: "
                             "the scenario's [transport] listen, else 127.0.0.1)")
    parser.add_argument("--bind", default="127.0.0.1", metavar="ADDRESS",
                        help="address the --view serve web viewer listens on (default 127.0.0.1)")


def main(args: argparse.Namespace) -> int:
    """``cosim run``: exit status 0 if every node completed and the log is whole."""
    scenario = scenario_from_args(args, log_path=args.log)
    if args.view is None:
        summary = run(scenario, log=args.log, from_start=args.from_start, listen=args.listen,
                      scenario_name=args.scenario)
        print(summary.to_json() if args.json else summary.to_text(), flush=True)
        return 0 if summary.ok else 1
    from cosim.view.sinks import view_sinks, wait_for_interrupt

    # Before any node starts: no display, no rerun, a port taken is one line and nothing to clean up.
    with view_sinks(args.view, args.bind) as (sinks, viewer):
        if "web" in sinks.urls:
            print(f"cosim run: web viewer at {sinks.urls['web']}", file=sys.stderr, flush=True)
        summary = run(scenario, log=args.log, viewer=viewer, from_start=args.from_start, listen=args.listen,
                      scenario_name=args.scenario)
        print(summary.to_json() if args.json else summary.to_text(), flush=True)
        if "web" in sinks.urls and sys.stdin.isatty():
            print(f"cosim run: still serving {sinks.urls['web']} - Ctrl-C to stop", file=sys.stderr, flush=True)
            wait_for_interrupt()
    return 0 if summary.ok else 1
