"""The plant node: publishes the state each sample and holds the controls it receives.

The node runs the in-process master (:mod:`cosim.execution.closed_loop`) with its local
plant component and a *remote controller*: a component whose step publishes the state and
takes control k off the bus, so zenoh is where the controller runs, not a second master.
Lockstep (:class:`~cosim.execution.FixedStep`): it waits for control k before stepping to
sample k+1 (deterministic). Real time (:class:`~cosim.execution.RealTime`): it is paced by
the wall clock at ``Ts``; a control that is not there by the next tick is not waited for:
the newest control that came late since is applied, else the previous one is held, and the
miss is counted and flagged in the next ``PlantState`` (``deadline_miss``, ``held_control``:
what was applied).
"""
from __future__ import annotations

import time

import numpy as np

from cosim import messages
from cosim.errors import MessageError, WaitTimeout
from cosim.execution import Connection, Execution, FixedStep, RealTime, WallClock
from cosim.execution.closed_loop import PlantComponent
from cosim.execution.realtime import TICK_SPIN_NORMAL_NS, TICK_SPIN_NS
from cosim.service.nodes import common
from cosim.service.nodes.common import NodeConfig, NodeResult
from plants.base import all_finite
from plants.errors import PlantError

NAME = "plant"
#: Longest a wait for a control goes without looking for a stop request [s].
STOP_POLL_S = 0.05


class _EndedElsewhere(Exception):
    """Another node published EndOfRun."""

    def __init__(self, end: messages.Message) -> None:
        self.end = end
        super().__init__(f"the {end.node or 'unknown'} node ended the run: {end.reason}")


class _Plant(common.NodeLoop):
    """The plant node in its life (:func:`common.node_life`): the loop state (counters and the
    held input) and what it does around the loop."""

    name = NAME
    subscribe = ("Control", "EndOfRun")
    linger_for = ("recorder", "controller")

    def __init__(self, config: NodeConfig, plant) -> None:
        super().__init__(config)
        self.plant = plant
        self.nu = len(config.scenario.input_names)
        self.rejected = 0
        self.late = 0
        self.late_control: np.ndarray | None = None  # real time: the newest control that came late
        self.misses = 0
        self.applied = 0
        self.realtime_class = False  # set by common.settle

    def open(self, session) -> None:
        self.session = session
        self.state_pub = session.publisher("PlantState")
        self.end_pub = session.publisher("EndOfRun", required=False)

    def loop(self, session, realtime_class: bool) -> common.Ending:
        self.realtime_class = realtime_class
        (_lockstep if self.config.scenario.mode == "lockstep" else _realtime)(self, self.plant)
        return common.Ending("completed", f"completed {self.applied} samples")

    def failed(self, exc: Exception) -> common.Ending | None:
        if isinstance(exc, _EndedElsewhere):
            return common.Ending("ended_by_peer", exc.end.reason, exc.end.node)
        if isinstance(exc, PlantError):
            # The FMU call and its status (or the integrator's complaint) are in exc.
            k = self.applied
            Ts = self.config.scenario.Ts
            return common.Ending("plant_failed", f"the plant failed stepping sample {k} (t = {k * Ts:.9g} s): {exc}")
        return None

    def end(self, session, ending: common.Ending) -> common.Ending:
        self.publish_end(self.applied, ending.ok, ending.code, ending.reason)  # relays too: the recorder then knows we are done
        return ending

    def result(self, ending: common.Ending, wall_s: float) -> NodeResult:
        return NodeResult(
            NAME, ending.ok, ending.code, ending.reason, self.applied, origin=ending.origin, rejected=self.rejected,
            late=self.late, deadline_misses=self.misses, wall_s=wall_s,
        )

    def publish_state(self, k: int, x: np.ndarray, held: np.ndarray | None, miss: bool, local: PlantComponent) -> None:
        # With [plant] noise, disturbances or measurement the controller gets y, the log both; a
        # system plant's component outputs beside the state go with it.
        y = getattr(local.plant, "measurement", None)
        message = messages.plant_state(self.config.run_id, k, self.config.scenario.Ts, x, held_control=held,
                                       deadline_miss=miss, y=y, signals=local.signals if local.signalled else None)
        self.state_pub.put(message.SerializeToString())

    def publish_end(self, samples: int, ok: bool, code: str, reason: str) -> None:
        end = messages.end_of_run(self.config.run_id, samples, ok, code, reason, NAME)
        self.end_pub.put(end.SerializeToString())

    def wait_control(self, k: int, deadline_ns: int) -> np.ndarray | None:
        """Control k, or None if ``deadline_ns`` (``time.perf_counter_ns()``) passed first.

        In the real-time class the wait sleeps in short steps rather than spins
        (:func:`common.wait_steps`): the plant shares its CPU with the recorder.
        """
        run_id = self.config.run_id
        realtime = self.config.scenario.mode == "realtime"
        spin_s, sleep_s = common.wait_steps(self.realtime_class)
        while True:
            common.check_stop()
            remaining = max(0.0, (deadline_ns - time.perf_counter_ns()) * 1e-9)
            received = self.session.receive(min(STOP_POLL_S, remaining), spin_s=spin_s, sleep_s=sleep_s)
            if received is None:
                if remaining <= STOP_POLL_S:
                    return None
                continue
            if received.message_type == "EndOfRun":
                try:
                    end = messages.decode("EndOfRun", received.payload, run_id=run_id)
                except MessageError:
                    self.rejected += 1
                    continue
                if end.node != NAME:
                    raise _EndedElsewhere(end)
                continue
            if received.message_type != "Control":
                self.rejected += 1
                continue
            try:
                control = messages.decode("Control", received.payload, run_id=run_id)
            except MessageError:
                self.rejected += 1
                continue
            u = np.array(list(control.u))  # a list first: numpy reads protobuf's container slowly (3 us)
            if (control.k != k and not (realtime and control.k < k)) or u.shape != (self.nu,) or not all_finite(u):
                self.rejected += 1
                continue
            if control.k < k:  # after its deadline: applied at this tick unless control k comes
                self.late += 1
                self.late_control = u
                continue
            return u


