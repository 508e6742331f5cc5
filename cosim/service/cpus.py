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
    """Pin this process to ``node``'s CPUs (:func:`node_cpus`; Linux, else nothing)."""
    if hasattr(os, "sched_setaffinity"):
        cpus = node_cpus(node, os.sched_getaffinity(0))
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
