"""Replay MCAP logs in Rerun (``cosim replay``), in the layout of :mod:`cosim.view.blueprint`.

Every log becomes one run under ``/<run label>/`` of a single recording, so several logs
overlay in the same views (the paper's Fig. 5). The rows go in bulk with ``send_columns``
through :class:`cosim.view.series.RunSeries`, the same code the live view streams with
(its docstring lists the entities).
"""
from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence

from cosim.errors import CosimError
from cosim.log.reader import RunLog, read_log
from cosim.view.blueprint import Blueprint, blueprint, phase_bounds
from cosim.view.series import PALETTE, RecordingStream, RunSeries, histogram_edges, new_recording
from cosim.view.sinks import LOOPBACK, NoDisplayError, Sinks, wait_for_interrupt


def labels(runs: Sequence[RunLog]) -> list[str]:
    """Entity-path root of each run: its run id, made unique by a suffix."""
    seen: dict[str, int] = {}
    out = []
    for run in runs:
        base = run.run_id or "run"
        seen[base] = seen.get(base, 0) + 1
        out.append(base if seen[base] == 1 else f"{base}_{seen[base]}")
    return out


def layout(runs: Sequence[RunLog]) -> Blueprint:
    """The shared layout, its phase plane fitted to the states and references of ``runs``."""
    xy = [a[:, :2] for r in runs for a in (r.x, r.x_ref) if a.shape[1] >= 2]
    return blueprint(labels(runs), phase_bounds(xy), estimation=any(r.x_est.shape[1] for r in runs))


def recording(runs: Sequence[RunLog]) -> tuple[RecordingStream, Blueprint]:
    """A fresh recording stream (not yet connected to a sink) and the layout for ``runs``."""
    names = labels(runs)
    rec = new_recording(f"replay-{'-'.join(names)}-{time.time_ns()}")
    return rec, layout(runs)


def send(rec: RecordingStream, runs: Sequence[RunLog]) -> None:
    """Send every run's columns to ``rec`` (connect its sink first)."""
    names = labels(runs)
    edges = histogram_edges([r.solve_time for r in runs])
    rec.send_recording_name(" vs ".join(names))
    for i, (run, label) in enumerate(zip(runs, names, strict=True)):
        series = RunSeries(rec, label, PALETTE[i % len(PALETTE)])
        series.send(run)
        series.send_summary(edges)
        series.send_Ts()


def save(runs: Sequence[RunLog], path: str | os.PathLike[str]) -> None:
    """Write the recording of ``runs`` with its layout to an ``.rrd`` file (headless)."""
    rec, layout_ = recording(runs)
    rec.save(os.fspath(path), default_blueprint=layout_)
    send(rec, runs)
    rec.flush()
    rec.disconnect()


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
    from cosim.sweep.select import expand_logs

    runs = [read_log(path) for path in expand_logs(args.logs, args.where)]
    if args.png:
        from cosim.log.plot import write_figures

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
