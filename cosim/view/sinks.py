"""Where a recording goes: a spawned Rerun viewer, a web viewer on one address, an ``.rrd`` file.

The ``rerun`` processes are started here, not by ``rr.spawn`` / ``rr.serve_web_viewer``:
``rr.spawn`` on a machine without a display waits for a viewer that never comes (a gRPC
traceback, and the dead viewer left unreaped), and ``rr.serve_web_viewer`` listens on
every interface. A spawned viewer is checked for first (:func:`display_missing`), then
started in its own session and waited for until it accepts connections; it outlives the
command that spawned it (a desktop window). ``rerun --serve-web --bind ADDRESS`` serves
the gRPC proxy and the web viewer on the one address asked for (127.0.0.1 by default) and
lives as long as its :class:`Sinks`.
"""
from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType, TracebackType

import rerun as rr
import rerun.blueprint as rrb

from cosim.errors import CosimError

#: Default address of every server of a view (gRPC, web viewer, spawned viewer).
LOOPBACK = "127.0.0.1"
#: How long a started ``rerun`` process gets to accept connections [s].
START_TIMEOUT_S = 30.0


def interrupt_flag() -> list[bool]:
    """A flag that Ctrl-C and SIGTERM set (handlers installed now).

    Rerun's SDK installs its own SIGINT handler once a sink is set, which swallows Ctrl-C;
    installed after it, these handlers take it back, and a loop that polls the flag stops
    between calls instead of inside one.
    """
    flag = [False]

    def handler(signum: int, frame: FrameType | None) -> None:
        flag[0] = True

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, handler)
    return flag


def wait_for_interrupt() -> None:
    """Sleep until Ctrl-C or SIGTERM."""
    flag = interrupt_flag()
    while not flag[0]:
        time.sleep(0.1)


class NoDisplayError(CosimError):
    """A native viewer was asked for on a machine without a display."""


def display_missing() -> str:
    """Why no native viewer window can open here ("" if one can): Linux without X11 or Wayland."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    return ""


def _rerun_executable() -> str:
    """The Rerun binary itself: the ``rerun`` on PATH is a Python wrapper whose child would
    outlive a terminated wrapper."""
    import rerun_cli

    path = os.environ.get("RERUN_CLI_PATH") or str(Path(rerun_cli.__file__).parent / "rerun")
    path += ".exe" if sys.platform.startswith("win") and not path.endswith(".exe") else ""
    if not Path(path).exists():
        raise CosimError(f"the Rerun binary of rerun-sdk is missing ({path}); reinstall rerun-sdk")
    return path


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _connect_host(bind: str) -> str:
    """The address a client on this host uses for a server bound to ``bind``."""
    return LOOPBACK if bind in ("0.0.0.0", "::", "") else bind


def off_the_loop() -> None:
    """Make this process yield to the run's nodes: a lower priority (nice +10) and, on two
    CPUs, the recorder's CPU rather than the one of the lockstep pair (Linux)."""
    from cosim.service.cpus import node_cpus

    try:
        os.nice(10)
        cpus = node_cpus("viewer", os.sched_getaffinity(0))
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
    except (OSError, AttributeError):
        pass  # not Linux, or not allowed: it only competes harder for the CPU


def _served_by_us() -> None:
    """In a server's child: off the run's loop, and SIGTERM when its parent dies (even by
    ``kill -9``), so no server outlives the command that serves (Linux)."""
    off_the_loop()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: close() still stops it


def _start(command: list[str], ports: list[tuple[str, int]], what: str, *, own_session: bool) -> subprocess.Popen:
    """Start ``command`` off the run's loop (:func:`off_the_loop`) and wait until each (host,
    port) accepts; the child is reaped on failure."""
    log = tempfile.TemporaryFile(mode="w+")
    child = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                             start_new_session=own_session,
                             preexec_fn=off_the_loop if own_session else _served_by_us)
    deadline = time.monotonic() + START_TIMEOUT_S
    waiting = list(ports)
    try:
        while waiting:
            if child.poll() is not None:
                log.seek(0)
                lines = [line.strip() for line in log.read().splitlines() if line.strip()]
                raise CosimError(f"the {what} exited at once (status {child.returncode})"
                                 + (f": {lines[-1]}" if lines else ""))
            try:
                with socket.create_connection(waiting[0], timeout=0.2):
                    waiting.pop(0)
            except OSError:
                if time.monotonic() > deadline:
                    raise CosimError(f"the {what} did not accept connections on {waiting[0][0]}:{waiting[0][1]} "
                                     f"within {START_TIMEOUT_S:g} s") from None
                time.sleep(0.05)
    except BaseException:
        _stop(child)
        raise
    finally:
        log.close()
    return child


def _stop(child: subprocess.Popen) -> None:
    """Terminate ``child`` (then kill it) and reap it."""
    if child.poll() is None:
        child.terminate()
        try:
            child.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            child.kill()
    child.wait()


