"""Throughput of `cosim run` layer by layer: in process, raw zenoh, NodeSession, the three nodes.

The paper's scenario over 20 s (20 000 samples at Ts = 1 ms), lockstep, each row one layer more:

- **in process**: the lockstep master (``cosim.inprocess.closed_loop``: the controller
  and plant components, the run's arrays assembled) in one process, no messages;
- **raw zenoh floor**: two processes pinned as ``cosim run`` pins the plant and the controller
  (:func:`cosim.service.cpus.pin_node`), the same compute, the zenoh API alone (:func:`raw_node`:
  FIFO subscribers polled with ``try_recv`` and ``sched_yield``, raw ``(k, x)`` / ``(k, u)`` bytes);
- **NodeSession floor**: the same, through the project's session and its waits
  (:class:`cosim.service.transport.NodeSession`), still raw bytes, no encoding, no log;
- **cosim run**: the three node processes with logging, as a user starts them.

Reported: each row's rate and us per sample, the difference to the row above (what the layer
costs); the transport alone (an OS pipe's round trip, zenoh's empty round trip with the nodes'
runtime and with the runtime they used before) and the bound it sets on any lockstep pair over
zenoh, in process us + zenoh round trip us per sample; where each row's time goes (CPU per
sample by node and thread, :class:`ThreadClocks`), the per-sample wall time of the lockstep
loop (from the logged ``PlantState.wall_time_ns``), the start-up overhead of ``cosim run``
(nodes forked from ``cosim run`` against new interpreters, alternating), the CPU and the load
average. With ``--repeat`` the layers run in turn that
many times and the targets compare each layer's best run: the CPU alternates between two
speeds (~1.7x) over seconds, whatever the load. With a 1-minute load >= 1 at the start the
targets read "loaded: rerun" instead of met / MISSED. Each turn, and the start-ups, first wait
for a 1-minute load below ``quiet.QUIET`` (``benchmarks/quiet.py``).

    python benchmarks/cosim_throughput.py [--duration 20] [--repeat 1] [--start-ups 7]
    python benchmarks/cosim_throughput.py --in-process-only [--repeat 3]

``--in-process-only``: the in-process loop alone, its rate and its per-part times (controller
step seen from outside and as logged, the compiled call, the plant step).
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from cosim import messages
from cosim.log.reader import iter_decoded
from cosim.scenario import load_scenario
# The baseline of the transport table: a receive runtime of zenoh's own, one thread (the
# lockstep nodes' setting before; real time's still).
from cosim.service.transport import ZENOH_RUNTIME_REALTIME
from quiet import QUIET, wait_quiet

#: Targets of the data-path issue.
TARGET_FLOOR_RATIO = 0.70
TARGET_RATE = 7000.0
TARGET_STARTUP_S = 1.5
TARGET_SESSION_GAP_US = 20.0
#: Target of the real-time issue for the in-process loop (what the code reached before the
#: fine-grid check went onto the critical path).
TARGET_IN_PROCESS = 17000.0
_HEADER = struct.Struct("<q")


def _scenario(duration: float):
    return load_scenario("paper").with_overrides({"run.duration": duration})


def in_process(duration: float) -> tuple[float, float]:
    """(samples/s, median logged solve [us]) of the closed loop in one process: the lockstep
    master, result assembled, no log."""
    from controller import make_controller
    from cosim.inprocess import closed_loop
    from plants.spec import open_plant

    scenario = _scenario(duration)
    controller = make_controller(scenario.problem, scenario.solver)
    plant = open_plant(scenario.plant, scenario.base_dir)
    start = time.perf_counter()
    run = closed_loop(controller, plant, scenario.x0, scenario.duration, scenario.Ts)
    return run.u.shape[0] / (time.perf_counter() - start), float(np.median(run.solve_time)) * 1e6


def in_process_parts(duration: float) -> dict:
    """The in-process loop timed by part: medians and p99 [us] of the controller step seen from
    outside, the step as it logs itself (``solve_time_ns``), the compiled call alone
    (``optimizer_time_ns``) and the plant step, and the median ratio logged / outside."""
    from controller import make_controller
    from plants.spec import open_plant

    scenario = _scenario(duration)
    controller = make_controller(scenario.problem, scenario.solver)
    plant = open_plant(scenario.plant, scenario.base_dir)
    samples = int(round(duration / scenario.Ts))
    parts = np.empty((samples, 4))
    x = plant.reset(np.asarray(scenario.x0, dtype=float), 0.0)
    clock = time.perf_counter_ns
    for k in range(samples):
        begin = clock()
        result = controller.step(0.0 + k * scenario.Ts, x)
        between = clock()
        x = plant.step(result.u, scenario.Ts)
        end = clock()
        parts[k] = (between - begin, result.solve_time_ns, result.optimizer_time_ns, end - between)
    us = parts / 1e3
    names = ("step_outside", "step_logged", "compiled_call", "plant_step")
    return {**{f"{n}_median_us": float(np.median(us[:, i])) for i, n in enumerate(names)},
            **{f"{n}_p99_us": float(np.percentile(us[:, i], 99)) for i, n in enumerate(names)},
            "logged_over_outside": float(np.median(parts[:, 1] / parts[:, 0]))}


def report_in_process(duration: float, repeat: int) -> None:
    """The in-process loop of ``paper``: rate (the best of ``repeat``) and per-part times, alternating."""
    rates, parts = [], []
    load_before = os.getloadavg()
    for _ in range(repeat):
        rates.append(in_process(duration)[0])
        parts.append(in_process_parts(duration))
    load_after = os.getloadavg()
    best = parts[int(np.argmax(rates))]
    print(f"# in-process loop: paper scenario, {duration:g} s = {int(round(duration / 1e-3))} samples, {repeat} "
          f"alternating rate / timed runs; CPU {_cpu()}, {os.cpu_count()} cores")
    print(f"# load average (1 min) before {load_before[0]:.2f}, after {load_after[0]:.2f}")
    print()
    print("| run | samples/s | step outside med [us] | step logged med | compiled call med | plant step med "
          "| step outside p99 | compiled call p99 | logged / outside |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, (rate, p) in enumerate(zip(rates, parts)):
        print(f"| {i} | {rate:.0f} | {p['step_outside_median_us']:.1f} | {p['step_logged_median_us']:.1f} "
              f"| {p['compiled_call_median_us']:.1f} | {p['plant_step_median_us']:.1f} | {p['step_outside_p99_us']:.1f} "
              f"| {p['compiled_call_p99_us']:.1f} | {p['logged_over_outside']:.3f} |")
    print()
    rate, ratio = max(rates), best["logged_over_outside"]
    print(f"targets: in-process loop >= {TARGET_IN_PROCESS:.0f} samples/s -> {rate:.0f} "
          f"({'met' if rate >= TARGET_IN_PROCESS else 'MISSED'}); logged step >= 90% of the step seen from outside "
          f"-> {ratio:.1%} ({'met' if ratio >= 0.9 else 'MISSED'})")


#: How often :class:`ThreadClocks` reads the threads' CPU times [s].
CLOCK_PERIOD_S = 0.2
#: The share of a loop's wall time left out at each end of the window CPU times are taken over.
WINDOW_MARGIN = 0.15


class ThreadClocks:
    """The CPU time of every thread of a run's processes over its loop, per sample.

    A thread of its own reads ``/proc/<pid>/task/<tid>/schedstat`` (run time in ns) of each
    process every :data:`CLOCK_PERIOD_S`, with the wall clock (``time.time_ns``); the
    processes are found by ``pids`` (``{node: pid}``, asked again until every node has one).
    A main thread's time includes its waits for the peer, which spin with ``sched_yield``.

    Parameters
    ----------
    pids : callable
        Returns ``{node: pid}`` of the processes found so far.
    nodes : int
        How many processes to expect.
    """

    def __init__(self, pids, nodes: int) -> None:
        self._pids, self._nodes = pids, nodes
        self._found: dict[str, int] = {}
        self.snapshots: list[tuple[int, dict[tuple[str, str], int]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(CLOCK_PERIOD_S):
            if len(self._found) < self._nodes:
                self._found = self._pids()
            now, times = time.time_ns(), {}
            for node, pid in self._found.items():
                try:
                    tids = os.listdir(f"/proc/{pid}/task")
                except OSError:
                    continue  # the process has ended
                for tid in tids:
                    try:
                        with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                            ns = int(f.read().split()[0])
                        with open(f"/proc/{pid}/task/{tid}/comm") as f:
                            name = _thread_kind(f.read().strip(), tid == str(pid))
                    except OSError:
                        continue  # the thread has ended
                    times[(node, name)] = times.get((node, name), 0) + ns
            self.snapshots.append((now, times))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def per_sample(self, begin_ns: int, end_ns: int, samples_between) -> dict[tuple[str, str], float]:
        """``{(node, thread kind): us of CPU per sample}`` over the snapshots inside the loop
        ``[begin_ns, end_ns]`` less :data:`WINDOW_MARGIN` at each end; ``samples_between(a_ns, b_ns)``
        counts the samples of the loop between two wall times."""
        margin = int((end_ns - begin_ns) * WINDOW_MARGIN)
        inside = [(t, times) for t, times in self.snapshots if begin_ns + margin <= t <= end_ns - margin]
        if len(inside) < 2:
            return {}
        (t0, first), (t1, last) = inside[0], inside[-1]
        samples = samples_between(t0, t1)
        return {key: (ns - first.get(key, 0)) * 1e-3 / samples for key, ns in last.items() if samples > 0}


def _thread_kind(comm: str, main: bool) -> str:
    """A thread's kind: ``main``, a zenoh runtime's (``zenoh rx``, ``zenoh net``, ...), or ``other``."""
    if main:
        return "main"
    runtime = comm.split("-")[0]
    return f"zenoh {runtime}" if runtime in ("rx", "tx", "net", "acc", "app") else "other"


def _children(pid: int) -> dict[str, int]:
    """``{node: pid}`` of the nodes ``cosim run`` (``pid``) forked, by their process names."""
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            kids = [int(k) for k in f.read().split()]
    except OSError:
        return {}
    nodes = {}
    for kid in kids:
        try:
            with open(f"/proc/{kid}/comm") as f:
                comm = f.read().strip()
        except OSError:
            continue
        for node in ("plant", "controller", "recorder"):
            if comm.startswith("cosim-" + node[:6]):
                nodes[node] = kid
    return nodes


def _cpu() -> str:
    from cosim.bench.common import cpu_name

    return cpu_name()


def raw_node(role: str, duration: float, run_id: str, listen: str, connect: str, compute: bool = True) -> None:
    """One side of the raw floor: the zenoh API alone (as its examples use it), the project's compute.

    Peers on loopback, multicast scouting off, the low-latency transport and zenoh's runtimes on
    one thread (the settings the nodes use: :data:`cosim.service.transport.ZENOH_RUNTIME`, unless
    the environment sets ``ZENOH_RUNTIME``), a FIFO subscriber polled with ``try_recv`` and
    ``sched_yield`` between polls (the pair shares one CPU, so a yield hands it to the peer; a
    blocking ``recv`` was 2-15 us slower a round trip in scratch runs), ``(k, x)`` and ``(k, u)`` as raw
    bytes; each side starts once its publisher is matched. ``compute`` False: the same messages
    without the plant's and the controller's steps (the transport alone).
    """
    from cosim.service.transport import ZENOH_RUNTIME

    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    import zenoh

    scenario = _scenario(duration)
    samples = int(round(duration / scenario.Ts))
    config = zenoh.Config()
    for key, value in {"mode": "peer", "scouting/multicast/enabled": False, "scouting/delay": 0,
                       "listen/endpoints": [listen], "connect/endpoints": [connect],
                       "transport/unicast/lowlatency": True, "transport/unicast/qos/enabled": False}.items():
        config.insert_json5(key, json.dumps(value))
    mine, theirs = ("state", "control") if role == "plant" else ("control", "state")
    if role == "plant":
        from plants.spec import open_plant
        model = open_plant(scenario.plant, scenario.base_dir)
    else:
        from controller import make_controller
        model = make_controller(scenario.problem, scenario.solver)
    with zenoh.open(config) as session:
        subscriber = session.declare_subscriber(f"raw/{run_id}/{theirs}")
        publisher = session.declare_publisher(f"raw/{run_id}/{mine}", congestion_control=zenoh.CongestionControl.BLOCK,
                                              reliability=zenoh.Reliability.RELIABLE, express=True)
        deadline = time.monotonic() + 60.0
        while not publisher.matching_status.matching:
            if time.monotonic() > deadline:
                raise SystemExit(f"raw {role}: no peer within 60 s")
            time.sleep(0.001)
        time.sleep(0.2)  # the other side's publisher matches too
        start, begin_ns = time.perf_counter(), time.time_ns()
        if role == "plant":
            x = model.reset(np.asarray(scenario.x0, dtype=float), 0.0)
            for k in range(samples):
                publisher.put(_HEADER.pack(k) + x.tobytes())
                payload = _poll(subscriber)
                if compute:
                    x = model.step(np.frombuffer(payload, dtype=float, offset=_HEADER.size), scenario.Ts)
            print(json.dumps({"samples_per_s": samples / (time.perf_counter() - start),
                              "loop_ns": [begin_ns, time.time_ns()]}), flush=True)
            time.sleep(0.2)
        else:
            u = np.zeros(len(scenario.x0)).tobytes()
            for _ in range(samples):
                payload = _poll(subscriber)
                k = _HEADER.unpack_from(payload)[0]
                if compute:
                    x = np.frombuffer(payload, dtype=float, offset=_HEADER.size).copy()
                    u = model.step(0.0 + k * scenario.Ts, x).u.tobytes()
                publisher.put(_HEADER.pack(k) + u)


def _poll(subscriber) -> bytes:
    """The next sample's payload: ``try_recv`` until one is there, yielding the CPU between polls."""
    while (sample := subscriber.try_recv()) is None:
        os.sched_yield()
    return sample.payload.to_bytes()


