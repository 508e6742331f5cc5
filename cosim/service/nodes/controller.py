"""The controller node: answers each plant state with a control; batches the log's records.

The controller is built (derived and compiled, or loaded from the cache) before the node
announces itself, so the start barrier also waits for the compile. The plant gets only
what its next step needs (``k``, ``u``: :func:`cosim.messages.command`); the state as
received, the full control with its solver counters and the horizon solution (packed as
numbers, :func:`cosim.messages.control_sample`: the recorder encodes them) go to the
recorder in one :class:`cosim.messages.LogBatch` per log chunk (:mod:`cosim.service.logbatch`),
built after the command is sent - in lockstep for :data:`LOG_BURST` samples at a time
(:class:`_LogBurst`). The fine-grid check of each plan (``predicted_margin``) is
left to the log's readers, off this CPU (:mod:`cosim.service.plancheck`); a run without a
recorder logs nothing, so it checks nothing.

The logged solve time (``Control.solve_time_ns``) is the node's clock: from the moment it
took the state off its channel to the command's bytes, the state's decoding, the
estimator's update, the solve and the command's encoding included (the
estimator's own time is also logged apart, ``Estimate.time_ns``); the publication is not.
Only timing differs from the in-process log, where it is the controller's own time.

In real time the controller solves the newest state it has: a state that waited while the
previous solve ran is logged but skipped when a newer one is already queued, so a controller
that fell behind once catches up at the next solve instead of staying behind.
"""
from __future__ import annotations

import logging
import math
import sys
import time
from collections import deque

import numpy as np

from cosim import messages
from cosim.errors import MessageError, WaitTimeout
from cosim.service.logbatch import LogBatcher
from cosim.service.nodes import common
from cosim.service.nodes.common import NodeConfig, NodeResult
from cosim.service.plancheck import leaves_check_to_log

NAME = "controller"
#: In lockstep the controller does the log's work (encoding and batching its records) for up to
#: this many samples at a time, after the last one's command, and at the latest when the next
#: sample starts a new log batch (0.1 s of simulated time: 100 samples at Ts = 1 ms): on the CPU
#: the lockstep pair shares, Python code interleaved with the plant's runs slower than in a loop
#: with warm caches (scratch timings in the machine's slow phase: with thread clocks, the log's
#: work 44 us a sample done each sample, 26-33 us in bursts of 16; `cosim run` of 8 s,
#: alternated, 2,806-2,846 samples/s in bursts of 100 against 2,700-2,769 in bursts of 16).
#: Real time does it every sample: no burst holds the next solve.
LOG_BURST = 100
#: ... or once the first sample waiting is this old [s] of wall time (a slow run's records reach
#: the batcher, whose batches go out at most ``logbatch.MAX_BATCH_AGE_S`` after their first).
LOG_BURST_S = 0.1


def run(config: NodeConfig) -> NodeResult:
    """Run the controller node until the plant ends the run; never raises for run failures.

    Parameters
    ----------
    config : NodeConfig

    Returns
    -------
    NodeResult
        ``samples`` is the number of controls sent.
    """
    from controller import make_controller
    from cosim.execution.closed_loop import ControllerComponent
    from cosim.uncertainty import make_estimator

    scenario = config.scenario
    controller = make_controller(scenario.problem, scenario.solver)
    # The component the in-process master steps: the same calls, so the run is bit for bit the same.
    component = ControllerComponent(controller, scenario.Ts, len(scenario.output_names), len(scenario.input_names),
                                    make_estimator(scenario))
    return common.node_life(_Controller(config, controller, component))


