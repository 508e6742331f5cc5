"""The plant node: publishes the state each sample and holds the controls it receives.

Lockstep: it waits for control k before stepping to sample k+1 (deterministic). Real time:
it is paced by the wall clock at ``Ts``; a control that is not there by the next tick is
not waited for: the newest control that came late since is applied, else the previous one
is held, and the miss is counted and flagged in the next ``PlantState`` (``deadline_miss``,
``held_control``: what was applied).
"""
from __future__ import annotations

import time

import numpy as np

from cosim import messages
from cosim.errors import MessageError, WaitTimeout
from cosim.service.nodes import common
from cosim.service.nodes.common import NodeConfig, NodeResult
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

    def publish_state(self, k: int, x: np.ndarray, held: np.ndarray | None, miss: bool, plant=None) -> None:
        # With [plant] noise, disturbances or measurement the controller gets y, the log both.
        y = getattr(plant, "measurement", None)
        message = messages.plant_state(self.config.run_id, k, self.config.scenario.Ts, x, held_control=held,
                                       deadline_miss=miss, y=y)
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
            u = np.array(control.u, dtype=float)
            if (control.k != k and not (realtime and control.k < k)) or u.shape != (self.nu,) \
                    or not np.all(np.isfinite(u)):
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
    config = loop.config
    scenario = config.scenario
    timeout = scenario.transport.timeout_s
    x = plant.reset(np.asarray(scenario.x0, dtype=float), 0.0)
    held: np.ndarray | None = None
    for k in range(config.samples + 1):
        common.check_stop()
        loop.publish_state(k, x, held, False, plant)
        if k == config.samples:
            break
        u = loop.wait_control(k, time.perf_counter_ns() + round(timeout * 1e9))
        if u is None:
            raise _silent(k, timeout)
        x = plant.step(u, scenario.Ts)
        held = u
        loop.applied = k + 1


def _realtime(loop: _Plant, plant) -> None:
    config = loop.config
    scenario = config.scenario
    Ts = scenario.Ts
    x = plant.reset(np.asarray(scenario.x0, dtype=float), 0.0)
    held = np.zeros(len(scenario.input_names))
    last: np.ndarray | None = None
    miss = False
    # Ticks are absolute, in integer ns from k, so pacing never drifts. The clock starts when
    # control 0 arrives: sample 0 waits for it as in lockstep (the controller's first solve, and
    # a controller still leaving its start barrier: seen to take 13-145 ms), so no tick passes
    # before the controller is in its loop.
    timeout = scenario.transport.timeout_s
    origin_ns, Ts_ns = 0, messages.sample_time_ns(1, Ts)
    for k in range(config.samples + 1):
        common.check_stop()
        loop.publish_state(k, x, last, miss, plant)
        if k == config.samples:
            break
        if k == 0:
            u = loop.wait_control(0, time.perf_counter_ns() + round(timeout * 1e9))
            if u is None:
                raise _silent(0, timeout)
            origin_ns = time.perf_counter_ns()
        else:
            u = loop.wait_control(k, origin_ns + (k + 1) * Ts_ns)
        tick_ns = origin_ns + (k + 1) * Ts_ns
        miss = u is None
        if miss:  # the newest control there is: one that came late, else the one held
            loop.misses += 1
            u = held if loop.late_control is None else loop.late_control
        loop.late_control = None
        x = plant.step(u, Ts)
        held = last = u
        loop.applied = k + 1
        common.collect_if_due()
        _sleep_until(tick_ns, TICK_SPIN_NS if loop.realtime_class else TICK_SPIN_NORMAL_NS)


def _silent(k: int, timeout: float) -> WaitTimeout:
    return WaitTimeout(f"no control for sample {k} within {timeout:g} s: the controller is connected but does not answer")


#: The last stretch of a wait for a tick that is spun rather than slept [ns], in the real-time
#: class: a sleep there overshoots by 29 us (median), 92 us (p99), 148 us (p99.9) on the 2-core
#: machine at load 3.6, where a normal thread's overshoots by 99 us, 426 us, 2.7 ms
#: (:data:`TICK_SPIN_NORMAL_NS`: a longer spin cannot catch those, and would take the CPU).
TICK_SPIN_NS = 100_000
TICK_SPIN_NORMAL_NS = 300_000


def _sleep_until(tick_ns: int, spin_ns: int) -> None:
    """Sleep until ``tick_ns`` (``time.perf_counter_ns()``), the last ``spin_ns`` spun."""
    remaining_ns = tick_ns - time.perf_counter_ns()
    if remaining_ns > spin_ns:
        time.sleep((remaining_ns - spin_ns) * 1e-9)
    while time.perf_counter_ns() < tick_ns:
        pass


def enter_process() -> None:
    """Make this process the plant node's (``cosim plant``, or forked by ``cosim run``): SIGINT
    and SIGTERM stop it at the loop's next safe point, so its end-of-run is always sent."""
    common.stop_at_safe_points()
