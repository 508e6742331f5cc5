"""How ``cosim run`` starts a node: forked from itself when that is safe, else a new interpreter.

A forked node calls the node's entry with the Scenario object (no command line); a new
interpreter runs ``cosim <verb>`` on the scenario as resolved, in a file
(:func:`cosim.service.launch.node_commands`). Either way the node gets its own process group,
dies with ``cosim run`` (``PR_SET_PDEATHSIG``), talks through pipes on stdout and stderr and
reports its progress and result on a third (:mod:`cosim.service.reports`). A fork
skips what a new interpreter spends before its start barrier: Python's start and the imports
(numpy, pydantic, zenoh, CasADi's runtime, SciPy's integrators for the plant), 1-2.5 s of CPU
per node on a shared 2-core machine, where ``cosim run`` has them loaded already.

A fork copies only the forking thread, so it is taken only while no thread but the BLAS
pools of numpy and SciPy (made fork-safe by OpenBLAS) runs here: no Python thread, no zenoh
runtime (its workers would be missing in the child), not inside a Ray worker. Elsewhere (a
library caller with threads, not Linux) the node is ``python -m cosim.cli ...``. A forked
node shares ``cosim run``'s command line; its process name says which it is (``cosim-plant``,
``cosim-controlle`` (a name has 15 characters), ``cosim-record``: ``ps -o pid,comm``, ``top``).
"""
from __future__ import annotations

import ctypes
import gc
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import IO

from cosim.errors import LIBRARY_ERRORS
from cosim.service.reports import ReportWriter


def _named_threads() -> list[str] | None:
    """Names of this process's native threads that carry a name of their own (Linux; None
    where that cannot be read). A BLAS pool's threads keep the process's name; zenoh's
    runtime ("app-0", "net-0", ...), gRPC's and Ray's threads name themselves."""
    try:
        own = Path("/proc/self/comm").read_text().strip()
        tasks = list(Path("/proc/self/task").iterdir())
    except OSError:
        return None
    names = []
    for task in tasks:
        try:
            names.append((task / "comm").read_text().strip())
        except OSError:
            pass  # a thread that ended while it was listed (one just joined, say)
    return [name for name in names if name != own]


def can_fork() -> bool:
    """Whether a node may be forked from this process now (see the module's docstring)."""
    return (sys.platform == "linux" and hasattr(os, "fork") and threading.active_count() == 1
            and _named_threads() == [])


def die_with_parent() -> None:
    """In a child: get SIGTERM if its parent dies, so no node outlives ``cosim run`` (Linux)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the nodes still stop when their peers vanish


class ForkedNode:
    """A node forked from this process, with the part of :class:`subprocess.Popen` that
    ``cosim run`` uses (``pid``, ``stdout``, ``stderr``, ``returncode``, ``poll``, ``wait``,
    ``send_signal``, ``terminate``, ``kill``) and its ``reports`` (:mod:`cosim.service.reports`).

    Parameters
    ----------
    name : str
        The node's verb (``"plant"``, ``"controller"``, ``"record"``): its process name and
        the prefix of its error lines.
    main : callable
        Called in the child with the child's :class:`~cosim.service.reports.ReportWriter`;
        returns the exit status (e.g. :func:`cosim.service.nodes.entry.node_process`).
    """

    def __init__(self, name: str, main: Callable[[ReportWriter], int]) -> None:
        self.args = [name]
        self.returncode: int | None = None
        out_r, out_w = os.pipe()
        err_r, err_w = os.pipe()
        rep_r, rep_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        gc.freeze()  # the parent's objects stay shared with the child, not copied by its collections
        try:
            pid = os.fork()
        except OSError:  # no process left (EAGAIN) or no memory: nothing started, nothing kept
            gc.unfreeze()
            for fd in (out_r, out_w, err_r, err_w, rep_r, rep_w):
                os.close(fd)
            raise
        if pid == 0:  # pragma: no cover - the child; it never returns
            for fd in (out_r, err_r, rep_r):
                os.close(fd)
            _child(name, main, out_w, err_w, rep_w)
        gc.unfreeze()
        for fd in (out_w, err_w, rep_w):
            os.close(fd)
        self.pid = pid
        self.stdout: IO[str] = os.fdopen(out_r, "r", buffering=1, encoding="utf-8", errors="replace")
        self.stderr: IO[str] = os.fdopen(err_r, "r", buffering=1, encoding="utf-8", errors="replace")
        self.reports: IO[str] = os.fdopen(rep_r, "r", buffering=1, encoding="utf-8")

    def poll(self) -> int | None:
        """The exit status (negative: killed by that signal), None while it runs."""
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the exit status; :class:`subprocess.TimeoutExpired` after ``timeout`` [s]."""
        if timeout is None:
            if self.returncode is None:
                self.returncode = os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
            return self.returncode
        deadline = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.01)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` unless the node has exited (and been waited for)."""
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _child(name: str, main: Callable[[ReportWriter], int], out_fd: int, err_fd: int, report_fd: int) -> None:
    """The forked node: the state of a fresh ``cosim <verb>`` process, then ``main``; errors
    end it as :func:`cosim.cli.main` ends a verb (status 2 with one line, 130 on an interrupt)."""
    code = 1
    try:
        os.setpgid(0, 0)
        die_with_parent()
        Path("/proc/self/comm").write_text(f"cosim-{name}"[:15])  # what ps -o comm and top show
        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        # As the interpreter sets it at start: a write to a socket its peer closed is an error, not
        # the end of the node (zenoh's TLS links write to sockets a peer may have just closed).
        signal.signal(signal.SIGPIPE, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        for fd in (devnull, out_fd, err_fd):
            os.close(fd)
        sys.stdin = open(0, closefd=False)  # noqa: SIM115 - the process's own streams, open until it exits
        sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", buffering=1, errors="backslashreplace", closefd=False)  # noqa: SIM115
        sys.argv = ["cosim", name]
        try:
            code = main(ReportWriter(report_fd))
        except LIBRARY_ERRORS as exc:
            print(f"cosim {name}: error: {exc}", file=sys.stderr)
            code = 2
        except KeyboardInterrupt:
            print(f"cosim {name}: interrupted", file=sys.stderr)
            code = 130
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - a child prints what killed it, as an interpreter would
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def start_process(command: list[str], report_fd: int | None = None) -> subprocess.Popen[str]:
    """Start ``command`` (``[python, "-m", "cosim.cli", verb, ...]``) in a new interpreter, as
    :class:`ForkedNode` starts a node: own process group, dying with this process, pipes on
    stdout and stderr; ``report_fd`` (the write end of its report pipe) is passed on to it."""
    return subprocess.Popen(
        command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, bufsize=1, preexec_fn=die_with_parent, pass_fds=() if report_fd is None else (report_fd,),
        # Own process group (Ctrl-C reaches only `cosim run`, which stops the nodes in
        # order) but the same session: a new session is a new scheduler autogroup, across
        # which the waiting nodes' sched_yield does not hand the CPU to a working peer.
        process_group=0,
    )
