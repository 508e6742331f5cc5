"""Where and how a node of ``cosim run`` computes: its CPUs (Linux affinity) and, in real time,
its scheduling class (Linux; elsewhere nothing).

A node pins itself once it is started, at its start barrier (``--pin``), not at its spawn: the
three nodes' imports and solver loads then spread over every CPU, and only the sample loop
runs where :func:`node_cpus` says.
"""
from __future__ import annotations

import os
from collections.abc import Sequence

#: SCHED_FIFO priority of the plant and the controller in real-time mode: above every normal
#: process, below the kernel's own real-time threads (threaded interrupts run at 50).
REALTIME_PRIORITY = 10
#: SCHED_FIFO priority of a real-time node's helper thread (:func:`helper_scheduling`).
HELPER_PRIORITY = 5


def node_cpus(node: str, cpus: Sequence[int], realtime: bool = False) -> set[int] | None:
    """The CPUs ``cosim run`` pins ``node`` to, given the usable ``cpus``; None: not pinned.

    On exactly two CPUs, in lockstep, the plant and the controller share the first and the
    recorder (and a live viewer) get the second. The lockstep pair never computes at the same
    time, so the waiting node's ``sched_yield`` hands its CPU straight to the working one, and
    the recorder's work no longer preempts either. Measured on a shared 2-core machine,
    interleaved 4 s runs at load 5-10: 2.2-2.4k samples/s pinned vs 1.2-1.8k unpinned (recorder
    alone pinned: 1.0-1.3k).

    In real time (``realtime``) the controller has the second CPU to itself and the plant, the
    recorder and a viewer share the first: the plant sleeps between its ticks, so the recorder
    has that CPU most of the time, and neither of them can delay a solve. Measured on the shared
    2-core machine, ``paper_keepout`` at Ts = 1 ms in the real-time class (load 5-7, 20 s runs,
    alternated): 15 and 41 deadline misses after 0.1 s with this layout against 87 and 96 with
    the plant and the controller sharing the second CPU; with the controller and the recorder
    sharing it (10 s runs, load 3-9, waits that spun), 421-565 against 108-249, and the starved
    recorder once lost 0.6 s of log records (its link timed out).

    With one CPU there is no choice; with three or more every node can have its own.
    """
    ordered = sorted(cpus)
    if len(ordered) != 2:
        return None
    if realtime:
        return {ordered[1]} if node == "controller" else {ordered[0]}
    return {ordered[1]} if node in ("recorder", "viewer") else {ordered[0]}


def _threads() -> list[int]:
    """Thread ids of this process (``[0]``, the caller, where ``/proc`` cannot be read)."""
    try:
        return [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def pin_node(node: str, realtime: bool = False) -> None:
    """Pin every thread of this process to ``node``'s CPUs (:func:`node_cpus`; Linux, else nothing).

    Every thread, not only the caller: an affinity is per thread, and by the barrier zenoh's
    runtime and the BLAS pool run threads of their own; left free, their wake-ups cross CPUs.
    Threads started later inherit the affinity of the thread that starts them.
    """
    if not hasattr(os, "sched_setaffinity"):
        return
    cpus = node_cpus(node, os.sched_getaffinity(0), realtime)
    if cpus is None:
        return
    for tid in _threads():
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:
            pass  # the thread has ended meanwhile


def realtime_scheduling(on: bool = True) -> bool:
    """Put every thread of this process in SCHED_FIFO at :data:`REALTIME_PRIORITY` (``on``), or
    in the normal class; True if that was allowed (root, CAP_SYS_NICE or RLIMIT_RTPRIO).

    Every thread: zenoh's receive thread hands the samples over, and a normal thread waits behind
    every other process of its CPU. Threads started later inherit the class. A thread in this
    class runs until it blocks: the loops that use it sleep between samples rather than spin,
    since a real-time thread that keeps its CPU starves the CPU's other tasks until the kernel's
    fair server takes the CPU back from it for milliseconds.
    """
    if not hasattr(os, "sched_setscheduler"):
        return False
    policy, param = (os.SCHED_FIFO, REALTIME_PRIORITY) if on else (os.SCHED_OTHER, 0)
    for tid in _threads():
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(param))
        except ProcessLookupError:
            pass  # the thread has ended meanwhile
        except OSError:
            return False
    return True


def helper_scheduling() -> None:
    """For a helper thread of a node in the real-time class, called on that thread: SCHED_FIFO
    at :data:`HELPER_PRIORITY`, below the node's own thread, which takes the CPU from it whenever
    a sample comes, and above every normal process, so a GIL it holds is soon given back. Else
    (a node in the normal class) nothing.

    Measured, 10 s runs at load 6-8 with the log batches put from such a thread: 19 and 33
    deadline misses after 0.1 s with it here, 114 and 42 with it in the normal class (where
    another process can preempt it while it holds the GIL the node's thread waits for), and
    with it at the node's own priority the controller missed 5-9 samples in a row after a batch.
    """
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == os.SCHED_FIFO:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(HELPER_PRIORITY))
