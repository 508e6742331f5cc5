"""The fine-grid check of the controller's plans, made where its log is read, not where it solves.

Every logged Control carries ``predicted_margin``: its plan's constraint margin re-integrated
on the fine grid (``PMPController.check_plan``), as long to compute as the solve itself
(20-30 us a sample at ``paper``, measured). In process the loop checks each plan once the
control is out; over zenoh that work would still share the lockstep pair's CPU. So the
controller node of a run that records sends its Controls without a margin, in log batches
marked ``plans_unchecked``, and their readers - the recorder, a live viewer - fill it in
from the sample's HorizonSolution (which follows it: both come from one packed record,
:func:`cosim.messages.control_sample`) with an instance of the same controller of their own
(``PMPController.check_logged_plan``): the same inputs, so the margin the in-process loop
logs, bit for bit, computed on the recorder's CPU.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from cosim import messages
from cosim.messages import Message, Record
from cosim.scenario import Scenario


def leaves_check_to_log(scenario: Scenario) -> bool:
    """Whether the controller of ``scenario`` leaves its plans' check to the log's readers when the
    run records: the compiled PMP solver does (``solve_bvp`` checks no plan)."""
    return scenario.solver.method != "solve_bvp"


class PlanChecker:
    """Fills in the margins a controller node left to the readers of its log batches.

    Parameters
    ----------
    check : callable
        ``check(t, x, lam) -> margin``: the sample time [s] and the plan's nodes (n+1, nx)
        (``PMPController.check_logged_plan``).
    """

    def __init__(self, check: Callable[[float, np.ndarray, np.ndarray], float]) -> None:
        self._check = check

    @classmethod
    def of(cls, scenario: Scenario) -> PlanChecker | None:
        """The checker of ``scenario``'s plans (its controller built here, or loaded from the
        solver cache); None if its controller leaves none to the log (:func:`leaves_check_to_log`)."""
        if not leaves_check_to_log(scenario):
            return None
        from controller import make_controller

        return cls(make_controller(scenario.problem, scenario.solver).check_logged_plan)

    def give_margin(self, control: Message, horizon: Message) -> None:
        """Append to ``control`` (a decoded Control without ``predicted_margin``) the margin of its
        plan ``horizon`` (the HorizonSolution of the same sample); none if it is NaN, as
        :func:`cosim.messages.control` logs none."""
        nx = horizon.nx
        x = np.array(list(horizon.x)).reshape(-1, nx)  # a list first: numpy reads protobuf's containers slowly
        lam = np.array(list(horizon.lam)).reshape(-1, nx)
        margin = self._check(horizon.t[0], x, lam)
        if not math.isnan(margin):
            control.predicted_margin.append(margin)

    def complete(self, records: list[Record]) -> list[Record]:
        """``records`` of a ``plans_unchecked`` batch (in log order), each Control without a margin
        given its plan's (from the HorizonSolution of its k that follows it), re-encoded."""
        done = list(records)
        waiting: tuple[int, Message] | None = None  # a Control without a margin and its index
        for i, record in enumerate(records):
            if record.message_type == "Control":
                control = messages.decode("Control", record.payload)
                waiting = None if len(control.predicted_margin) else (i, control)
            elif record.message_type == "HorizonSolution" and waiting is not None:
                j, control = waiting
                horizon = messages.decode("HorizonSolution", record.payload)
                if horizon.k == control.k:
                    self.give_margin(control, horizon)
                    done[j] = done[j]._replace(payload=control.SerializeToString())
                waiting = None
        return done