def floor_node(role: str, duration: float, run_id: str, listen: str, connect: str) -> None:
    """One side of the floor's ping-pong (a subprocess); the plant side prints its samples/s."""
    from cosim.service.nodes.common import settle
    from cosim.service.transport import NodeSession

    scenario = _scenario(duration)
    samples = int(round(duration / scenario.Ts))
    other = "controller" if role == "plant" else "plant"
    mine, theirs = ("PlantState", "Control") if role == "plant" else ("Control", "PlantState")
    if role == "plant":
        from plants.spec import open_plant
        model = open_plant(scenario.plant, scenario.base_dir)
    else:
        from controller import make_controller
        model = make_controller(scenario.problem, scenario.solver)
    with NodeSession(run_id, role, scenario.transport, [listen], [connect], peers=(other,), subscribe=[theirs]) as session:
        pub = session.publisher(mine)
        settle()
        session.start_barrier(60.0)
        start, begin_ns = time.perf_counter(), time.time_ns()
        if role == "plant":
            x = model.reset(np.asarray(scenario.x0, dtype=float), 0.0)
            for k in range(samples):
                pub.put(_HEADER.pack(k) + x.tobytes())
                received = session.receive(10.0)
                u = np.frombuffer(received.payload, dtype=float, offset=_HEADER.size)
                x = model.step(u, scenario.Ts)
            print(json.dumps({"samples_per_s": samples / (time.perf_counter() - start),
                              "loop_ns": [begin_ns, time.time_ns()]}), flush=True)
            session.wait_gone((other,), 5.0)
        else:
            for _ in range(samples):
                received = session.receive(10.0)
                k = _HEADER.unpack_from(received.payload)[0]
                x = np.frombuffer(received.payload, dtype=float, offset=_HEADER.size)
                result = model.step(0.0 + k * scenario.Ts, x.copy())
                pub.put(_HEADER.pack(k) + result.u.tobytes())


