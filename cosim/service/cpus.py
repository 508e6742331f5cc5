"""Which CPUs a node of ``cosim run`` computes on (Linux affinity; elsewhere nothing).

A node pins itself once it is started, at its start barrier (``--pin``), not at its spawn: the
three nodes' imports and solver loads then spread over every CPU, and only the sample loop
runs where :func:`node_cpus` says.
"""
from __future__ import annotations

import os
from collections.abc import Sequence


def node_cpus(node: str, cpus: Sequence[int]) -> set[int] | None:
    """The CPUs ``cosim run`` pins ``node`` to, given the usable ``cpus``; None: not pinned.

    On exactly two CPUs the plant and the controller share the first and the recorder (and a
    live viewer) get the second. The lockstep pair never computes at the same time, so the waiting node's
    ``sched_yield`` hands its CPU straight to the working one, and the recorder's work no
    longer preempts either. Measured on a shared 2-core machine, interleaved 4 s runs at load
    5-10: 2.2-2.4k samples/s pinned vs 1.2-1.8k unpinned (recorder alone pinned: 1.0-1.3k).
    With one CPU there is no choice; with three or more every node can have its own.
    """
    ordered = sorted(cpus)
    if len(ordered) != 2:
        return None
    return {ordered[1]} if node in ("recorder", "viewer") else {ordered[0]}


def pin_node(node: str) -> None:
    """Pin every thread of this process to ``node``'s CPUs (:func:`node_cpus`; Linux, else nothing).

    Every thread, not only the caller: an affinity is per thread, and by the barrier zenoh's
    runtime and the BLAS pool run threads of their own; left free, their wake-ups cross CPUs.
    Threads started later inherit the affinity of the thread that starts them.
    """
    if not hasattr(os, "sched_setaffinity"):
        return
    cpus = node_cpus(node, os.sched_getaffinity(0))
    if cpus is None:
        return
    try:
        threads = [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]
    for tid in threads:
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:
            pass  # the thread has ended meanwhile
