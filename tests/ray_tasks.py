"""The Ray worker processes of a test cluster's node that execute a sweep task."""
from __future__ import annotations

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