def run(config: NodeConfig) -> NodeResult:
    """Run the plant node until the end of the run; never raises for run failures.

    Parameters
    ----------
    config : NodeConfig

    Returns
    -------
    NodeResult
        ``samples`` is the number of controls applied.
    """
    from cosim.uncertainty import open_scenario_plant

    plant = open_scenario_plant(config.scenario)
    try:
        return common.node_life(_Plant(config, plant))
    finally:
        plant.close()


def _lockstep(loop: _Plant, plant) -> None:
    _run(loop, plant, FixedStep(messages.sample_time_ns(1, loop.config.scenario.Ts), sequence=SEQUENCE))


def _realtime(loop: _Plant, plant) -> None:
    _run(loop, plant, RealTime(FixedStep(messages.sample_time_ns(1, loop.config.scenario.Ts), sequence=SEQUENCE),
                               TICK_SPIN_NS if loop.realtime_class else TICK_SPIN_NORMAL_NS, common.collect_if_due))


#: The protocol's order within a sample: the controller's answer to y_k, then the plant holds it.
SEQUENCE = ("controller", "plant")


class _RemoteController:
    """The controller as the plant node's execution sees it: a component (input ``x``, output ``u``).

    Its step at sample k publishes the plant's state (and measurement) and waits for control
    k: until the transport's timeout in lockstep and for real time's sample 0 (the ``clock``
    starts when control 0 is in), else until the tick, with the late and held-control rules
    of the module docstring. The counters are the node's (``loop``).
    """

    name = "controller"

    def __init__(self, loop: _Plant, local: PlantComponent, clock: WallClock | None) -> None:
        self.loop, self.local, self.clock = loop, local, clock
        nx = local.outputs["x"]
        self.inputs, self.outputs = {"x": nx}, {"u": loop.nu}
        self.x = np.zeros(nx)
        self.u = np.zeros(loop.nu)  # held when a real-time control misses its tick
        self.last: np.ndarray | None = None  # the control applied last (published as held)
        self.miss = False

    def initialize(self, t0_ns: int) -> None:
        pass

    def set_input(self, port: str, value: np.ndarray) -> None:
        self.x = value

    def get_output(self, port: str) -> np.ndarray:
        return self.u

    def publish(self, k: int) -> None:
        """Publish sample k's state, with the control applied before it and whether it missed its tick."""
        common.check_stop()
        self.loop.publish_state(k, self.x, self.last, self.miss, self.local)

    def do_step(self, t_ns: int, dt_ns: int) -> None:
        loop, clock = self.loop, self.clock
        k = loop.applied
        self.publish(k)
        if clock is None or clock.origin_ns is None:
            timeout = loop.config.scenario.transport.timeout_s
            u = loop.wait_control(k, time.perf_counter_ns() + round(timeout * 1e9))
            if u is None:
                raise _silent(k, timeout)
            if clock is not None:
                clock.start()
        else:
            u = loop.wait_control(k, clock.tick_ns(k))
            self.miss = u is None
            if self.miss:  # the newest control there is: one that came late, else the one held
                loop.misses += 1
                u = self.u if loop.late_control is None else loop.late_control
            loop.late_control = None
        self.u = self.last = u


def _run(loop: _Plant, plant, algorithm) -> None:
    """The node's execution: the local plant and the remote controller, stepped by ``algorithm``;
    samples 0 .. K-1 controlled, then the final state K published (logged, not controlled)."""
    scenario = loop.config.scenario
    local = PlantComponent(plant, scenario.x0, scenario.Ts, loop.nu)
    remote = _RemoteController(loop, local, getattr(algorithm, "clock", None))
    execution = Execution([remote, local], [Connection(("plant", "x"), ("controller", "x")),
                                            Connection(("controller", "u"), ("plant", "u"))], algorithm)
    execution.initialize()
    for _ in range(loop.config.samples):
        execution.step()
        loop.applied += 1
    execution.pass_inputs("controller")
    remote.publish(loop.config.samples)


def _silent(k: int, timeout: float) -> WaitTimeout:
    return WaitTimeout(f"no control for sample {k} within {timeout:g} s: the controller is connected but does not answer")


def enter_process() -> None:
    """Make this process the plant node's (``cosim plant``, or forked by ``cosim run``): SIGINT
    and SIGTERM stop it at the loop's next safe point, so its end-of-run is always sent."""
    common.stop_at_safe_points()