class _Controller(common.NodeLoop):
    """The controller node in its life (:func:`common.node_life`): the solver, the estimator,
    the counters, and what it does around the loop."""

    name = NAME
    subscribe = ("PlantState", "EndOfRun")
    linger_for = ("recorder",)

    def __init__(self, config: NodeConfig, controller, component) -> None:
        super().__init__(config)
        self.controller = controller
        self.component = component
        self.sent, self.rejected, self.skipped = 0, 0, 0

    def open(self, session) -> None:
        scenario = self.config.scenario
        self.control_pub = session.publisher("Control")
        recording = "recorder" in self.config.peers
        self.leaves_check = recording and leaves_check_to_log(scenario)
        self.batcher = LogBatcher(session.publisher("LogBatch") if recording else None, self.config.run_id, NAME,
                                  common.chunk_ns(scenario), background=scenario.mode == "realtime",
                                  plans_unchecked=self.leaves_check)
        self.log = _LogBurst(self.batcher, self.config.run_id, scenario.Ts,
                             LOG_BURST if scenario.mode == "lockstep" else 1)
        self.end_pub = session.publisher("EndOfRun", required=False)

    def loop(self, session, realtime_class: bool) -> common.Ending:
        config, component = self.config, self.component
        recording = "recorder" in config.peers
        component.initialize(0)
        control_pub, log, leaves_check = self.control_pub, self.log, self.leaves_check
        scenario = config.scenario
        realtime = scenario.mode == "realtime"
        spin_s, sleep_s = common.wait_steps(realtime_class)
        # What the plant measures: y when it sends one (noise, outputs, delay), else the state.
        ny = len(scenario.output_names)
        run_id, Ts, timeout, samples = config.run_id, scenario.Ts, scenario.transport.timeout_s, config.samples
        Ts_ns = messages.sample_time_ns(1, Ts)
        expected, sent, rejected, skipped = 0, 0, 0, 0
        code, reason, origin = "", "", ""
        queued: deque = deque()  # real time: messages taken off the bus while looking for a newer state
        try:
            while True:
                received = queued.popleft() if queued else session.receive(timeout, spin_s=spin_s, sleep_s=sleep_s)
                if received is None:
                    raise WaitTimeout(f"no plant state for sample {expected} within {timeout:g} s")
                if received.message_type == "EndOfRun":
                    try:
                        end = messages.decode("EndOfRun", received.payload, run_id=run_id)
                    except MessageError:
                        rejected += 1
                        continue
                    if end.ok and end.node == "plant":
                        code, reason = "completed", f"completed {sent} samples"
                    else:
                        code, reason, origin = "ended_by_peer", end.reason, end.node or "unknown"
                    break
                if received.message_type != "PlantState":
                    rejected += 1
                    continue
                try:
                    state = messages.decode("PlantState", received.payload, run_id=run_id)
                except MessageError:
                    rejected += 1
                    continue
                k = state.k
                if recording:
                    log.state(state.t_ns, received.payload, k, state.deadline_miss)
                x = np.array(list(state.y if len(state.y) else state.x))  # a list first: 2 us cheaper
                # Real time may skip samples (the plant does not wait); lockstep may not.
                if (k != expected and not (realtime and k > expected)) or x.shape != (ny,):
                    rejected += 1
                    continue
                expected = k + 1
                if k >= samples:
                    continue  # the final state: logged, not controlled
                if realtime and _newer_state_queued(session, queued):
                    skipped += 1
                    continue
                # The EKF predicts one Ts from the control it sent last: in lockstep that is what the
                # plant held; a real-time sample skipped or a control held late is not modelled.
                component.set_input("y", x)
                component.do_step(k * Ts_ns, Ts_ns)
                result, estimate = component.result, component.estimate
                command = messages.command(run_id, k, Ts, result.u)
                step_ns = time.perf_counter_ns() - received.received_ns
                control_pub.put(command)
                sent += 1
                if recording:  # else nothing is logged: no margin to check, no record to keep
                    if leaves_check:  # the recorder checks every plan, as check_plan does in process
                        result.predicted_margin = math.nan
                    log.control(state.t_ns, k, result, estimate, step_ns)
                if realtime:
                    common.collect_if_due()
        finally:
            self.sent, self.rejected, self.skipped = sent, rejected, skipped
        return common.Ending(code, reason, origin)

    def end(self, session, ending: common.Ending) -> common.Ending:
        self.log.run()
        self.batcher.flush(final=True)  # the end of this node's log stream, before any end-of-run
        if not ending.ok:  # relays too: the recorder then knows this stream is over
            end = messages.end_of_run(self.config.run_id, self.sent, False, ending.code, ending.reason, NAME)
            self.end_pub.put(end.SerializeToString())
        return ending

    def result(self, ending: common.Ending, wall_s: float) -> NodeResult:
        return NodeResult(NAME, ending.ok, ending.code, ending.reason, self.sent, origin=ending.origin,
                          rejected=self.rejected, skipped=self.skipped, wall_s=wall_s)