def zenoh_floor(duration: float, pinned: bool = True, raw: bool = False, compute: bool = True,
                runtime: str | None = None) -> tuple[float, dict]:
    """(samples/s, CPU per sample by thread: :meth:`ThreadClocks.per_sample`) of the floor's ping-pong
    (two processes, pinned as ``cosim run`` pins the pair; ``raw``: the zenoh API alone,
    :func:`raw_node`, else through :class:`NodeSession`; ``compute`` False: raw messages alone;
    ``runtime``: the ``ZENOH_RUNTIME`` of both sides, else the nodes')."""
    from cosim.service.cpus import pin_node
    from cosim.service.launch import new_run_id
    from cosim.service.transport import free_port

    run_id = new_run_id()
    ports = {"plant": free_port(), "controller": free_port()}
    procs = {}
    for role, other in (("plant", "controller"), ("controller", "plant")):
        command = [sys.executable, __file__, "--raw-node" if raw else "--floor-node", role, "--duration", repr(duration), "--run-id", run_id,
                   "--listen", f"tcp/127.0.0.1:{ports[role]}", "--connect", f"tcp/127.0.0.1:{ports[other]}"]
        command += [] if compute else ["--no-compute"]
        env = os.environ if runtime is None else {**os.environ, "ZENOH_RUNTIME": runtime}
        procs[role] = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                                       preexec_fn=functools.partial(pin_node, role) if pinned else None, process_group=0)
    clocks = ThreadClocks(lambda: {role: proc.pid for role, proc in procs.items()}, len(procs))
    outs = {role: proc.communicate(timeout=600) for role, proc in procs.items()}
    clocks.stop()
    for role, proc in procs.items():
        if proc.returncode != 0:
            raise SystemExit(f"floor {role} failed: {outs[role][1][-2000:]}")
    report = json.loads(outs["plant"][0].strip().splitlines()[-1])
    rate = float(report["samples_per_s"])
    return rate, clocks.per_sample(*report["loop_ns"], lambda a, b: rate * (b - a) * 1e-9)