class Sinks:
    """The sinks of one recording; a context manager that stops the web server it started.

    Parameters
    ----------
    spawn : bool
        Start a native Rerun viewer (it outlives this object). Raises :class:`NoDisplayError`
        before starting anything when :func:`display_missing`.
    serve : bool
        Serve a web viewer and its gRPC proxy (``rerun --serve-web``) on ``bind``.
    save : path, optional
        Also write the recording to this ``.rrd`` file.
    to : str, optional
        Also send it to a running viewer or server at this gRPC URL (``rerun+http://HOST:PORT/proxy``).
    bind : str
        Address the servers listen on (default loopback only).
    grpc_port, web_port : int
        Ports of ``serve`` (0: free ports); ``grpc_port`` is also the spawned viewer's port.

    Attributes
    ----------
    urls : dict of str to str
        ``"grpc"`` and ``"web"`` when serving, ``"viewer"`` when spawned.
    """

    def __init__(self, *, spawn: bool = False, serve: bool = False, save: str | os.PathLike[str] | None = None,
                 to: str | None = None, bind: str = LOOPBACK, grpc_port: int = 0, web_port: int = 0) -> None:
        if spawn and display_missing():
            raise NoDisplayError(f"cannot open the Rerun viewer: {display_missing()}")
        self._server: subprocess.Popen | None = None
        self._viewer: subprocess.Popen | None = None
        self.sinks: list[rr.sinks.LogSinkLike] = []
        self.urls: dict[str, str] = {}
        host = _connect_host(bind)
        exe = _rerun_executable() if spawn or serve else ""
        if serve:
            grpc_port = grpc_port or _free_port(host)
            web_port = web_port or _free_port(host)
            self._server = _start(
                [exe, "--serve-web", "--bind", bind, "--port", str(grpc_port), "--web-viewer-port", str(web_port)],
                [(host, grpc_port), (host, web_port)], "Rerun web server", own_session=False,
            )
            self.urls["grpc"] = f"rerun+http://{host}:{grpc_port}/proxy"
            self.urls["web"] = f"http://{host}:{web_port}/?url={self.urls['grpc']}"
            self.sinks.append(rr.GrpcSink(self.urls["grpc"]))
        if spawn:
            port = _free_port(LOOPBACK)
            # Its own session: the window stays when the command that opened it ends.
            self._viewer = _start([exe, "--bind", LOOPBACK, "--port", str(port), "--expect-data-soon"],
                                  [(LOOPBACK, port)], "Rerun viewer", own_session=True)
            self.urls["viewer"] = f"rerun+http://{LOOPBACK}:{port}/proxy"
            self.sinks.append(rr.GrpcSink(self.urls["viewer"]))
        if to is not None:
            self.sinks.append(rr.GrpcSink(to))
        if save is not None:
            self.sinks.append(rr.FileSink(os.fspath(save)))

    @property
    def watched(self) -> bool:
        """True if a viewer watches live (a window, a web viewer, a gRPC URL), not only a file."""
        return bool(self.urls) or any(isinstance(s, rr.GrpcSink) for s in self.sinks)

    def attach(self, rec: rr.RecordingStream, layout: rrb.Blueprint) -> None:
        """Send ``rec`` to every sink, with ``layout`` as its default blueprint."""
        rec.set_sinks(*self.sinks, default_blueprint=layout)

    def close(self) -> None:
        """Stop the web server (if any) and reap it; a spawned viewer stays open (reaped if it closed)."""
        if self._viewer is not None:
            self._viewer.poll()
        if self._server is not None:
            _stop(self._server)
            self._server = None

    def __enter__(self) -> Sinks:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


@contextmanager
def view_sinks(view: str, bind: str = LOOPBACK) -> Iterator[tuple[Sinks, list[str]]]:
    """``cosim run --view``: the sinks opened by ``cosim run`` and the arguments of its viewer.

    ``view`` is ``"window"`` (a native viewer), ``"serve"`` (a web viewer on ``bind``) or an
    ``.rrd`` path (written by the viewer). Raises :class:`NoDisplayError` (one line, nothing
    started) for a window without a display.
    """
    if view == "window":
        try:
            sinks = Sinks(spawn=True)
        except NoDisplayError as exc:
            raise NoDisplayError(f"--view: {exc}; use --view serve (a web viewer on {bind}, its URL printed) "
                                 "or --view LIVE.rrd (a recording of the live view)") from None
        args = ["--to", sinks.urls["viewer"]]
    elif view == "serve":
        sinks = Sinks(serve=True, bind=bind)
        args = ["--to", sinks.urls["grpc"]]
    elif view.endswith(".rrd"):
        sinks = Sinks()
        args = ["--save", view]
    else:
        raise CosimError(f"--view takes window, serve or a .rrd path, not {view!r}")
    with sinks:
        yield sinks, args