class _LogBurst:
    """The log's work of the samples since the last burst, done in one go (:data:`LOG_BURST`).

    Each sample leaves its state's bytes and its control's result here, and every ``size``
    samples, when the next sample starts a new log batch, or :data:`LOG_BURST_S` after the
    first one waited, the burst packs them (:func:`cosim.messages.control_sample`) into the
    batcher in their order. No sample waits past its batch, so a node killed with ``-9``
    still loses at most the batch it was filling.
    """

    def __init__(self, batcher: LogBatcher, run_id: str, Ts: float, size: int) -> None:
        self.batcher, self.run_id, self.Ts, self.size = batcher, run_id, Ts, size
        self.Ts_ns, self.batch_ns = messages.sample_time_ns(1, Ts), batcher.batch_ns
        self.waiting: list[tuple] = []
        self.controls = 0
        self.since = 0.0

    def state(self, t_ns: int, payload: bytes, k: int, deadline_miss: bool) -> None:
        """Sample ``k``'s PlantState as received."""
        if not self.waiting:
            self.since = time.monotonic()
        self.waiting.append((self.batcher.state, (t_ns, payload, k, deadline_miss)))

    def control(self, t_ns: int, k: int, result, estimate, step_ns: int) -> None:
        """Sample ``k``'s control (``result``, ``estimate``: the controller's, kept as they are),
        its logged solve time ``step_ns`` [ns]; the burst runs if it is due."""
        self.waiting.append((self._control, (t_ns, k, result, estimate, step_ns, time.time_ns())))
        self.controls += 1
        if (self.controls >= self.size or (t_ns + self.Ts_ns) // self.batch_ns != t_ns // self.batch_ns
                or time.monotonic() - self.since >= LOG_BURST_S):
            self.run()

    def run(self) -> None:
        """Pack and batch every sample waiting, in order."""
        for keep, args in self.waiting:
            keep(*args)
        self.waiting.clear()
        self.controls = 0

    def _control(self, t_ns: int, k: int, result, estimate, step_ns: int, wall_ns: int) -> None:
        run_id, Ts, batcher = self.run_id, self.Ts, self.batcher
        estimated = None if estimate is None else messages.estimate(run_id, k, Ts, estimate).SerializeToString()
        batcher.control(t_ns, messages.control_sample(k, Ts, result, solve_time_ns=step_ns, wall_time_ns=wall_ns),
                        step_ns, result.fallback, estimate=estimated)
        batcher.send_if_due(messages.sample_time_ns(k + 1, Ts))


def _newer_state_queued(session, queued: deque) -> bool:
    """Move every message that has arrived into ``queued``; True if one of them is a plant state."""
    while (received := session.receive(0.0, check_peers=False)) is not None:
        queued.append(received)
    return any(received.message_type == "PlantState" for received in queued)


def enter_process() -> None:
    """Make this process the controller node's (``cosim controller``, or forked by ``cosim run``):
    SIGTERM ends it as Ctrl-C does, and it says on stderr when the solver is compiled (a
    problem's first run), as its peers wait meanwhile, and when its budget is too small for the
    problem (:data:`controller.pmp.HELD_IN_A_ROW`)."""
    common.stop_on_sigterm()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"cosim {NAME}: %(message)s"))
    log = logging.getLogger("controller")  # controller.compiled (the compile), controller.pmp (a budget too small)
    log.addHandler(handler)
    log.setLevel(logging.INFO)
