"""Measurement noise, disturbances, outputs and delay (plants.uncertainty), and the scenario's tables for them.

The statistics are tested at level 1e-3 on 1e4 samples; the draws are seeded, so each
case is deterministic (it cannot flake) and the seeds are not picked: several are run.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

import cosim
from cosim.errors import ConfigError
from plants.base import PlantBase
from plants.python_model import PythonModelPlant
from plants.uncertainty import Disturbance, DisturbedModel, Measurement, UncertainPlant, Uncertainty

pytestmark = pytest.mark.unit

LEVEL = 1e-3
SAMPLES = 10_000


class Integrators:
    """``x' = u``, two states: a disturbance on u (or on x') shows as the increment of x over Ts."""

    state_names = ("a", "b")
    input_names = ("ua", "ub")

    def f(self, x):
        return [0.0 * x[0], 0.0 * x[1]]

    def g(self, x):
        return [[1.0, 0.0], [0.0, 1.0]]


class ExactIntegrators(PlantBase):
    """``x' = E u`` integrated exactly (``x + E u dt``): the plant of the statistics tests, fast
    enough for 1e4 samples; ``E`` adds each ``dx:<state>`` input to its state."""

    state_names = Integrators.state_names

    def __init__(self, input_names: tuple[str, ...]) -> None:
        self.input_names = input_names
        rows = {"ua": 0, "ub": 1, "dx:a": 0, "dx:b": 1}
        self._E = np.zeros((2, len(input_names)))
        for j, name in enumerate(input_names):
            self._E[rows[name], j] = 1.0
        self.t = 0.0

    def reset(self, x0, t0=0.0):
        self._x, self.t = np.array(x0, dtype=float), t0
        return self._x.copy()

    def step(self, u, dt):
        self._x = self._x + dt * (self._E @ u)
        self.t += dt
        return self._x.copy()


def open_plant(uncertainty: Uncertainty, Ts: float = 0.01, exact: bool = True) -> UncertainPlant:
    states = tuple(dict.fromkeys(d.state for d in uncertainty.disturbances if d.state is not None))
    model = DisturbedModel(Integrators(), states) if states else Integrators()
    plant = ExactIntegrators(model.input_names) if exact else PythonModelPlant(model)
    return UncertainPlant(plant, uncertainty, Ts, input_names=Integrators.input_names)


def run(uncertainty: Uncertainty, samples: int, Ts: float = 0.01, u=(0.0, 0.0), x0=(1.0, -2.0), exact: bool = True):
    """True states (samples+1, 2) and measurements (samples+1, ny) with ``u`` held throughout."""
    with open_plant(uncertainty, Ts, exact) as plant:
        x = [plant.reset(np.array(x0))]
        y = [plant.measurement]
        for _ in range(samples):
            x.append(plant.step(np.array(u), Ts))
            y.append(plant.measurement)
    return np.array(x), np.array(y)


def assert_normal(samples: np.ndarray, std: float) -> None:
    """Mean (normal) and variance (chi-squared, two-sided) of ``samples`` fit N(0, std^2) at LEVEL."""
    n = samples.size
    z = samples.mean() / (std / math.sqrt(n))
    assert abs(z) < stats.norm.ppf(1 - LEVEL / 2), z
    chi2 = (n - 1) * samples.var(ddof=1) / std**2
    p = stats.chi2.cdf(chi2, n - 1)
    assert LEVEL / 2 < p < 1 - LEVEL / 2, p


@pytest.mark.parametrize("seed", [0, 3, 12345])
def test_measurement_noise_has_the_given_std_per_output(seed):
    x, y = run(Uncertainty(std=(0.5, 2.0), seed=seed), SAMPLES - 1)
    v = y - x
    for i, std in enumerate((0.5, 2.0)):
        assert_normal(v[:, i], std)
    assert abs(np.corrcoef(v.T)[0, 1]) < stats.norm.ppf(1 - LEVEL / 2) / math.sqrt(SAMPLES)  # independent outputs


@pytest.mark.parametrize("target", ["ua", "dx:b"])
@pytest.mark.parametrize("seed", [1, 7])
def test_a_white_disturbance_is_held_per_sample_with_the_given_std(target, seed):
    Ts = 0.01
    x, _ = run(Uncertainty(seed=seed, disturbances=(Disturbance(target, "white", 3.0),)), SAMPLES, Ts)
    column = 0 if target == "ua" else 1
    w = np.diff(x[:, column]) / Ts  # x' = w held over [t_k, t_k + Ts): x_{k+1} - x_k = Ts w_k
    assert_normal(w, 3.0)
    assert np.all(np.diff(x[:, 1 - column]) == 0.0)


def test_a_disturbance_on_a_derivative_enters_a_python_models_integration():
    Ts = 0.01
    d = Disturbance("dx:b", "white", 3.0, seed=4)
    exact, _ = run(Uncertainty(disturbances=(d,)), 200, Ts, u=(0.5, 0.0))
    integrated, _ = run(Uncertainty(disturbances=(d,)), 200, Ts, u=(0.5, 0.0), exact=False)
    np.testing.assert_allclose(integrated, exact, rtol=0, atol=1e-9)


def test_a_step_arrives_at_the_named_sample_exactly():
    # at / Ts = 0.3 / 0.1 = 2.9999999999999996 in floating point: the step is at sample 3.
    Ts = 0.1
    x, _ = run(Uncertainty(disturbances=(Disturbance("ub", "step", 2.0, at=0.3),)), 8, Ts)
    increments = np.diff(x[:, 1]) / Ts
    np.testing.assert_allclose(increments, [0, 0, 0, 2, 2, 2, 2, 2], atol=1e-9)
    assert np.all(increments[:3] == 0.0)


def test_constant_and_sine_disturbances_add_their_values_to_the_input():
    Ts = 0.01
    sine = Disturbance("ua", "sine", 1.5, frequency=2.0, phase=0.3)
    x, _ = run(Uncertainty(disturbances=(sine, Disturbance("ua", "constant", 0.25))), 50, Ts, u=(1.0, 0.0))
    t = Ts * np.arange(50)
    np.testing.assert_allclose(np.diff(x[:, 0]) / Ts, 1.0 + 0.25 + 1.5 * np.sin(2 * np.pi * 2.0 * t + 0.3), atol=1e-8)


@pytest.mark.parametrize("delay", [1, 3])
def test_a_delay_of_d_samples_shifts_what_the_controller_receives_by_exactly_d(delay):
    base = Uncertainty(std=(0.1, 0.1), seed=5)
    _, y0 = run(base, 40, u=(1.0, -1.0))
    _, yd = run(Uncertainty(std=(0.1, 0.1), seed=5, measurement=Measurement(delay=delay)), 40, u=(1.0, -1.0))
    assert np.array_equal(yd[delay:], y0[:-delay])
    assert np.array_equal(yd[:delay], np.repeat(y0[:1], delay, axis=0))  # y_0 until the first arrives


def test_outputs_select_and_combine_states():
    m = Measurement(outputs=("b", "a + 2*b"), functions=(lambda x: x[1], lambda x: x[0] + 2 * x[1]))
    x, y = run(Uncertainty(measurement=m), 5, u=(1.0, 0.5))
    np.testing.assert_array_equal(y, np.column_stack([x[:, 1], x[:, 0] + 2 * x[:, 1]]))


def test_the_same_seed_twice_is_identical_and_another_seed_differs():
    u = lambda seed: Uncertainty(std=(0.5, 0.5), seed=seed, disturbances=(Disturbance("dx:a", "white", 1.0),))  # noqa: E731
    first, second, other = (run(u(s), 200) for s in (3, 3, 4))
    assert np.array_equal(first[0], second[0]) and np.array_equal(first[1], second[1])
    assert not np.array_equal(first[1], other[1]) and not np.array_equal(first[0], other[0])


def test_adding_a_disturbance_leaves_the_noise_draws_as_they_were():
    x1, y1 = run(Uncertainty(std=(0.5, 0.5), seed=9), 100)
    x2, y2 = run(Uncertainty(std=(0.5, 0.5), seed=9, disturbances=(Disturbance("ua", "white", 1.0),)), 100)
    assert not np.array_equal(x1, x2)
    np.testing.assert_allclose(y1 - x1, y2 - x2, rtol=0, atol=1e-12)  # the same draws; (x + v) - x rounds


def test_reset_restarts_every_stream():
    u = Uncertainty(std=(0.5, 0.5), seed=2, disturbances=(Disturbance("ub", "white", 1.0),))
    with open_plant(u) as plant:
        runs = []
        for _ in range(2):
            plant.reset(np.array([0.0, 0.0]))
            runs.append([plant.measurement] + [(plant.step(np.zeros(2), 0.01), plant.measurement)[1] for _ in range(20)])
    assert np.array_equal(np.array(runs[0]), np.array(runs[1]))


# --- the scenario's tables -----------------------------------------------------------------

EKF = {"kind": "ekf", "Qw": [1e-2, 1e-2], "Rv": [0.25], "x0": [45, 45], "P0": [100, 100]}
PREDATOR = {"plant.measurement": {"outputs": ["predator"]}, "controller.estimator": EKF}


@pytest.mark.parametrize("overrides, message", [
    ({"controller.estimator": {**EKF, "Qw": [[1, 2], [2, 1]]}, "plant.measurement": {"outputs": ["predator"]}},
     "[controller.estimator] Qw must be positive semidefinite (no negative eigenvalue); its smallest eigenvalue is -1"),
    ({**PREDATOR, "controller.estimator": {**EKF, "Rv": [0.0]}},
     "[controller.estimator] Rv must be positive definite (every eigenvalue > 0); its smallest eigenvalue is 0"),
    ({**PREDATOR, "controller.estimator": {**EKF, "P0": [[1, 0.5], [0.4, 1]]}}, "[controller.estimator] P0 must be symmetric"),
    ({**PREDATOR, "controller.estimator": {**EKF, "Rv": [1, 1]}},
     "[controller.estimator] Rv must have shape (1,) (the diagonal, one per predator) or (1, 1), got 2 entries"),
    ({**PREDATOR, "controller.estimator": {"kind": "ekf", "Rv": [1]}}, "[controller.estimator] kind = 'ekf' needs Qw, P0"),
    ({**PREDATOR, "plant.measurement": {"outputs": ["wolf"]}}, "[plant.measurement] outputs[0]: unknown name 'wolf'"),
    ({"plant.measurement": {"outputs": ["predator"]}},
     "[plant.measurement] outputs = ['predator'] is not the state ['prey', 'predator']: without an estimator"),
    ({"plant.disturbance": [{"target": "u_wolf", "shape": "step", "value": 1.0}]},
     "[[plant.disturbance]] number 1: target 'u_wolf' is not an input; use one of ('u_prey', 'u_predator') or 'dx:<state>'"),
    ({"plant.disturbance": [{"target": "dx:wolf", "shape": "step", "value": 1.0}]},
     "[[plant.disturbance]] number 1: target 'dx:wolf': 'wolf' is not a state; the states are ('prey', 'predator')"),
    ({"plant": "fmu:builtin:lotka_volterra", "plant.disturbance": [{"target": "dx:prey", "shape": "sine", "value": 1.0}]},
     "[[plant.disturbance]] number 1: target 'dx:prey': an FMU plant takes disturbances on its inputs only"),
    ({"plant.disturbance": [{"target": "u_prey", "shape": "steep", "value": 1.0}]},
     "[[plant.disturbance]] number 1 shape = 'steep' must be one of ('constant', 'step', 'sine', 'white'); did you mean 'step'?"),
    ({"plant.measurement": {"delay": -1}}, "[plant.measurement] delay must be an integer number of samples >= 0, got int -1"),
    ({"plant.measurement": {"delay": 1.5}}, "[plant.measurement] delay must be an integer number of samples >= 0, got float 1.5"),
    ({"plant.noise": {"std": [0.5, 0.5, 0.5]}},
     "[plant.noise] std has 3 entries; it needs one per measured output ('prey', 'predator') (2)"),
    ({**PREDATOR, "plant.noise": {"std": [0.5, 0.5]}},
     "[plant.noise] std has 2 entries; it needs one per measured output ('predator',) (1)"),
    ({"plant.noise": {"std": [0.5, -0.5]}}, "[plant.noise] std must be finite numbers >= 0, got [0.5, -0.5]"),
    ({"plant.noise": {"std": [0.5, 0.5], "sed": 3}}, "unknown key 'sed' in [plant.noise]; did you mean 'seed'?"),
])
def test_each_bad_input_is_refused_with_one_clear_message(overrides, message):
    with pytest.raises(ConfigError) as info:
        cosim.load_scenario("paper", overrides=overrides)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_a_plant_table_with_only_params_is_the_controllers_model_with_its_own_parameters(tmp_path):
    text = cosim.load_scenario("paper").source_text
    start, end = text.index("[plant]"), text.index("[controller]")
    mismatch = text[:start] + "[plant]\nparams = { alpha = 0.2625, beta = 0.25, gamma = 0.008, delta = 0.008 }\n\n" + text[end:]
    path = tmp_path / "mismatch.toml"
    path.write_text(mismatch)
    sc = cosim.load_scenario(path)
    assert sc.plant.kind == "python" and sc.plant.model == sc.controller_model.ref
    assert sc.plant.params["alpha"] == 0.2625 and sc.controller_model.params["alpha"] == 0.25
    again = cosim.load_scenario(path, overrides={})
    assert again.resolved() == sc.resolved()


def test_the_resolved_scenario_reads_back_with_its_uncertainty_and_estimator():
    sc = cosim.load_scenario("paper", overrides={
        **PREDATOR, "plant.noise": {"std": [0.5], "seed": 3}, "plant.measurement": {"outputs": ["predator"], "delay": 2},
        "plant.disturbance": [{"target": "u_prey", "shape": "step", "value": 0.1, "at": 1.0}],
    })
    from cosim.scenario.load import scenario_from_mapping

    back = scenario_from_mapping(sc.resolved(), name=sc.name, base_dir=sc.base_dir)
    assert back.resolved() == sc.resolved()
    assert back.uncertainty.std == (0.5,) and back.uncertainty.measurement.delay == 2
    assert back.estimator is not None and np.array_equal(back.estimator.P0, np.diag([100.0, 100.0]))


@pytest.mark.parametrize("name", ["noise_seeds", "noise_seeds_no_ekf", "noise_seeds_predator", "noise_seeds_keepout"])
def test_the_noise_seed_sweeps_name_a_shipped_scenario_and_keys_it_takes(name):
    import tomllib
    from pathlib import Path

    sweep = tomllib.loads((Path(__file__).resolve().parents[1] / "sweeps" / f"{name}.toml").read_text())
    seeds = sweep["grid"]["plant.noise.seed"]
    assert seeds == list(range(100))
    sc = cosim.load_scenario(sweep["scenario"], overrides={"plant.noise.seed": seeds[-1]})
    assert sc.uncertainty.seed == 99 and sc.uncertainty.std


def test_a_plant_swap_keeps_the_noise_disturbances_and_measurement():
    sc = cosim.load_scenario("paper_predator_ekf", overrides={"plant": "fmu:builtin:lotka_volterra"})
    assert sc.plant.kind == "fmu"
    assert (sc.uncertainty.std, sc.uncertainty.seed, sc.output_names) == ((0.5,), 3, ("predator",))
    assert sc.estimator is not None
