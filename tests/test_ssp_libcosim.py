"""The shipped systems and a feedthrough chain, run by OSP libcosim (libcosimpy) and by our master:
same FMUs, same step, same prescribed inputs, Jacobi; the outputs agree within 1e-9."""
from __future__ import annotations

import numpy as np
import pytest
from ssp_systems import archive, component, connection, ssd

import cosim
from cosim.system import build_system
from cosim.system.reference import run_libcosim, run_master

pytestmark = pytest.mark.unit

STEP_NS = 1_000_000
STEPS = 2000
T = np.arange(STEPS) * STEP_NS / 1e9


@pytest.mark.parametrize("name, inputs, outputs", [
    ("lv_split", {("prey", "u1"): 0.05 * np.sin(2 * np.pi * T / 5.0), ("predator", "u2"): -0.03 * np.cos(2 * np.pi * T / 3.0)},
     [("prey", "x1"), ("predator", "x2")]),
    ("motor_load_sensor", {("motor", "V"): 6.0 + 2.0 * np.sin(2 * np.pi * T)},
     [("motor", "i"), ("motor", "tau"), ("load", "omega"), ("sensor", "y")]),
])
def test_a_shipped_system_steps_as_under_libcosim(name, inputs, outputs):
    ssp = build_system(name)
    ours, theirs = run_master(ssp, STEP_NS, inputs, outputs), run_libcosim(ssp, STEP_NS, inputs, outputs)
    # libcosim initializes inside its first step, so its outputs start after it
    assert np.max(np.abs(ours.outputs[1:] - theirs.outputs[1:])) < 1e-9
    assert np.ptp(ours.outputs[1:], axis=0).min() > 0.1  # the outputs moved: the comparison compared something


def test_a_chain_that_feeds_through_starts_and_steps_as_under_libcosim(tmp_path):
    """gain -> (x3 + 1) -> gain -> lag: the outputs at t0 follow the connections, as libcosim's initialization passes them."""
    ssp = archive(tmp_path / "chain.ssp", ssd(
        component("g1", "gain", u="input", y="output") + component("g2", "gain", u="input", y="output")
        + component("s", "lag_sensor", u="input", y="output"),
        connection("g1", "y", "g2", "u", '<ssc:LinearTransformation factor="3" offset="1"/>') + connection("g2", "y", "s", "u"),
    ), ("gain", "lag_sensor"))
    u = np.arange(1.0, 7.0)
    outputs = [("g1", "y"), ("g2", "y"), ("s", "y")]
    ours, theirs = run_master(ssp, STEP_NS, {("g1", "u"): u}, outputs), run_libcosim(ssp, STEP_NS, {("g1", "u"): u}, outputs)
    np.testing.assert_allclose(ours.outputs[1:], theirs.outputs[1:], rtol=0, atol=1e-12)
    # written out: y1 = 2 u_k after step k; y2 = 2 (3 y1 + 1) with y1 of the step before (Jacobi), 2 at t0
    np.testing.assert_array_equal(ours.outputs[:, 0], np.r_[0.0, 2 * u])
    np.testing.assert_array_equal(ours.outputs[:, 1], np.r_[2.0, 2 * (3 * np.r_[0.0, 2 * u[:-1]] + 1)])


def test_a_closed_loop_logs_every_component_output_as_libcosim_steps_the_system_under_the_logged_controls():
    """The shipped three-FMU scenario in process (Jacobi, libcosim's algorithm): its states and its
    one output behind no state (``motor.tau``, logged as a signal) equal libcosim's run of the same
    system fed the logged voltages, at every sample."""
    scenario = cosim.load_scenario("motor_load_sensor", {"run.duration": 0.3, "plant.algorithm": "jacobi"})
    run = cosim.simulate(scenario)
    assert run.signal_names == ("motor.tau",)
    per = round(scenario.Ts / scenario.plant.step)
    outputs = [("motor", "i"), ("load", "omega"), ("sensor", "y"), ("motor", "tau")]
    theirs = run_libcosim(build_system("motor_load_sensor"), round(scenario.plant.step * 1e9),
                          {("motor", "V"): np.repeat(run.u[:, 0], per)}, outputs)
    logged = np.hstack([run.x, run.signals])[1:]  # after each sample's Ts
    assert np.max(np.abs(logged - theirs.outputs[per::per])) < 1e-9
    assert np.ptp(run.signals[:, 0]) > 0.1  # the torque moved: the comparison compared something
