"""Ray, the engine of every sweep: the only module that imports it.

:class:`Engine` is a Ray session. Without an address it starts a local Ray in this process:
every Ray process listens on 127.0.0.1 only, the dashboard is off, and ``workers`` CPUs
(default: every core) run one task each at a time. With an address it joins an existing
cluster: ``"HOST:6379"`` as a driver on a node of the cluster, ``"ray://HOST:10001"``
through Ray Client from anywhere; there ``workers`` caps how many tasks run at once.

:meth:`Engine.map_unordered` runs a function on batches of items, one Ray task per batch
(``fn`` is sent by its name and must be a module-level function importable on the
workers; the items are pickled; the results come back through Ray's object store), and yields
each batch's results as its task finishes, with the node that ran it and the task's attempt
number. Tasks in flight are bounded, so the driver's memory does not grow with the number
of runs. A task whose worker process or node died is retried by Ray (``max_retries``); an
attempt counter (a small actor on the head node) tells which attempt succeeded. A task
that still fails yields :class:`Lost` results. Leaving the ``with`` block early (Ctrl-C, an
error) ends every task still queued or running: a session the engine started or joined is shut
down, which ends its job, and Ray kills the job's workers; in a session that was already
initialised (left running) the tasks are cancelled.

Measured here (2 shared cores, Ray 2.61, load average 12-38 from other jobs): ``ray.init``
12-20 s; a worker's first task seconds more (a Python process, the package imported, the
solver built); then 6-10 ms per trivial task, the attempt count included, and about 10 ms over
the run itself per 50-sample run (``benchmarks/sweep_scaling.py``).
"""
from __future__ import annotations

import importlib
import logging
import os
import pickle
import secrets
import socket
import time
from pathlib import Path
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

#: How long one wait for a finished task lasts before Ctrl-C is looked at again [s].
POLL_S = 0.2
#: Tries to start or join Ray. On a loaded machine a local raylet can miss Ray's fixed 30 s
#: start, and a Ray Client server can die starting (its proxier then aborts the connection;
#: seen twice in a row often, three times once, at load 5 on 2 cores) ...
STARTS = 5
#: ... with a pause before each new try that doubles from this one [s].
START_PAUSE_S = 1.0
#: The resource Ray gives the head node alone.
HEAD = "node:__internal_head__"
#: How long the look for a listener at a cluster's address waits [s]: ray.init itself retries
#: an address where nothing listens for minutes, printing the GCS's retries.
PROBE_S = 3.0


@dataclass(frozen=True)
class Placement:
    """Where and at which attempt a task ran.

    Attributes
    ----------
    node_id : str
        Ray's node id (hex).
    node_ip : str
    attempt : int
        1 for the first try.
    """

    node_id: str
    node_ip: str
    attempt: int


@dataclass(frozen=True)
class Lost:
    """An item whose task Ray gave up on (its worker or node died more often than allowed)."""

    message: str


def _import_ray(local: bool) -> Any:
    if local:
        # Read when Ray is imported: the node address becomes 127.0.0.1, and every Ray
        # process (GCS, raylet, workers) then binds loopback only.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    # gRPC's own info lines ("Got goaway", absl's "log messages before InitializeLog") on stderr
    # after a refused connection; its errors still show.
    os.environ.setdefault("GRPC_VERBOSITY", "ERROR")
    import ray

    return ray


def _passing(exc: Exception, address: str | None) -> bool:
    """Whether a failed ``ray.init`` is worth another try: a start or a connection lost to load.

    A local node that missed Ray's start; a Ray Client connection the server aborted (its
    per-client server died starting, seen at load 10 on 2 cores). A wrong address or a
    version mismatch fails the same way every time and is raised at once.
    """
    if address is None:
        return "timed out during startup" in str(exc)
    return address.startswith("ray://") and isinstance(exc, ConnectionAbortedError)