def pipe_round_trip(round_trips: int = 20000) -> float:
    """Samples/s of the OS alone: two processes pinned as the pair is, 40 bytes each way
    through a pipe and back, blocking reads (what a round trip costs below any transport)."""
    out = subprocess.run([sys.executable, __file__, "--pipe-node", str(round_trips)],
                         capture_output=True, text=True, timeout=600, check=True).stdout
    return float(out.strip().splitlines()[-1])


def pipe_node(round_trips: int) -> None:
    """:func:`pipe_round_trip`'s process: forks the echoing side, prints the round trips per second."""
    from cosim.service.cpus import pin_node

    there_r, there_w = os.pipe()
    back_r, back_w = os.pipe()
    if os.fork() == 0:
        pin_node("controller")
        for _ in range(round_trips):
            os.write(back_w, os.read(there_r, 64))
        os._exit(0)
    pin_node("plant")
    payload = bytes(40)
    start = time.perf_counter()
    for _ in range(round_trips):
        os.write(there_w, payload)
        os.read(back_r, 64)
    print(round_trips / (time.perf_counter() - start), flush=True)
    os.wait()


def over_zenoh(duration: float, folder: Path) -> tuple[dict, np.ndarray, float, dict]:
    """(summary, per-sample wall [s] from the log, wall of the whole command [s], CPU per sample
    by thread: :meth:`ThreadClocks.per_sample`)."""
    log = folder / f"bench-{time.time_ns()}.mcap"
    start = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "run", "--duration", repr(duration), "--log", str(log), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    clocks = ThreadClocks(lambda: _children(proc.pid), 3)
    out, err = proc.communicate(timeout=600)
    clocks.stop()
    total = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"cosim run failed: {err}")
    summary = json.loads(out)
    wall = np.array(sorted(
        m.wall_time_ns for _, channel, _, m in iter_decoded(log)
        if channel.topic.endswith("/" + messages.TOPICS["PlantState"])
    ))
    per = np.diff(wall.astype(float)) * 1e-9
    log.unlink()
    cpu = clocks.per_sample(int(wall[0]), int(wall[-1]),
                            lambda a, b: float(np.searchsorted(wall, b) - np.searchsorted(wall, a)))
    return summary, per, total, cpu


