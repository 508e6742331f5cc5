"""The ``cosim`` command line: one verb per module of :mod:`cosim.commands`, imported only when used.

Each verb's module exposes ``add_arguments(parser)`` and ``main(args) -> int``; argument
parsing lives only here and in :mod:`cosim.commands`.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from importlib import metadata

from cosim.errors import LIBRARY_ERRORS

#: verb -> (its module in cosim.commands, one-line help)
VERBS: dict[str, tuple[str, str]] = {
    "run": ("cosim.commands.run", "run a scenario: plant, controller and recorder as zenoh processes"),
    "plant": ("cosim.commands.plant", "run the plant node alone"),
    "controller": ("cosim.commands.controller", "run the controller node alone"),
    "record": ("cosim.commands.record", "run the recorder node alone"),
    "view": ("cosim.commands.view", "follow a running run live in Rerun (this host or another)"),
    "replay": ("cosim.commands.replay", "open MCAP logs in the Rerun viewer (or save .rrd / PNG)"),
    "plot": ("cosim.commands.plot", "write the paper's figures as PNG from MCAP logs"),
    "inspect": ("cosim.commands.inspect", "print what an MCAP log holds"),
    "recover": ("cosim.commands.recover", "salvage an MCAP log whose writer was killed"),
    "check": ("cosim.commands.check", "check a scenario, its plant and its derived co-state against finite differences"),
    "scenarios": ("cosim.commands.scenarios", "list the shipped scenarios (or print one with --show NAME)"),
    "sweep": ("cosim.commands.sweep", "run a sweep of a scenario on Ray (local cores or a cluster)"),
    "bench": ("cosim.commands.bench", "run the benchmarks (solver, table3, ...)"),
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cosim`` console script; returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="cosim", description="co-simulation for PMP-based NMPC")
    parser.add_argument("--version", action="version", version=f"cosim {metadata.version('cosim-pmp')}")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    chosen = argv[0] if argv else None
    for verb, (module, help_) in VERBS.items():
        sub = verbs.add_parser(verb, help=help_, description=help_)
        if verb == chosen:
            importlib.import_module(module).add_arguments(sub)
    args = parser.parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops every verb cleanly, also when it was started in the background by a
        # script, which leaves SIGINT ignored in the child (so Python would ignore it too).
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        code = int(importlib.import_module(VERBS[args.verb][0]).main(args) or 0)
        sys.stdout.flush()  # here, so that a reader gone (`| head`) is caught below, not at exit
        return code
    except BrokenPipeError:
        # The reader of stdout left (`cosim inspect LOG | head`): stop quietly, as a Unix filter
        # does. stdout goes to /dev/null, so that the interpreter's own last flush does not fail.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except LIBRARY_ERRORS as exc:
        print(f"cosim {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cosim {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