def check_address(address: str | None) -> None:
    """Refuse at once, in one line, a cluster address where nothing listens (``HOST:PORT`` or ``ray://HOST:PORT``).

    Raises
    ------
    EngineError
        The address is not ``HOST:PORT``, or no TCP connection to it opens within :data:`PROBE_S`.
    """
    from cosim.errors import EngineError

    if address is None or address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise EngineError(f"--address {address!r} is not HOST:PORT (a cluster's GCS, e.g. 10.0.0.5:6379) or "
                          "ray://HOST:PORT (its Ray Client server, e.g. ray://10.0.0.5:10001)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_S).close()
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise EngineError(f"no Ray cluster answers at {address} ({reason.lower()}); start one there "
                          "(ray start --head) or give the address `ray start` printed") from None


def _one_line(exc: BaseException) -> str:
    """The first line of Ray's message, without its tracebacks and log lines."""
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


class _Attempts:
    """Counts the starts of each task (Ray keeps a task's id across its retries)."""

    def __init__(self) -> None:
        self.starts: dict[tuple[str, int], int] = {}

    def begin(self, key: tuple[str, int]) -> int:
        self.starts[key] = self.starts.get(key, 0) + 1
        return self.starts[key]


def _call(fn: str, batch: bytes, attempts: Any, key: tuple[str, int]) -> tuple[Placement, list[Any]]:
    """The body of every task: count the attempt, say where, apply ``fn`` to each item.

    ``fn`` is ``"module:name"`` and ``batch`` the pickled items, both opened only after the
    attempt is counted: importing the package takes seconds on a loaded machine, and a node
    lost meanwhile is still a retry.
    """
    import ray

    attempt = ray.get(attempts.begin.remote(key))
    placement = Placement(ray.get_runtime_context().get_node_id(), ray.util.get_node_ip_address(), attempt)
    module, _, name = fn.partition(":")
    function = getattr(importlib.import_module(module), name)
    return placement, [function(item) for item in pickle.loads(batch)]


def function_name(fn: Callable[[Any], Any]) -> str:
    """``"module:name"`` of a module-level function (what a worker imports).

    Raises
    ------
    ValueError
        ``fn`` is a lambda, a nested function or not importable by its name.
    """
    module, name = getattr(fn, "__module__", None), getattr(fn, "__qualname__", "")
    if not module or not name or "<" in name or "." in name or getattr(importlib.import_module(module), name,
                                                                        None) is not fn:
        raise ValueError(f"{fn!r} must be a module-level function the workers can import by its name")
    return f"{module}:{name}"


#: The attempt counter of the current Ray session, by session.
_COUNTER: dict[str, Any] = {}


def _attempt_counter(ray: Any) -> Any:
    """The attempt counter of this Ray session (driver and job), made on first use.

    On the head node (Ray's own resource names it): it lives as long as the cluster, while any
    worker node may go. One per session, kept by this module so that later engines reuse it:
    an actor is a process of its own, seconds to start on a loaded machine.
    """
    context = ray.get_runtime_context()
    session = f"{context.gcs_address}/{context.get_job_id()}"  # job ids restart with every cluster
    if session not in _COUNTER:
        _COUNTER.clear()
        _COUNTER[session] = ray.remote(num_cpus=0, resources={HEAD: 0.001})(_Attempts).remote()
    return _COUNTER[session]


class Engine:
    """A Ray session for one sweep (``with Engine(...) as engine:``).

    Parameters
    ----------
    workers : int, optional
        Local: the CPUs of the Ray started here (default ``os.cpu_count()``). Cluster: at
        most this many tasks at once (default: as many as the cluster has CPUs).
    address : str, optional
        An existing cluster (``"HOST:6379"``, ``"ray://HOST:10001"``, ``"auto"``); None
        starts a local Ray. If Ray is already initialised in this process, that session
        is used and left running.
    runtime_env : dict, optional
        Ray's runtime environment for the workers (e.g. ``{"pip": ["cosim-pmp"]}`` or
        ``{"working_dir": "."}``), see the README's "Sweeps".
    ray_log : Path, optional
        A file for what Ray's own driver-side logger says while the session lasts (a lost
        node's raylet log, warnings), instead of the terminal.
    """

    def __init__(self, workers: int | None = None, address: str | None = None,
                 runtime_env: dict[str, Any] | None = None, ray_log: Path | None = None) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers, self.address, self.runtime_env, self.ray_log = workers, address, runtime_env, ray_log
        self._ray: Any = None
        self._started = False
        self._pending: dict[Any, int] = {}
        self._attempts: Any = None
        self._handlers: list[logging.Handler] | None = None
        self._printer: Callable[..., None] | None = None

    def __enter__(self) -> Engine:
        check_address(self.address)
        ray = self._ray = _import_ray(self.address is None)
        if not ray.is_initialized():
            # With a file for Ray's output, Ray does not set up its logger (its "Connecting to ..."
            # line at start); :meth:`_to_file` points it at the file once the session runs.
            options: dict[str, Any] = {"log_to_driver": False, "runtime_env": self.runtime_env,
                                       "configure_logging": self.ray_log is None}
            if self.address is None:
                # "local": a new Ray of our own, even where another one runs on this host (ray.init
                # would join it: another sweep, a test's cluster, a second suite at once).
                options |= {"address": "local", "num_cpus": self.workers or os.cpu_count() or 1,
                            "include_dashboard": False, "_node_ip_address": "127.0.0.1"}
            else:
                options["address"] = self.address
            for start in range(STARTS):
                try:
                    ray.init(**options)
                    break
                except Exception as exc:  # noqa: BLE001 - Ray raises a bare Exception when its node misses its start
                    ray.shutdown()  # a failed start or connection leaves no half-made session behind
                    if not _passing(exc, self.address) or start == STARTS - 1:
                        from cosim.errors import EngineError

                        where = f"join the Ray cluster at {self.address}" if self.address else "start a local Ray"
                        raise EngineError(f"cannot {where}: {_one_line(exc)}") from exc
                    time.sleep(START_PAUSE_S * 2**start)
            self._started = True
        self._to_file()
        self._attempts = _attempt_counter(ray)
        return self

    def _to_file(self) -> None:
        """Send what Ray says on the driver to :attr:`ray_log`; put Ray's own sinks back on exit.

        Two sinks: the ``ray`` logger, and the error messages the cluster pushes to the driver
        (a lost node's "Raylet is terminated" with the last 20 lines of its raylet log, in
        colour), which Ray's listener thread prints to ``sys.stdout`` through
        ``ray._private.worker.print_to_stdstream``, looked up at each call: the one private
        name used, replaced for the session (Ray 2.61 offers no option for it).
        """
        if self.ray_log is None:
            return
        import ray._private.worker as ray_worker

        if not callable(getattr(ray_worker, "print_to_stdstream", None)):  # another Ray: leave its sinks
            return
        logger = logging.getLogger("ray")
        handler = logging.FileHandler(self.ray_log, encoding="utf-8")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        self._handlers = [*logger.handlers]
        self._printer = ray_worker.print_to_stdstream
        logger.handlers = [handler]

        def to_file(data: dict[str, Any], ignore_prefix: bool) -> None:
            handler.acquire()
            try:
                if handler.stream is None:  # closed as the session ends
                    return
                for line in data.get("lines", ()):
                    handler.stream.write(f"({data.get('pid', 'ray')}) {line}\n")
                handler.stream.flush()
            finally:
                handler.release()

        ray_worker.print_to_stdstream = to_file

    def _from_file(self) -> None:
        if self._handlers is None:
            return
        import ray._private.worker as ray_worker

        ray_worker.print_to_stdstream = self._printer
        logger = logging.getLogger("ray")
        for handler in logger.handlers:
            handler.close()
        logger.handlers, self._handlers = self._handlers, None

    def __exit__(self, *exc: object) -> None:
        try:
            self._shutdown()
        finally:
            self._from_file()

    def _shutdown(self) -> None:
        if not self._started:
            self.cancel()
            return
        # No ray.cancel before the shutdown, which kills the tasks' workers anyway: in Ray 2.61
        # a force-cancel that races a task finishing at that moment aborts the driver
        # ("Check failed: it != submissible_tasks_.end()", ray-project/ray#54798). Seen on a
        # Ctrl-C at load 14: the process died before the sweep's table was written.
        self._pending = {}
        self._ray.shutdown()
        self._started = False
        _COUNTER.clear()

    @property
    def cpus(self) -> int:
        """CPUs of the Ray session (all nodes)."""
        return int(self._ray.cluster_resources().get("CPU", 1))

    @property
    def concurrency(self) -> int:
        """How many tasks run at once."""
        if self.address is not None and self.workers is not None:
            return min(self.workers, self.cpus)
        return self.cpus

    def nodes(self) -> list[str]:
        """Ids of the session's live nodes."""
        return [n["NodeID"] for n in self._ray.nodes() if n.get("Alive")]

    def map_unordered(self, fn: Callable[[Any], Any], batches: Iterable[Sequence[Any]], *, retries: int = 3,
                      raise_errors: bool = False) -> Iterator[tuple[int, Placement | None, list[Any]]]:
        """Run ``fn`` on every item, one task per batch; yield ``(batch index, placement, results)``.

        ``results`` has one entry per item, in the batch's order: ``fn``'s return value, or
        :class:`Lost` for every item when Ray gave up on the task (placement None). With
        ``raise_errors``, an exception raised by ``fn`` propagates instead (Ray's error is
        an instance of the original exception's class).
        """
        ray, name, token = self._ray, function_name(fn), secrets.token_hex(8)
        remote = ray.remote(num_cpus=1)(_call).options(max_retries=retries, retry_exceptions=False)
        # More in flight than run at once keeps every worker fed; a cluster capped by
        # --workers gets exactly that many.
        limit = self.concurrency if self.address is not None and self.workers is not None else 2 * self.concurrency
        queue = iter(enumerate(batches))
        sizes: dict[int, int] = {}
        exhausted = False
        while not exhausted or self._pending:
            while not exhausted and len(self._pending) < limit:
                item = next(queue, None)
                if item is None:
                    exhausted = True
                    break
                index, batch = item
                sizes[index] = len(batch)
                items = pickle.dumps(list(batch), protocol=pickle.HIGHEST_PROTOCOL)
                self._pending[remote.remote(name, items, self._attempts, (token, index))] = index
            if not self._pending:
                break
            ready, _ = ray.wait(list(self._pending), num_returns=1, timeout=POLL_S)
            for ref in ready:
                index = self._pending.pop(ref)
                try:
                    placement, results = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    if raise_errors and isinstance(exc, ray.exceptions.RayTaskError):
                        raise
                    message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    yield index, None, [Lost(f"{type(exc).__name__}: {message}")] * sizes.pop(index)
                else:
                    sizes.pop(index)
                    yield index, placement, results

    def cancel(self) -> None:
        """Cancel every task still queued or running (force: their worker processes are killed).

        For a session this engine did not start, where a shutdown would not end the tasks.
        """
        pending, self._pending = list(self._pending), {}
        for ref in pending:
            try:
                self._ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - already finished or its node is gone: nothing to cancel
                pass
