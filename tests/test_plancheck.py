"""The plan check made by the log's readers: the margins the controller would have logged, bit for bit.

A controller node that records leaves the fine-grid check of its plans to the recorder
(:mod:`cosim.service.plancheck`). Here one controller solves as the node does, and a second
instance, as the recorder builds it, completes the records: the bytes must be those the
controller writes when it checks its own plans (``closed_loop.check_plan``, the in-process log).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller import make_controller
from cosim import jsonable, messages
from cosim.execution.closed_loop import check_plan
from cosim.messages import Record
from cosim.scenario import load_scenario
from cosim.service.plancheck import PlanChecker
from plants.spec import open_plant

pytestmark = pytest.mark.unit

RUN = "plancheck"


def _control(t_ns: int, k: int, Ts: float, result) -> Record:
    """Control ``k``'s record, stamped with wall time 0: two encodings of one result compare."""
    control = messages.control(RUN, k, Ts, result)
    control.wall_time_ns = 0
    return Record("Control", t_ns, control.SerializeToString())


def _samples(name: str, samples: int):
    """``samples`` results of ``name``'s controller on its own plant, each with the sample's time [ns]."""
    scenario = load_scenario(name)
    controller = make_controller(scenario.problem, scenario.solver)
    plant = open_plant(scenario.plant, scenario.base_dir)
    x = plant.reset(scenario.x0)
    for k in range(samples):
        t_ns = messages.sample_time_ns(k, scenario.Ts)
        result = controller.step(t_ns * 1e-9, x)
        yield scenario, controller, t_ns, result
        x = plant.step(result.u, scenario.Ts)


@pytest.mark.parametrize("name", ["paper_keepout", "unicycle_obstacle", "paper"])
def test_the_recorder_gives_each_control_the_margin_the_controller_would_have_logged(name):
    checked, left, checker = [], [], None
    for scenario, controller, t_ns, result in _samples(name, 300):
        checker = checker or PlanChecker.of(scenario)
        k = len(checked) // 2
        horizon = Record("HorizonSolution", t_ns, messages.horizon_bytes(RUN, k, scenario.Ts, result))
        saved, result.predicted_margin = result.predicted_margin, math.nan  # what the node sends: no margin
        left += [_control(t_ns, k, scenario.Ts, result), horizon]
        result.predicted_margin = saved
        check_plan(controller, result)  # what the in-process loop logs
        checked += [_control(t_ns, k, scenario.Ts, result), horizon]
    margins = [messages.decode("Control", r.payload).predicted_margin for r in checked[::2]]
    assert all(len(m) == 1 for m in margins) and len({m[0] for m in margins}) > 250  # a margin each, all different
    assert checker.complete(left) == checked


def test_a_control_whose_plan_is_in_another_batch_keeps_no_margin_and_a_checked_one_is_unchanged():
    (scenario, controller, t_ns, result), = _samples("paper_keepout", 1)
    checker = PlanChecker.of(scenario)
    result.predicted_margin = math.nan
    control = _control(t_ns, 0, scenario.Ts, result)
    horizon = Record("HorizonSolution", t_ns, messages.horizon_bytes(RUN, 0, scenario.Ts, result))
    other = Record("HorizonSolution", t_ns, messages.horizon_bytes(RUN, 1, scenario.Ts, result))
    assert checker.complete([control]) == [control]
    assert checker.complete([control, other]) == [control, other]  # another sample's plan is not its own
    completed = checker.complete([control, horizon])
    margin = messages.decode("Control", completed[0].payload).predicted_margin
    assert len(margin) == 1 and np.isfinite(margin[0])
    assert checker.complete(completed) == completed


def test_the_solve_bvp_controller_leaves_no_check_to_the_log():
    scenario = load_scenario("paper").with_overrides({"controller.solver.method": "solve_bvp"})
    assert PlanChecker.of(scenario) is None


def test_a_viewer_that_cannot_build_the_run_s_controller_says_so_once_and_shows_the_run_without_margins():
    from cosim.log.writer import SCENARIO_RECORD
    from cosim.view.live import _checked, _plan_checker

    said: list[str] = []
    broken = {SCENARIO_RECORD: {"resolved": json.dumps({"plant": {"kind": "fmu", "path": "/nowhere/model.fmu"}})}}
    assert _plan_checker(broken, said.append) is None and _plan_checker({}, said.append) is None
    assert len(said) == 2 and all(line.startswith("viewer: the plans' predicted margins are not shown") for line in said)
    rows = {"Control": {0: messages.Control(k=0)}, "HorizonSolution": {}}
    assert _checked(rows, None) is rows and not len(rows["Control"][0].predicted_margin)
    scenario = load_scenario("paper_keepout")
    resolved = {SCENARIO_RECORD: {"resolved": jsonable.dumps(scenario.resolved(), sort_keys=True)}}
    assert _plan_checker(resolved, said.append) is not None and len(said) == 2
