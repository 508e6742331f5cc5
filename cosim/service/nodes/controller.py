"""The controller node: answers each plant state with a control; batches the log's records.

The controller is built (derived and compiled, or loaded from the cache) before the node
announces itself, so the start barrier also waits for the compile. The plant gets only
what its next step needs (``k``, ``u``: :func:`cosim.messages.command`); the state as
received, the full control with its solver counters and the horizon solution go to the
recorder in one :class:`cosim.messages.LogBatch` per log chunk (:mod:`cosim.service.logbatch`),
built after the command is sent.

The logged solve time (``Control.solve_time_ns``) is the node's clock: from the moment it
took the state off its channel to the command's bytes, the state's decoding, the log's
record of it, the estimator's update, the solve and the command's encoding included (the
estimator's own time is also logged apart, ``Estimate.time_ns``); the publication is not.
Only timing differs from the in-process log, where it is the controller's own time.

In real time the controller solves the newest state it has: a state that waited while the
previous solve ran is logged but skipped when a newer one is already queued, so a controller
that fell behind once catches up at the next solve instead of staying behind.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from collections import deque

import numpy as np

from cosim import messages
from cosim.errors import CosimError, MessageError, TransportError, WaitTimeout
from cosim.service.logbatch import LogBatcher
from cosim.service.nodes import common
from cosim.service.nodes.common import NodeConfig, NodeResult

NAME = "controller"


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
    from cosim.execution.closed_loop import ControllerComponent, check_plan
    from cosim.uncertainty import make_estimator

    scenario = config.scenario
    controller = make_controller(scenario.problem, scenario.solver)
    # What the plant measures: y when it sends one (noise, outputs, delay), else the state.
    ny = len(scenario.output_names)
    # The component the in-process master steps: the same calls, so the run is bit for bit the same.
    component = ControllerComponent(controller, scenario.Ts, ny, len(scenario.input_names), make_estimator(scenario))
    component.initialize(0)
    with common.open_session(config, NAME, ["PlantState", "EndOfRun"]) as session:
        control_pub = session.publisher("Control")
        recording = "recorder" in config.peers
        realtime = scenario.mode == "realtime"
        batcher = LogBatcher(session.publisher("LogBatch") if recording else None, config.run_id, NAME,
                             common.chunk_ns(scenario), background=realtime)
        end_pub = session.publisher("EndOfRun", required=False)
        spin_s, sleep_s = common.wait_steps(common.settle(realtime))  # before the barrier: peers may start at once
        common.start_barrier(session, config)
        start = time.monotonic()
        run_id, Ts, timeout = config.run_id, scenario.Ts, scenario.transport.timeout_s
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
                batcher.state(state.t_ns, received.payload, k, state.deadline_miss)
                x = np.array(state.y if len(state.y) else state.x, dtype=float)
                # Real time may skip samples (the plant does not wait); lockstep may not.
                if (k != expected and not (realtime and k > expected)) or x.shape != (ny,):
                    rejected += 1
                    continue
                expected = k + 1
                if k >= config.samples:
                    continue  # the final state: logged, not controlled
                if realtime and _newer_state_queued(session, queued):
                    skipped += 1
                    continue
                # The EKF predicts one Ts from the control it sent last: in lockstep that is what the
                # plant held; a real-time sample skipped or a control held late is not modelled.
                component.set_input("y", x)
                component.do_step(messages.sample_time_ns(k, Ts), messages.sample_time_ns(1, Ts))
                result, estimate = component.result, component.estimate
                command = messages.command(run_id, k, Ts, result.u)
                step_ns = time.perf_counter_ns() - received.received_ns
                control_pub.put(command)
                sent += 1
                check_plan(controller, result)  # off the critical path: the control is out
                estimated = None if estimate is None else messages.estimate(run_id, k, Ts, estimate).SerializeToString()
                batcher.control(state.t_ns,
                                messages.control(run_id, k, Ts, result, solve_time_ns=step_ns).SerializeToString(),
                                messages.horizon_bytes(run_id, k, Ts, result), step_ns, result.fallback,
                                estimate=estimated)
                batcher.send_if_due(messages.sample_time_ns(k + 1, Ts))
                if realtime:
                    common.collect_if_due()
        except TransportError as exc:
            code, reason = common.transport_code(exc), str(exc).removeprefix(f"{NAME}: ")
        except KeyboardInterrupt:
            code, reason = "interrupted", "interrupted"
        ok = code == "completed"
        common.unsettle(realtime)
        try:
            batcher.flush(final=True)  # the end of this node's log stream, before any end-of-run
            if code != "completed":  # relays too: the recorder then knows this stream is over
                end_pub.put(messages.end_of_run(run_id, sent, False, code, reason, NAME).SerializeToString())
            session.wait_gone(("recorder",), common.LINGER_S if ok else 1.0)
        except CosimError:
            pass  # the peers are gone already
        return NodeResult(NAME, ok, code, reason, sent, origin=origin, rejected=rejected, skipped=skipped,
                          wall_s=time.monotonic() - start)


def _newer_state_queued(session, queued: deque) -> bool:
    """Move every message that has arrived into ``queued``; True if one of them is a plant state."""
    while (received := session.receive(0.0, check_peers=False)) is not None:
        queued.append(received)
    return any(received.message_type == "PlantState" for received in queued)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim controller``."""
    common.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    """``cosim controller``: run the controller node; exit status 0 if the run completed."""
    common.stop_on_sigterm()
    _tell_when_compiling()
    return common.report(run(common.config_from_args(args)))


def _tell_when_compiling() -> None:
    """Print on stderr when the solver is compiled (a problem's first run): its peers wait meanwhile."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"cosim {NAME}: %(message)s"))
    log = logging.getLogger("controller.compiled")
    log.addHandler(handler)
    log.setLevel(logging.INFO)
