"""The controller node: answers each plant state with a control and its horizon solution.

The controller is built (derived and compiled) before the node announces itself, so the
start barrier also waits for the compile. Control k is published before the horizon
solution k, so the log message is built while the plant already steps.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from cosim import messages
from cosim.errors import CosimError, MessageError, TransportError, WaitTimeout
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
    from cosim.inprocess import make_estimator

    scenario = config.scenario
    controller = make_controller(scenario.problem, scenario.solver)
    estimator = make_estimator(scenario)
    # What the plant measures: y when it sends one (noise, outputs, delay), else the state.
    ny = len(scenario.output_names)
    u_previous = None
    with common.open_session(config, NAME, ["PlantState", "EndOfRun"]) as session:
        control_pub = session.publisher("Control")
        solution_pub = session.publisher("HorizonSolution", required=False)
        estimate_pub = session.publisher("Estimate", required=False) if estimator is not None else None
        end_pub = session.publisher("EndOfRun", required=False)
        session.start_barrier(config.start_timeout_s)
        start = time.monotonic()
        run_id, Ts, timeout = config.run_id, scenario.Ts, scenario.transport.timeout_s
        realtime = scenario.mode == "realtime"
        expected, sent, rejected = 0, 0, 0
        code, reason, origin = "", "", ""
        try:
            while True:
                received = session.receive(timeout)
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
                x = np.array(state.y if len(state.y) else state.x, dtype=float)
                # Real time may skip samples (the plant does not wait); lockstep may not.
                if (k != expected and not (realtime and k > expected)) or x.shape != (ny,):
                    rejected += 1
                    continue
                expected = k + 1
                if k >= config.samples:
                    continue  # the final state: logged, not controlled
                # The same calls as controller.closed_loop.simulate, so the run is bit for bit the same.
                estimate = None
                # The EKF predicts one Ts from the control it sent last: in lockstep that is what the
                # plant held; a real-time sample skipped or a control held late is not modelled.
                if estimator is not None:
                    estimate = estimator.step(x, u_previous)
                    x = estimate.x
                result = controller.step(0.0 + k * Ts, x)
                u_previous = result.u
                control_pub.put(messages.control(run_id, k, Ts, result).SerializeToString())
                if estimate is not None:  # before the horizon: its arrival tells the recorder sample k is whole
                    estimate_pub.put(messages.estimate(run_id, k, Ts, estimate).SerializeToString())
                solution_pub.put(messages.horizon(run_id, k, Ts, result).SerializeToString())
                sent += 1
        except TransportError as exc:
            code, reason = common.transport_code(exc), str(exc).removeprefix(f"{NAME}: ")
        except KeyboardInterrupt:
            code, reason = "interrupted", "interrupted"
        ok = code == "completed"
        try:
            if code != "completed":  # relays too: the recorder then knows this stream is over
                end_pub.put(messages.end_of_run(run_id, sent, False, code, reason, NAME).SerializeToString())
            session.wait_gone(("recorder",), common.LINGER_S if ok else 1.0)
        except CosimError:
            pass  # the peers are gone already
        return NodeResult(NAME, ok, code, reason, sent, origin=origin, rejected=rejected,
                          wall_s=time.monotonic() - start)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim controller``."""
    common.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    """``cosim controller``: run the controller node; exit status 0 if the run completed."""
    common.stop_on_sigterm()
    return common.report(run(common.config_from_args(args)))
