"""The unicycle: the plant against the closed-form arc, the controller's derived equations
against differences of its Hamiltonian, and the shipped scenario that drives it past a disk."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller.check import check_field
from controller.derivation import derive
from cosim.scenario import load_scenario
from plants.spec import PlantSpec, open_plant
from plants.unicycle import Unicycle

pytestmark = pytest.mark.unit

SPEC = PlantSpec(kind="python", model="plants.unicycle:Unicycle")


def arc(x0: np.ndarray, v: float, omega: float, t: float) -> np.ndarray:
    """The state after ``t`` [s] at constant speed ``v`` and turn rate ``omega`` (a circle arc of
    radius v / omega; a straight line for omega = 0)."""
    x, y, theta = x0
    if omega == 0.0:
        return np.array([x + v * t * math.cos(theta), y + v * t * math.sin(theta), theta])
    r = v / omega
    return np.array([x + r * (math.sin(theta + omega * t) - math.sin(theta)),
                     y - r * (math.cos(theta + omega * t) - math.cos(theta)), theta + omega * t])


@pytest.mark.parametrize("v, omega", [(0.8, 0.5), (1.0, -1.0), (0.6, 0.0), (0.0, 0.7)])
def test_constant_inputs_follow_the_closed_form_arc(v, omega):
    x0 = np.array([1.0, -2.0, 0.3])
    with open_plant(SPEC) as plant:
        x = [plant.reset(x0)]
        x += [plant.step(np.array([v, omega]), 0.01) for _ in range(300)]
    expected = np.array([arc(x0, v, omega, 0.01 * k) for k in range(301)])
    np.testing.assert_allclose(np.array(x), expected, rtol=0, atol=1e-9)


def test_a_full_turn_comes_back_to_its_start():
    x0 = np.array([0.0, 0.0, 0.0])
    with open_plant(SPEC) as plant:
        plant.reset(x0)
        for _ in range(100):
            x = plant.step(np.array([1.0, 2 * math.pi]), 0.01)  # one revolution in 1 s, radius 1 / 2 pi
    np.testing.assert_allclose(x, [0.0, 0.0, 2 * math.pi], atol=1e-9)


def test_the_controllers_equations_match_differences_of_the_hamiltonian():
    sc = load_scenario("unicycle_obstacle")
    equations = derive(sc.problem)
    for x, lam in (([3.0, 0.5, 0.4], [-20.0, 3.0, 0.2]), ([4.2, -0.3, -1.1], [5.0, -7.0, 1.5])):
        check = check_field(equations, 0.1, np.array(x), np.array(lam))
        assert check.relative_error < 1e-7, check


def test_the_model_is_driftless_and_moves_only_along_its_heading():
    model = Unicycle()
    x = np.array([2.0, 1.0, 0.7])
    assert np.asarray(model.f(x), dtype=float).tolist() == [0.0, 0.0, 0.0]
    g = np.asarray(model.g(x), dtype=float)
    sideways = np.array([-math.sin(0.7), math.cos(0.7), 0.0])
    assert abs(sideways @ g[:, 0]) < 1e-15 and abs(sideways @ g[:, 1]) < 1e-15
