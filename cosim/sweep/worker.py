"""One run of a sweep, as a worker makes it, with what the worker keeps between runs.

A worker process lives for many runs. It keeps the controllers it built, by a hash of the
controller's resolved settings (problem, weights, horizon, penalties, solver options), the
plants it opened (with their noise and disturbances), by a hash of the resolved plant, and
the state estimators, by both: a solver is derived and compiled once per problem and an FMU
is unpacked once per worker; each run only resets them (the controller's warm start, the
plant's state and noise streams, the estimate). A run that raised drops all three, so a
half-stepped object is never reused. The run is the one :func:`cosim.simulate` makes. The first run of a problem pays the build, later ones do not; the
trajectory is the same either way, bit for bit (``tests/test_sweep.py``).

Nothing here knows Ray: :mod:`.engine` calls :func:`make_run` inside its tasks.
"""
from __future__ import annotations

import atexit
import hashlib
import os
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.metrics import RunMetrics
from cosim import jsonable
from cosim.errors import LIBRARY_ERRORS
from cosim.scenario import Scenario, load_scenario, load_source, parse_scenario

#: Controllers and plants kept per worker (least recently used dropped first).
CACHE_SIZE = 8


@dataclass(frozen=True)
class RunTask:
    """What a worker needs to make one run: the scenario's source and the run's overrides.

    Attributes
    ----------
    run_id : str
    source : str
        A shipped name or a scenario file; loaded from it where it exists on the worker,
        else from ``source_text``.
    source_text : str
        The scenario's TOML text.
    base_dir : str
        Folder its relative paths resolve against.
    overrides : tuple of (str, value)
    mode : {"inprocess", "cosim"}
    logs : {"all", "failed", "none"}
        Which runs send their MCAP back.
    """

    run_id: str
    source: str
    source_text: str
    base_dir: str
    overrides: tuple[tuple[str, Any], ...]
    mode: str
    logs: str


@dataclass(frozen=True)
class RunOutcome:
    """A run as made.

    Attributes
    ----------
    run_id : str
    status : {"ok", "failed"}
        ``failed``: the run raised (the plant's state turned NaN, an FMU call failed, the
        scenario could not be built there) or, in cosim mode, a node failed.
    message : str
    metrics : RunMetrics
        Empty (NaN) for a run that produced no trajectory.
    wall_s : float
        Wall time of the run on the worker, build and log included [s].
    built : bool
        The worker built the controller for this run (False: reused one).
    log : bytes or None
        The run's MCAP file, when ``logs`` keeps it.
    node_id, node_ip : str
        Where it ran (filled in by the engine).
    pid : int
    attempt : int
        1 for the first try; more when Ray retried the task after its worker or node died.
    """

    run_id: str
    status: str
    message: str
    metrics: RunMetrics
    wall_s: float
    built: bool = False
    log: bytes | None = field(default=None, repr=False)
    node_id: str = ""
    node_ip: str = ""
    pid: int = 0
    attempt: int = 1


_CONTROLLERS: OrderedDict[str, Any] = OrderedDict()
_PLANTS: OrderedDict[str, Any] = OrderedDict()
_ESTIMATORS: OrderedDict[str, Any] = OrderedDict()


@atexit.register
def _close_plants() -> None:
    """At the worker's exit: close the kept plants (an FMU deletes its unpacked files)."""
    while _PLANTS:
        _close(_PLANTS.popitem()[1])


def make_run(task: RunTask) -> RunOutcome:
    """Make one run; a failure is an outcome with status ``failed`` and the error's message."""
    start = time.perf_counter()
    try:
        scenario = _scenario(task)
        if task.mode == "cosim":
            status, message, metrics, log, built = _cosim(scenario, task)
        else:
            status, message, metrics, log, built = _inprocess(scenario, task)
    except LIBRARY_ERRORS as exc:
        status, message, metrics, log, built = "failed", str(exc), RunMetrics.empty(), None, False
    except (ArithmeticError, ValueError, RuntimeError, OSError) as exc:  # a user's model gone wrong
        status, message, metrics, log, built = "failed", f"{type(exc).__name__}: {exc}", RunMetrics.empty(), None, False
    return RunOutcome(task.run_id, status, message, metrics, time.perf_counter() - start, built, log, pid=os.getpid())


def _scenario(task: RunTask) -> Scenario:
    if load_source(task.source) is not None:
        return load_scenario(task.source, dict(task.overrides))
    return parse_scenario(task.source_text, base_dir=Path(task.base_dir), name=Path(task.source).stem,
                          overrides=dict(task.overrides))


def _keep(task: RunTask, status: str) -> bool:
    return task.logs == "all" or (task.logs == "failed" and status != "ok")


def _inprocess(scenario: Scenario, task: RunTask) -> tuple[str, str, RunMetrics, bytes | None, bool]:
    from controller import make_controller
    from cosim.inprocess import make_estimator, open_scenario_plant, run_scenario

    resolved = scenario.resolved()
    controller_key = _digest(resolved["controller"])
    plant_key = _digest([resolved["plant"], str(scenario.base_dir), scenario.Ts])
    estimator_key = _digest([resolved["controller"], resolved["plant"]])  # its outputs are the plant's measurement
    built = controller_key not in _CONTROLLERS
    try:
        controller = _cached(_CONTROLLERS, controller_key, lambda: make_controller(scenario.problem, scenario.solver))
        plant = _cached(_PLANTS, plant_key, lambda: open_scenario_plant(scenario))
        estimator = _cached(_ESTIMATORS, estimator_key, lambda: make_estimator(scenario))
        controller.reset()  # the estimator is reset by the loop's controller component
        result = run_scenario(scenario, controller, plant, estimator)  # the run cosim.simulate makes
    except BaseException:
        for cache, key in ((_CONTROLLERS, controller_key), (_PLANTS, plant_key), (_ESTIMATORS, estimator_key)):
            _drop(cache, key)
        raise
    log = None
    if _keep(task, "ok"):
        with tempfile.TemporaryDirectory(prefix="cosim-sweep-") as tmp:
            log = result.save(Path(tmp) / f"{task.run_id}.mcap", run_id=task.run_id).read_bytes()
    return "ok", f"{result.metrics.samples} samples", result.metrics, log, built


def _cosim(scenario: Scenario, task: RunTask) -> tuple[str, str, RunMetrics, bytes | None, bool]:
    from cosim.service.launch import run

    with tempfile.TemporaryDirectory(prefix="cosim-sweep-") as tmp:
        path = Path(tmp) / f"{task.run_id}.mcap"
        summary = run(scenario, log=path, progress=False, fork=False)  # a Ray worker runs threads: no fork
        status = "ok" if summary.ok else "failed"
        log = path.read_bytes() if _keep(task, status) and path.exists() else None
    return status, summary.reason, summary.metrics, log, True


def _digest(data: Any) -> str:
    return hashlib.sha256(jsonable.dumps(data).encode()).hexdigest()


def _cached(cache: OrderedDict[str, Any], key: str, make: Any) -> Any:
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = cache[key] = make()
    while len(cache) > CACHE_SIZE:
        _close(cache.popitem(last=False)[1])
    return value


def _drop(cache: OrderedDict[str, Any], key: str) -> None:
    if key in cache:
        _close(cache.pop(key))


def _close(value: Any) -> None:
    close = getattr(value, "close", None)
    if close is not None:
        close()
