"""``cosim view RUN-ID``: follow a running run live in Rerun, from this host or another."""
from __future__ import annotations

import argparse
import dataclasses
import sys

from cosim import messages
from cosim.errors import CosimError
from cosim.scenario import load_scenario
from cosim.service.nodes import common
from cosim.service.nodes.common import NodeResult
from cosim.view.live import NAME, follow
from cosim.view.sinks import LOOPBACK, NoDisplayError, Sinks, off_the_loop, wait_for_interrupt


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim view``."""
    parser.add_argument("run_id", metavar="RUN-ID", help="the run to follow (as printed by cosim run)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint of one of the run's nodes, e.g. tcp/10.0.0.2:7449 (repeatable)")
    parser.add_argument("--scenario", default=None, metavar="SCENARIO",
                        help="the run's scenario (file or shipped name): its [transport] TLS, user/password and "
                             "timeout (needed to join a run that uses TLS or a password)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint to listen on (default: loopback, a free port)")
    parser.add_argument("--save", metavar="LIVE.rrd",
                        help="record what the viewer shows into this file (alone: no window, headless)")
    parser.add_argument("--to", metavar="URL",
                        help="send to a running Rerun viewer or server, e.g. rerun+http://127.0.0.1:9876/proxy")
    parser.add_argument("--serve", action="store_true",
                        help="a web viewer instead of a native window (its URL is printed)")
    parser.add_argument("--bind", default=LOOPBACK, metavar="ADDRESS",
                        help=f"address the web viewer listens on (default {LOOPBACK}; 0.0.0.0: every interface)")
    parser.add_argument("--port", type=int, default=0, help="gRPC port of --serve (default: a free one)")
    parser.add_argument("--web-port", type=int, default=0, help="web viewer port of --serve (default: a free one)")
    parser.add_argument("--from-start", action="store_true",
                        help="say so if the run was already going (start the nodes with --wait-for-viewer)")
    parser.add_argument("--timeout", type=float, default=30.0, metavar="S",
                        help="how long to wait for the run's first message (default 30 s)")
    parser.add_argument("--stay", action="store_true",
                        help="with --serve: keep serving after the run ended, until Ctrl-C")


def main(args: argparse.Namespace) -> int:
    """``cosim view``: follow a run live in Rerun; exit status 0 unless the run's nodes vanished.

    Prints the viewer's :class:`~cosim.service.nodes.common.NodeResult` line (``extra``: the
    samples shown, the thinning, the lag) on stdout and a summary on stderr.
    """
    messages.check_run_id(args.run_id)
    # The scenario's security and timeout; its endpoints are the nodes' (this host's are on the command line).
    transport = None if args.scenario is None else \
        dataclasses.replace(load_scenario(args.scenario).transport, listen=(), connect=())
    off_the_loop()
    spawn = not (args.serve or args.save or args.to)
    try:
        sinks = Sinks(spawn=spawn, serve=args.serve, save=args.save, to=args.to, bind=args.bind,
                      grpc_port=args.port, web_port=args.web_port)
    except NoDisplayError as exc:
        raise CosimError(f"{exc}; use --serve (a web viewer on {args.bind}, its URL printed) or --save LIVE.rrd") \
            from None
    with sinks:
        if "web" in sinks.urls:
            print(f"web viewer: {sinks.urls['web']}", flush=True)
        result = follow(args.run_id, connect=tuple(args.connect), listen=tuple(args.listen), transport=transport,
                        sinks=sinks, from_start=args.from_start, timeout_s=args.timeout)
        status = 0 if result.ended != "nodes_gone" else 1
        code = {"run_ended": "completed", "detached": "interrupted", "nodes_gone": "peer_lost"}[result.ended]
        extra = {"first_k": result.first_k, "last_k": result.last_k, "every": result.every,
                 "thinned": result.thinned, "lag_median_s": result.lag_median_s, "lag_max_s": result.lag_max_s}
        common.report(NodeResult(NAME, code != "peer_lost", code, f"the viewer {result.ended.replace('_', ' ')}",
                                 result.samples, rejected=result.rejected, extra=extra))
        print(f"viewer: {result.ended.replace('_', ' ')}; showed samples {result.first_k}..{result.last_k} "
              f"({result.samples} rows, {result.thinned} thinned out), lag median {result.lag_median_s * 1e3:.0f} ms "
              f"max {result.lag_max_s * 1e3:.0f} ms", file=sys.stderr, flush=True)
        if args.serve and args.stay and result.ended != "detached":
            print(f"the run is over; still serving {sinks.urls['web']} - Ctrl-C to stop", flush=True)
            wait_for_interrupt()
    return status
