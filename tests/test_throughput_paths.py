"""The one encoding of a sample (cosim.samples), used by the controller node and in-process logs.

An in-process log has the rows a zenoh run's log has (states 0..K, controls and horizons
0..K-1, one end-of-run), and the bytes decode to exactly the controller's and plant's values.
"""
from __future__ import annotations

import numpy as np
import pytest

from controller import make_controller
from cosim.inprocess import closed_loop
from cosim import messages
from cosim.log.reader import read_log
from cosim.log.writer import write_closed_loop
from cosim.scenario import load_scenario
from cosim.service.cpus import node_cpus
from plants.spec import open_plant

pytestmark = pytest.mark.unit

DURATION = 0.05


@pytest.fixture(scope="module")
def loop():
    scenario = load_scenario("paper").with_overrides({"run.duration": DURATION})
    plant = open_plant(scenario.plant, scenario.base_dir)
    return scenario, closed_loop(make_controller(scenario.problem, scenario.solver), plant, scenario.x0,
                              scenario.duration, scenario.Ts)


def test_control_and_horizon_bytes_decode_to_the_result_exactly(loop):
    scenario, result = loop
    k = 17
    step = result.results[k]
    control = messages.decode("Control", messages.control("r1", k, scenario.Ts, step).SerializeToString(), run_id="r1")
    assert (control.k, control.t_ns) == (k, 17_000_000)  # integer ns from k, not k * 0.001
    assert list(control.u) == step.u.tolist() and list(control.x_ref) == step.x_ref.tolist()
    assert list(control.constraint) == step.constraint.tolist()
    assert (control.solve_time_ns, control.iterations, control.status, control.fallback, control.candidate) == (
        step.solve_time_ns, step.iterations, step.status, step.fallback, step.candidate)
    assert (control.residual, control.cost) == (step.residual, step.cost)
    horizon = messages.decode("HorizonSolution", messages.horizon("r1", k, scenario.Ts, step).SerializeToString())
    n1, nx = step.x.shape
    assert (horizon.nx, horizon.nu) == (nx, step.u_hat.shape[1])
    np.testing.assert_array_equal(np.reshape(horizon.x, (n1, nx)), step.x)  # time-major
    np.testing.assert_array_equal(np.reshape(horizon.lam, (n1, nx)), step.lam)
    np.testing.assert_array_equal(np.reshape(horizon.u, step.u_hat.shape), step.u_hat)
    np.testing.assert_array_equal(horizon.t, step.t)


def test_in_process_log_has_the_rows_of_a_zenoh_log(tmp_path, loop):
    scenario, result = loop
    path = tmp_path / "loop.mcap"
    write_closed_loop(path, "inproc", scenario.Ts, result)
    log = read_log(path)
    K = len(result.u)
    topics = {t.split("/", 2)[2]: n for t, n in log.counts.items()}
    assert topics == {"plant/state": K + 1, "controller/control": K, "controller/solution": K, "run/end": 1}
    np.testing.assert_array_equal(log.k, np.arange(K + 1))
    np.testing.assert_array_equal(log.t_ns, np.arange(K + 1) * 1_000_000)
    np.testing.assert_array_equal(log.x, result.x)  # the final state x_K included
    np.testing.assert_array_equal(log.u, result.u)
    assert np.isnan(log.by_row().u[K]).all() and np.isnan(log.by_row().x_ref[K]).all()  # x_K is not controlled
    np.testing.assert_array_equal(log.x_hat[:K], np.array([r.x for r in result.results]))
    assert log.end is not None and log.end.ok and log.end.samples == K


def test_cpu_plan_pins_the_lockstep_pair_apart_from_the_recorder_on_two_cpus():
    pair, recorder = node_cpus("plant", [2, 5]), node_cpus("recorder", [2, 5])
    assert pair == node_cpus("controller", [2, 5]) == {2} and recorder == {5}
    # One CPU, or three and more: nothing is pinned (the nodes then need not share).
    assert all(node_cpus(n, cpus) is None for n in ("plant", "controller", "recorder") for cpus in ([0], [0, 1, 2]))


def test_cpu_plan_in_real_time_gives_the_controller_a_cpu_of_its_own_on_two_cpus():
    assert node_cpus("controller", [2, 5], realtime=True) == {5}
    assert all(node_cpus(n, [2, 5], realtime=True) == {2} for n in ("plant", "recorder", "viewer"))
    assert all(node_cpus(n, [0, 1, 2], realtime=True) is None for n in ("plant", "controller", "recorder"))
