"""The Ray worker processes of a test cluster's node that execute a sweep task."""
from __future__ import annotations

import time

import psutil
from ray._private import ray_constants


def executing_tasks(node) -> list[psutil.Process]:
    """Workers of ``node`` (a ``ray.cluster_utils.Cluster`` node) executing a task: Ray titles them
    ``ray::_call``, the sweep's task function (an idle worker ``ray::IDLE``)."""
    raylet = psutil.Process(node.all_processes[ray_constants.PROCESS_TYPE_RAYLET][0].process.pid)
    found = []
    for worker in raylet.children(recursive=True):
        try:
            if worker.cmdline()[:1] and worker.cmdline()[0].startswith("ray::_call"):
                found.append(worker)
        except psutil.Error:  # it ended while it was listed
            continue
    return found


def computing(workers: list[psutil.Process], window_s: float = 0.05) -> bool:
    """True if one of ``workers`` computes now: its CPU time grows by more than a third of
    ``window_s`` [s] over that window (a worker whose task has just ended still bears the
    task's title for a moment, idle)."""
    def cpu(worker: psutil.Process) -> float:
        try:
            times = worker.cpu_times()
        except psutil.Error:  # it ended meanwhile
            return 0.0
        return times.user + times.system

    before = [cpu(worker) for worker in workers]
    time.sleep(window_s)
    return any(cpu(worker) - start > window_s / 3 for worker, start in zip(workers, before))