_START = """
import json, sys
from cosim.scenario import load_scenario
from cosim.service.launch import run
summary = run(load_scenario(None, {"run.duration": 0.2}), log=sys.argv[1], progress=False, fork=sys.argv[2] == "fork")
print(json.dumps({"ok": summary.ok, "total_s": summary.total_s, "wall_s": summary.wall_s}))
"""


def start_up(fork: bool, folder: Path) -> tuple[float, float]:
    """(start-up overhead [s], wall of the whole command [s]) of a 0.2 s run of the default scenario,
    its nodes forked from ``cosim run`` or each started in a new interpreter."""
    log = folder / f"start-{time.time_ns()}.mcap"
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _START, str(log), "fork" if fork else "spawn"],
                          capture_output=True, text=True, check=False)
    total = time.perf_counter() - start
    summary = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.returncode == 0 else {"ok": False}
    if not summary["ok"]:
        raise SystemExit(f"cosim run failed: {proc.stderr}")
    log.unlink()
    return summary["total_s"] - summary["wall_s"], total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--start-ups", type=int, default=7, help="start-up pairs (forked, new interpreters)")
    parser.add_argument("--in-process-only", action="store_true",
                        help="only the in-process loop with its per-part times (benchmarks/inprocess_loop.txt)")
    parser.add_argument("--floor-node", choices=("plant", "controller"), help=argparse.SUPPRESS)
    parser.add_argument("--raw-node", choices=("plant", "controller"), help=argparse.SUPPRESS)
    parser.add_argument("--no-compute", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--pipe-node", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--run-id", help=argparse.SUPPRESS)
    parser.add_argument("--listen", help=argparse.SUPPRESS)
    parser.add_argument("--connect", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.floor_node:
        floor_node(args.floor_node, args.duration, args.run_id, args.listen, args.connect)
        return
    if args.raw_node:
        raw_node(args.raw_node, args.duration, args.run_id, args.listen, args.connect, not args.no_compute)
        return
    if args.pipe_node:
        pipe_node(args.pipe_node)
        return
    if args.in_process_only:
        report_in_process(args.duration, max(args.repeat, 3))
        return
    rows, cpus, transport, solves = [], [], [], []
    befores, afters = [], []  # the load right before and right after each turn
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            wait_quiet()
            befores.append(os.getloadavg())
            rate_ip, solve_ip_us = in_process(args.duration)
            rate_raw, cpu_raw = zenoh_floor(args.duration, raw=True)
            rate_floor, cpu_floor = zenoh_floor(args.duration)
            summary, per, total, cpu_run = over_zenoh(args.duration, Path(tmp))
            rows.append((rate_ip, rate_raw, rate_floor, summary, per, total))
            solves.append((solve_ip_us, summary["solve_time"]["median"] * 1e6))
            transport.append((pipe_round_trip(), zenoh_floor(args.duration, raw=True, compute=False)[0],
                              zenoh_floor(args.duration, raw=True, compute=False, runtime=ZENOH_RUNTIME_REALTIME)[0]))
            cpus.append({"raw zenoh floor": cpu_raw, "NodeSession floor": cpu_floor, "cosim run": cpu_run})
            afters.append(os.getloadavg())
        wait_quiet()
        starts = {fork: [] for fork in (True, False)}
        for _ in range(args.start_ups):  # alternating, so both see the same load
            for fork in (True, False):
                starts[fork].append(start_up(fork, Path(tmp)))
    afters.append(os.getloadavg())
    load_before = max(befores)  # the highest at the start of a turn: another job's
    load_after = max(afters)  # the highest right after a turn: the turn's own processes
    K = int(round(args.duration / 1e-3))
    print(f"# cosim throughput: paper scenario, {args.duration:g} s = {K} samples, lockstep; cosim run with logging")
    print(f"# machine: {_cpu()}, {os.cpu_count()} cores, {platform.platform()}, Python {platform.python_version()}")
    print(f"# load average (1, 5, 15 min) before {tuple(round(v, 2) for v in load_before)}, "
          f"after {tuple(round(v, 2) for v in load_after)} (each turn waits for a 1-min load < {QUIET}; "
          "after: the highest right after a turn)")
    print()
    print("Each layer's cost per sample, one run per row (us per sample = 1e6 / rate; the difference to the row above "
          "is what that layer adds):")
    print()
    print("| run | layer | samples/s | us per sample | + us over the row above | share of raw floor |")
    print("|---|---|---|---|---|---|")
    for i, (rate_ip, rate_raw, rate_floor, summary, per, total) in enumerate(rows):
        rate = summary["samples_per_s"]
        layers = [("in process (no transport)", rate_ip), ("raw zenoh floor (zenoh API alone)", rate_raw),
                  ("NodeSession floor (project session, raw bytes)", rate_floor), ("cosim run (3 nodes, logging)", rate)]
        previous = None
        for name, r in layers:
            us = 1e6 / r
            step = "" if previous is None else f"{us - previous:+.1f}"
            print(f"| {i} | {name} | {r:.0f} | {us:.1f} | {step} | {r / rate_raw:.2f} |")
            previous = us
    print()
    print("The transport alone, the same pinning, no compute (round trips of 40 bytes out, 16-24 back): the OS's "
          "pipe; the zenoh API with the nodes' runtime (one thread for the network, receive and accept tasks); the "
          "zenoh API with a receive runtime of its own (the nodes' setting before). The bound: the most any "
          "lockstep pair over zenoh can do here, 1e6 / (in process us + zenoh round trip us):")
    print()
    print("| run | pipe round trip [us] | zenoh round trip [us] | zenoh, own rx runtime [us] | own rx / nodes' | "
          "bound [samples/s] | cosim run / bound |")
    print("|---|---|---|---|---|---|---|")
    bounds = []
    for i, ((pipe, zenoh_rt, own_rx), row) in enumerate(zip(transport, rows)):
        bound = 1e6 / (1e6 / row[0] + 1e6 / zenoh_rt)
        bounds.append(bound)
        print(f"| {i} | {1e6 / pipe:.1f} | {1e6 / zenoh_rt:.1f} | {1e6 / own_rx:.1f} | {zenoh_rt / own_rx:.2f} | "
              f"{bound:.0f} | {row[3]['samples_per_s'] / bound:.2f} |")
    print()
    print("The compute in situ: the controller's logged solve (``solve_time_ns``, the node's clock from the state "
          "off the wire to the command's bytes in cosim run), median, in process and in cosim run of the same turn:")
    print()
    print("| run | cosim run median per sample [us] | p99 [us] | cosim run wall [s] | start-up overhead [s] "
          "| solve in process [us] | solve in cosim run [us] | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for i, ((_, _, _, summary, per, total), (solve_ip, solve_run)) in enumerate(zip(rows, solves)):
        startup = summary["total_s"] - summary["wall_s"]
        print(f"| {i} | {np.median(per) * 1e6:.1f} | {np.percentile(per, 99) * 1e6:.1f} | {total:.2f} | {startup:.2f} "
              f"| {solve_ip:.1f} | {solve_run:.1f} | {solve_run / solve_ip:.2f} |")
    print()
    print("Where each layer's time goes: CPU time per sample by node and thread, over the middle "
          f"{1 - 2 * WINDOW_MARGIN:.0%} of each loop, from /proc schedstat (a main thread's time includes its "
          "waits, which spin with sched_yield; zenoh's runtime threads by runtime; the recorder alone on the other CPU):")
    print()
    kinds = ("main", "zenoh rx", "zenoh net", "zenoh acc", "zenoh tx", "zenoh app", "other")
    print("| run | layer | node | " + " | ".join(kinds) + " | node total [us] |")
    print("|---|---|---|" + "---|" * (len(kinds) + 1))
    for i, layers in enumerate(cpus):
        for layer, cpu in layers.items():
            for node in ("plant", "controller", "recorder"):
                values = [cpu.get((node, kind), 0.0) for kind in kinds]
                if any(values):
                    print(f"| {i} | {layer} | {node} | " + " | ".join(f"{v:.1f}" for v in values) + f" | {sum(values):.1f} |")
    print()
    print(f"start-up of the default scenario (`cosim run`, 0.2 s simulated), {args.start_ups} alternating pairs, medians:")
    print()
    print("| nodes | start-up overhead [s] | whole command [s] |")
    print("|---|---|---|")
    medians = {fork: np.median(np.array(starts[fork]), axis=0) for fork in starts}
    for fork, label in ((True, "forked from cosim run"), (False, "new interpreters")):
        print(f"| {label} | {medians[fork][0]:.2f} | {medians[fork][1]:.2f} |")
    print(f"| ratio forked / new | {medians[True][0] / medians[False][0]:.2f} | {medians[True][1] / medians[False][1]:.2f} |")
    print()
    # Per layer its best run: the CPU alternates between two speeds (~1.7x) over seconds, so a
    # layer's slower runs are the machine's; the best of each layer are compared.
    rate = max(r[3]["samples_per_s"] for r in rows)
    raw, floor = max(r[1] for r in rows), max(r[2] for r in rows)
    session_gap = 1e6 / floor - 1e6 / raw
    if len(rows) > 1:
        print(f"best of {len(rows)} per layer: in process {max(r[0] for r in rows):.0f}, raw zenoh floor {raw:.0f}, "
              f"NodeSession floor {floor:.0f} (+{session_gap:.1f} us), cosim run {rate:.0f} samples/s "
              f"({1e6 / rate - 1e6 / raw:+.1f} us over the raw floor, {rate / raw:.2f} of it)")
        print()
    startup = medians[True][0]
    checks = [(f"cosim run >= {TARGET_RATE:.0f} samples/s", f"{rate:.0f} (the bound of the transport table: "
               f"{max(bounds):.0f})", rate >= TARGET_RATE),
              (f"cosim run >= {TARGET_FLOOR_RATIO:.0%} of the raw floor", f"{rate / raw:.0%}", rate / raw >= TARGET_FLOOR_RATIO),
              (f"NodeSession within {TARGET_SESSION_GAP_US:g} us of the raw floor", f"{session_gap:+.1f} us",
               session_gap <= TARGET_SESSION_GAP_US),
              (f"start-up overhead <= {TARGET_STARTUP_S} s", f"{startup:.2f} s", startup <= TARGET_STARTUP_S)]
    loaded = load_before[0] >= 1.0  # the run itself lifts the load: judged from the start
    verdict = (lambda ok: "loaded: rerun") if loaded else (lambda ok: "met" if ok else "MISSED")
    print("targets (each layer's best run): " + "; ".join(f"{name} -> {value} ({verdict(ok)})" for name, value, ok in checks))


if __name__ == "__main__":
    main()
