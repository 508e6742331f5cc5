"""Systems of FMUs (SSP): what is read, every refusal before a step, the plant's mapping, and the
shipped systems against independent references (the single LV FMU, the Python motor model)."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from ssp_systems import archive, component, connection, connectors, ssd

import cosim
from cosim.errors import ConfigError
from cosim.execution import Connection
from cosim.execution.loops import algebraic_loop
from cosim.system import build_system, open_system_plant, read_system, unpack
from plants.errors import SimulationError
from plants.motor_load_sensor import MotorLoadSensor
from plants.python_model import PythonModelPlant
from plants.spec import PlantSpec, open_plant

pytestmark = pytest.mark.process

LV = {"kind": "fmu", "path": "builtin:lotka_volterra"}


def chain(tmp_path, inner: str = "", before: str = "", types: dict | None = None):
    """system input -> g1 (gain) -> g2 (gain) -> system output, ``inner`` inside the g1 -> g2 connection."""
    return archive(tmp_path / "chain.ssp", ssd(
        component("g1", "gain", types=types, u="input", y="output") + component("g2", "gain", u="input", y="output"),
        connection(None, "u", "g1", "u") + connection("g1", "y", "g2", "u", inner) + connection("g2", "y", None, "y"),
        connectors(u="input", y="output"), before), ("gain",))


def refusal(tmp_path, text: str, fmus=("gain",), files=None, **plant) -> str:
    path = archive(tmp_path / "bad.ssp", text, fmus, files)
    with pytest.raises(ConfigError) as caught:
        with open_system_plant(path, **{"states": {"y": "g.y"}, "inputs": {}, "step": 1e-3, **plant}):
            pass
    message = str(caught.value)
    assert "\n" not in message
    return message


# ---- what is read --------------------------------------------------------------------------


def test_the_shipped_lv_system_reads_components_connections_and_both_kinds_of_parameter_set(tmp_path):
    d = read_system(unpack(build_system("lv_split"), tmp_path), "lv_split.ssp")
    assert list(d.components) == ["prey", "predator"]
    assert d.components["prey"].parameters == {"alpha": 0.25, "beta": 0.25}  # prey.ssv
    assert d.components["predator"].parameters == {"gamma": 0.008, "delta": 0.008}  # inline
    assert {str(c) for c in d.connections} >= {"prey.x1 -> predator.x1", "predator.x2 -> prey.x2", "u_prey -> prey.u1"}
    assert d.components["prey"].feedthrough == {"x1": ()}


def test_a_linear_transformation_and_a_unit_conversion_give_the_values_written_out(tmp_path):
    # Jacobi: y2 after step k = 2 * (3 * y1 + 1), y1 = 2 u of the step before
    with open_system_plant(chain(tmp_path, '<ssc:LinearTransformation factor="3" offset="1"/>'), {"y": "y"}, {"u": "u"},
                           step=1e-3) as plant:
        assert plant.reset(np.array([2.0])).tolist() == [2.0]  # t0: u = 0, y1 = 0, y2 = 2 (3 * 0 + 1)
        with pytest.raises(SimulationError, match="which the FMU computes: the system starts at 2.0, x0 asks 0.0"):
            plant.reset(np.zeros(1))
        assert [plant.step(np.array([u]), 1e-3)[0] for u in (1.0, 5.0, 7.0)] == [2.0, 14.0, 62.0]
    units = ('<ssd:Units><ssc:Unit name="km"><ssc:BaseUnit m="1" factor="1000"/></ssc:Unit>'
             '<ssc:Unit name="degC"><ssc:BaseUnit K="1" offset="273.15"/></ssc:Unit>'
             '<ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit></ssd:Units>')
    text = ssd(component("g1", "gain", u="input", y="output").replace('<ssc:Real/></ssd:Connector></ssd:Connectors>',
                                                                      '<ssc:Real unit="km"/></ssd:Connector></ssd:Connectors>')
               + component("g2", "gain", u="input", y="output").replace('name="u" kind="input"><ssc:Real/>',
                                                                        'name="u" kind="input"><ssc:Real unit="m"/>'),
               connection(None, "u", "g1", "u") + connection("g1", "y", "g2", "u") + connection("g2", "y", None, "y"),
               connectors(u="input", y="output"), units)
    with open_system_plant(archive(tmp_path / "units.ssp", text, ("gain",)), {"y": "y"}, {"u": "u"}, step=1e-3) as plant:
        plant.reset(None)
        plant.step(np.array([1.5]), 1e-3)
        assert plant.step(np.array([0.0]), 1e-3)[0] == 2 * 1000 * (2 * 1.5)  # g1.y = 3 km -> 3000 m


def test_a_system_folder_reads_as_its_archive(tmp_path):
    folder = unpack(build_system("lv_split"), tmp_path / "lv")
    with open_system_plant(folder, step=1e-3) as a, open_system_plant(build_system("lv_split"), step=1e-3) as b:
        for plant in (a, b):
            plant.reset(np.array([40.0, 40.0]))
        assert all(np.array_equal(a.step(np.array([0.01, -0.02]), 1e-3), b.step(np.array([0.01, -0.02]), 1e-3))
                   for _ in range(20))


@pytest.mark.parametrize("fmi_version", ["2.0", "3.0"])
def test_a_system_of_one_fmu_steps_bit_for_bit_as_that_fmu_as_a_plant(tmp_path, fmi_version):
    text = ssd(component("lv", "lotka_volterra", x1="output", x2="output", u1="input", u2="input"),
               "".join(connection(None, f"u{k}", "lv", f"u{k}") + connection("lv", f"x{k}", None, f"x{k}") for k in (1, 2)),
               connectors(u1="input", u2="input", x1="output", x2="output"))
    ssp = archive(tmp_path / "one.ssp", text, ("lotka_volterra",), fmi_version=fmi_version)
    single = PlantSpec(kind="fmu", path="builtin:lotka_volterra", fmi_version=fmi_version, states={"x1": "x1", "x2": "x2"},
                       inputs={"u1": "u1", "u2": "u2"})
    with open_system_plant(ssp, step=1e-3) as system, open_plant(single) as plant:
        assert system.state_names == ("x1", "x2") and system.input_names == ("u1", "u2")
        for side in (system, plant):
            side.reset(np.array([30.0, 45.0]))
        u = np.array([0.02, -0.01])
        # the same calls but for the communication times, k * 1e-3 from integer ns here and summed there
        # (0.5000000000000003 after 500 steps): measured 6e-16 relative at most, 76 % of the values equal
        runs = np.array([(system.step(u, 1e-3), plant.step(u, 1e-3)) for _ in range(500)])
        np.testing.assert_allclose(runs[:, 0], runs[:, 1], rtol=1e-12, atol=0)
        np.testing.assert_allclose(system.step(u, 5e-3), [plant.step(u, 1e-3) for _ in range(5)][-1], rtol=1e-12, atol=0)


def test_a_model_exchange_component_steps_as_that_fmu_as_a_model_exchange_plant(tmp_path):
    """``implementation="ModelExchange"``: the LV FMU (it offers both) integrated here, as the single-FMU
    plant integrates it (dop853, the same loose tolerance); its Co-Simulation solver gives other values."""
    lv = dict(x1="output", x2="output", u1="input", u2="input")
    text = ssd(component("lv", "lotka_volterra", implementation="ModelExchange", **lv),
               "".join(connection(None, f"u{k}", "lv", f"u{k}") + connection("lv", f"x{k}", None, f"x{k}") for k in (1, 2)),
               connectors(u1="input", u2="input", x1="output", x2="output"))
    ssp = archive(tmp_path / "me.ssp", text, ("lotka_volterra",))
    mapping = {"states": {"x1": "x1", "x2": "x2"}, "inputs": {"u1": "u1", "u2": "u2"}}
    me = PlantSpec(kind="fmu", path="builtin:lotka_volterra", interface="me", rtol=1e-6, **mapping)
    cs = PlantSpec(kind="fmu", path="builtin:lotka_volterra", interface="cs", rtol=1e-6, **mapping)
    with open_system_plant(ssp, step=0.1, rtol=1e-6) as system, open_plant(me) as plant, open_plant(cs) as other:
        assert system.description.components["lv"].interface == "me"
        for side in (system, plant, other):
            side.reset(np.array([30.0, 45.0]))
        u = np.array([0.02, -0.01])
        runs = np.array([(system.step(u, 0.1), plant.step(u, 0.1), other.step(u, 0.1)) for _ in range(50)])
    np.testing.assert_allclose(runs[:, 0], runs[:, 1], rtol=1e-12, atol=0)
    assert np.max(np.abs(runs[:, 0] - runs[:, 2]) / np.abs(runs[:, 2])) > 1e-10  # CS would not have passed


# ---- refusals, one line each, before any step ---------------------------------------------


def test_model_exchange_asked_of_an_fmu_without_it_and_an_unknown_implementation_are_refused(tmp_path):
    message = refusal(tmp_path, ssd(component("g", "gain", implementation="ModelExchange", u="input", y="output"), ""),
                      fmus=("gain",))
    assert message.endswith("component 'g' asks for implementation 'ModelExchange', but gain.fmu offers only "
                            'CoSimulation; set implementation="CoSimulation" (or "any") in the SSD'), message
    message = refusal(tmp_path, ssd(component("g", "gain", implementation="ScheduledExecution", u="input", y="output"),
                                    ""), fmus=("gain",))
    assert "asks for implementation 'ScheduledExecution'; supported are any, CoSimulation, ModelExchange" in message


def test_an_fmu_missing_from_the_archive_is_refused(tmp_path):
    message = refusal(tmp_path, ssd(component("g", "gain", u="input", y="output"), ""), fmus=())
    assert "component 'g' names the FMU 'resources/gain.fmu', which is not in the archive" in message


def test_a_connection_to_an_unknown_connector_is_refused(tmp_path):
    text = ssd(component("g", "gain", u="input", y="output") + component("h", "gain", u="input", y="output"),
               connection("g", "y", "h", "v"))
    assert "connection end 'h.v': component 'h' has no connector 'v' (its connectors: u, y)" in refusal(tmp_path, text)


def test_a_connector_that_is_no_variable_of_the_fmu_is_refused(tmp_path):
    text = ssd(component("g", "gain", u="input", y="output", z="output"), "")
    assert "component 'g' has a connector 'z' that is not a variable of gain.fmu" in refusal(tmp_path, text)


def test_a_connector_of_the_wrong_type_is_refused(tmp_path):
    text = ssd(component("g", "gain", types={"y": "Integer"}, u="input", y="output"), "")
    assert "connector g.y is declared Integer but is a Real variable of gain.fmu" in refusal(tmp_path, text)


def test_a_connector_of_the_wrong_causality_is_refused(tmp_path):
    text = ssd(component("g", "gain", u="output", y="output"), "")
    assert "connector g.u is declared 'output' but is an 'input' variable of gain.fmu" in refusal(tmp_path, text)


def test_a_connection_that_starts_at_an_input_is_refused(tmp_path):
    text = ssd(component("g", "gain", u="input", y="output") + component("h", "gain", u="input", y="output"),
               connection("g", "u", "h", "u"))
    assert "connection g.u -> h.u: its start g.u is a input; a connection starts at an output" in refusal(tmp_path, text)


def test_an_input_connected_twice_is_refused(tmp_path):
    text = ssd(component("g", "gain", u="input", y="output") + component("h", "gain", u="input", y="output"),
               connection("g", "y", "h", "u") + connection("h", "y", "h", "u"))
    assert "input h.u is connected twice: from g.y and from h.y" in refusal(tmp_path, text)


def test_an_algebraic_loop_is_refused_for_gauss_seidel_and_stepped_by_jacobi(tmp_path):
    text = ssd(component("g", "gain", u="input", y="output") + component("h", "gain", u="input", y="output"),
               connection("g", "y", "h", "u") + connection("h", "y", "g", "u"))
    message = refusal(tmp_path, text, algorithm="gauss-seidel")
    assert "an algebraic loop that no Gauss-Seidel order breaks: g.u -> g.y -> h.u -> h.y -> g.u" in message
    with open_system_plant(tmp_path / "bad.ssp", {"y": "g.y"}, {}, step=1e-3, algorithm="jacobi") as plant:
        plant.reset(None)
        # Jacobi: each gain sees the other's output of the step before; the start is 0, so stays 0
        assert plant.step(np.zeros(0), 3e-3).tolist() == [0.0]


def test_a_loop_through_a_component_with_a_state_is_no_algebraic_loop():
    connections = [Connection(("g", "y"), ("s", "u")), Connection(("s", "y"), ("g", "u"))]
    assert algebraic_loop({"g": {"y": ("u",)}, "s": {"y": ()}}, connections) is None
    assert algebraic_loop({"g": {"y": ("u",)}, "s": {"y": ("u",)}}, connections) == ["g.u", "g.y", "s.u", "s.y", "g.u"]


def test_a_step_that_does_not_divide_ts_is_refused_by_the_scenario():
    with pytest.raises(ConfigError, match=r"the system's step 0.0003 s does not divide Ts = 0.001 s"):
        cosim.load_scenario("paper", {"plant": {"kind": "ssp", "path": "builtin:lv_split", "step": 3e-4}})


def test_a_controller_name_the_system_does_not_have_is_refused_listing_what_it_has(tmp_path):
    with pytest.raises(ConfigError, match=r"state 'prey' maps to 'hare', which is not a system output or "
                                          r"component.variable; readable: prey, predator, prey.x1, predator.x2"):
        open_system_plant(build_system("lv_split"), {"prey": "hare"}, {}, step=1e-3)


# ---- the shipped systems against independent references -----------------------------------


def _closed_loop(plant: dict, duration: float = 2.0):
    return cosim.simulate(cosim.load_scenario("paper", {"plant": plant, "run.duration": duration}))


def test_the_split_lv_closed_loop_equals_the_single_fmu_within_a_coupling_error_of_order_the_step():
    """Measured over 2 s (Jacobi): max |x - x_single| = 3.65e-2 at step Ts, 9.14e-3 at Ts/4: O(step)."""
    single = _closed_loop(LV)
    errors = [np.max(np.abs(_closed_loop({"kind": "ssp", "path": "builtin:lv_split", "step": 1e-3 / n}).x - single.x))
              for n in (1, 4)]
    assert errors[0] < 0.05
    assert 3.5 < errors[0] / errors[1] < 4.5


def test_gauss_seidel_couples_the_split_lv_too():
    single = _closed_loop(LV, 0.5)
    split = _closed_loop({"kind": "ssp", "path": "builtin:lv_split", "step": 1e-4, "algorithm": "gauss-seidel"}, 0.5)
    assert np.max(np.abs(split.x - single.x)) < 5e-3
    plant = split.scenario_resolved["plant"]
    assert (plant["kind"], plant["path"], plant["step"], plant["algorithm"]) == ("ssp", "builtin:lv_split", 1e-4,
                                                                                 "gauss-seidel")
    assert (plant["states"], plant["inputs"]) == ({"prey": "prey", "predator": "predator"},
                                                  {"u_prey": "u_prey", "u_predator": "u_predator"})


def test_the_three_fmu_system_follows_its_python_model_within_the_coupling_error():
    """Prescribed voltage: motor + load + sensor FMUs vs the same equations in one Python model (scipy, rtol 1e-10)."""
    t = np.arange(500) * 1e-2
    voltage = 6.0 + 2.0 * np.sin(2 * np.pi * t)
    ends = {}
    with PythonModelPlant(MotorLoadSensor(), rtol=1e-10, atol=1e-12) as model:
        model.reset(np.zeros(3))
        ends["model"] = np.array([model.step(np.array([v]), 1e-2) for v in voltage])
    for n in (10, 40):
        with open_system_plant(build_system("motor_load_sensor"), step=1e-2 / n, algorithm="gauss-seidel") as plant:
            assert (plant.state_names, plant.input_names) == (("current", "speed", "measured"), ("voltage",))
            plant.reset(np.zeros(3))
            ends[n] = np.array([plant.step(np.array([v]), 1e-2) for v in voltage])
    errors = [np.max(np.abs(ends[n] - ends["model"])) for n in (10, 40)]
    assert errors[0] < 0.05 * np.max(np.abs(ends["model"]))
    assert 3.0 < errors[0] / errors[1] < 5.0


def test_the_shipped_three_fmu_scenario_reaches_its_reference_in_process():
    result = cosim.simulate(cosim.load_scenario("motor_load_sensor"))
    assert result.metrics.samples == 200 and result.metrics.fallbacks == 0
    assert abs(result.x[-1, 1] - 30.0) < 0.05 and result.metrics.at_reference


def test_a_reset_restarts_the_system_bit_for_bit():
    with open_system_plant(build_system("motor_load_sensor"), step=1e-3) as plant:
        runs = []
        for _ in range(2):
            plant.reset(np.array([0.5, 1.0, 0.0]))
            runs.append(np.array([plant.step(np.array([4.0]), 1e-2) for _ in range(30)]))
        assert np.array_equal(*runs) and plant.t == pytest.approx(0.3)


def test_the_three_fmu_scenario_runs_over_zenoh_bit_for_bit_as_in_process(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the log goes to ./logs
    scenario = cosim.load_scenario("motor_load_sensor", {"run.duration": 0.3})
    summary = cosim.run(scenario)
    log, res = cosim.read_log(summary.log), cosim.simulate(scenario)
    assert summary.ok and summary.samples == 30
    assert np.array_equal(log.x, res.x) and np.array_equal(log.u, res.u)
    assert log.signal_names == res.signal_names == ("motor.tau",) and np.array_equal(log.signals, res.signals)
    assert log.scenario_resolved["plant"]["kind"] == "ssp"


def test_the_readmes_plant_table_is_the_shipped_three_fmu_plant():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    table = tomllib.loads(re.search(r"## A plant made of several FMUs.*?```toml\n(.*?)```", readme, re.S).group(1))["plant"]
    scenario = cosim.load_scenario("motor_load_sensor", {"plant": table, "run.duration": 0.1})
    assert scenario.plant == cosim.load_scenario("motor_load_sensor").plant
    assert cosim.simulate(scenario).metrics.samples == 10


def test_a_system_plant_takes_the_scenarios_measurement_noise_and_refuses_a_state_disturbance():
    plant = {"kind": "ssp", "path": "builtin:lv_split", "noise": {"std": [0.5, 0.5], "seed": 3}}
    result = _closed_loop(plant, 0.05)
    noise = result.y - result.x
    assert 0.3 < np.std(noise) < 0.7  # measured with the noise asked for, the state itself clean
    disturbed = {**plant, "disturbance": [{"target": "dx:prey", "shape": "step", "value": 1.0}]}
    with pytest.raises(ConfigError, match=r"takes disturbances on its inputs only \('u_prey', 'u_predator'\)"):
        _closed_loop(disturbed, 0.05)


def test_a_plant_without_components_logs_no_signals_and_a_system_of_states_only_none_either():
    assert cosim.load_scenario("paper").signal_names == ()
    split = {"plant": {"kind": "ssp", "path": "builtin:lv_split"}}
    assert cosim.load_scenario("paper", split).signal_names == ()  # prey.x1 and predator.x2 are both states
    run = _closed_loop(split["plant"], 0.05)
    assert run.signals.shape == (run.samples, 0) and run.signal_names == ()
