"""``cosim replay LOG.mcap [...]``: MCAP logs (or sweep folders) in the Rerun viewer, a .rrd file or PNG."""
from __future__ import annotations

import argparse

from cosim.errors import CosimError
from cosim.log.reader import read_log
from cosim.sweep.select import expand_logs
from cosim.view.replay import recording, save, send
from cosim.view.sinks import LOOPBACK, NoDisplayError, Sinks, wait_for_interrupt


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim replay``."""
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap",
                        help="one or more cosim MCAP logs or sweep folders (overlaid)")
    parser.add_argument("--where", action="append", default=[], metavar="KEY=VALUE",
                        help="of a sweep folder, only the runs where KEY=VALUE (also !=, <, >; repeatable)")
    parser.add_argument("--save", metavar="OUT.rrd", help="write a .rrd file instead of opening a viewer")
    parser.add_argument("--serve", action="store_true", help="serve the recording for a remote viewer (gRPC + web)")
    parser.add_argument("--bind", default=LOOPBACK, metavar="ADDRESS",
                        help=f"address --serve listens on (default {LOOPBACK}, this host only; 0.0.0.0: every interface)")
    parser.add_argument("--port", type=int, default=9876, help="gRPC port for --serve (default 9876)")
    parser.add_argument("--web-port", type=int, default=9090, help="web viewer port for --serve (default 9090)")
    parser.add_argument("--png", metavar="DIR", help="also write the paper's figures as PNG into DIR")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim replay``."""
    runs = [read_log(path) for path in expand_logs(args.logs, args.where)]
    if args.png:
        from cosim.log.plot import write_figures  # matplotlib: only when asked

        for path in write_figures(runs, args.png):
            print(path)
    if args.save:
        save(runs, args.save)
        print(f"wrote {args.save}")
    if args.serve:
        rec, layout_ = recording(runs)
        with Sinks(serve=True, bind=args.bind, grpc_port=args.port, web_port=args.web_port) as sinks:
            sinks.attach(rec, layout_)
            send(rec, runs)
            rec.flush()
            print(f"serving {sinks.urls['grpc']}\n  native viewer: rerun {sinks.urls['grpc']}\n"
                  f"  web viewer:    {sinks.urls['web']}\nCtrl-C to stop", flush=True)
            wait_for_interrupt()
            rec.disconnect()
    if not (args.save or args.serve or args.png):
        rec, layout_ = recording(runs)
        try:
            sinks = Sinks(spawn=True)
        except NoDisplayError as exc:
            raise CosimError(f"{exc}; use --save OUT.rrd (a file to open elsewhere) or --serve "
                             f"(a web viewer on {args.bind}, its URL printed)") from None
        with sinks:
            sinks.attach(rec, layout_)
            send(rec, runs)
            rec.flush()
    return 0
