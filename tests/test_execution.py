"""The master (cosim.execution): Jacobi and Gauss-Seidel against their recurrences written out,
step multiples, linear transformations, observers, and bad systems refused before a step."""
from __future__ import annotations

import time

import numpy as np
import pytest

from cosim.errors import ConfigError
from cosim.execution import Connection, Execution, FixedStep, RealTime

pytestmark = pytest.mark.unit


class Integrator:
    """x' = u held over each step: x(t + dt) = x(t) + dt u, exact."""

    def __init__(self, name: str, x0: float) -> None:
        self.name, self.x0 = name, x0
        self.inputs, self.outputs = {"u": 1}, {"x": 1}
        self.u = np.zeros(1)
        self.log: list[tuple[int, int]] = []

    def initialize(self, t0_ns: int) -> None:
        self.x = np.array([self.x0])

    def set_input(self, port: str, value: np.ndarray) -> None:
        self.u = np.array(value, dtype=float)

    def get_output(self, port: str) -> np.ndarray:
        return self.x

    def do_step(self, t_ns: int, dt_ns: int) -> None:
        self.log.append((t_ns, dt_ns))
        self.x = self.x + dt_ns * 1e-9 * self.u


def oscillator(order: str, multiple: dict[str, int] | None = None, factor: float = -1.0, offset: float = 0.0):
    a, b = Integrator("a", 1.0), Integrator("b", 0.0)
    connections = [Connection(("a", "x"), ("b", "u")), Connection(("b", "x"), ("a", "u"), factor, offset)]
    return Execution([a, b], connections, FixedStep(10_000_000, order, multiple=multiple or {})), a, b


class Trace:
    def __init__(self) -> None:
        self.rows: list[tuple[int, float, float]] = []

    def observe(self, execution: Execution) -> None:
        a, b = execution.components["a"], execution.components["b"]
        self.rows.append((execution.t_ns, float(a.x[0]), float(b.x[0])))


@pytest.mark.parametrize("order", ["jacobi", "gauss-seidel"])
def test_a_coupled_oscillator_follows_its_recurrence(order):
    execution, _, _ = oscillator(order)
    trace = Trace()
    execution.observers.append(trace)
    execution.initialize()
    execution.simulate_until(500_000_000)
    h, x, y, expected = 0.01, 1.0, 0.0, [(0, 1.0, 0.0)]
    for n in range(50):
        if order == "jacobi":
            x, y = x - h * y, y + h * x
        else:  # a steps first, b sees its new output
            x = x - h * y
            y = y + h * x
        expected.append(((n + 1) * 10_000_000, x, y))
    assert [r[0] for r in trace.rows] == [e[0] for e in expected]
    np.testing.assert_allclose([r[1:] for r in trace.rows], [e[1:] for e in expected], rtol=0, atol=1e-15)
    # Gauss-Seidel's map is symplectic (its determinant is 1): the energy stays bounded;
    # Jacobi's grows by (1 + h^2) per step.
    energy = trace.rows[-1][1] ** 2 + trace.rows[-1][2] ** 2
    if order == "jacobi":
        assert energy == pytest.approx((1 + h * h) ** 50, rel=1e-12)
    else:
        assert abs(energy - 1) < 0.02


def test_a_multiple_steps_a_component_less_often_and_holds_its_output():
    execution, a, b = oscillator("gauss-seidel", {"b": 2})
    execution.initialize()
    execution.simulate_until(40_000_000)
    assert a.log == [(t, 10_000_000) for t in range(0, 40_000_000, 10_000_000)]
    assert b.log == [(0, 20_000_000), (20_000_000, 20_000_000)]
    h, x, y = 0.01, 1.0, 0.0
    for n in range(4):
        x = x - h * y
        if n % 2 == 0:
            y = y + 2 * h * x
    assert (a.x[0], b.x[0]) == pytest.approx((x, y), abs=1e-15)


def test_a_linear_transformation_is_applied():
    execution, a, _ = oscillator("jacobi", factor=2.0, offset=0.5)
    execution.initialize()
    execution.step()
    assert a.x[0] == pytest.approx(1.0 + 0.01 * (2.0 * 0.0 + 0.5), abs=1e-15)


@pytest.mark.parametrize("connections, algorithm, message", [
    ([Connection(("a", "x"), ("b", "u")), Connection(("a", "x"), ("b", "u"))], None, "input b.u is connected twice"),
    ([Connection(("a", "y"), ("b", "u"))], None, "'a' has no output 'y'"),
    ([Connection(("a", "x"), ("c", "u"))], None, "no component named 'c'"),
    ([], FixedStep(10, sequence=("a",)), "must name each of"),
    ([], FixedStep(0), "positive number of ns"),
    ([], FixedStep(10, multiple={"b": 0}), "positive integers"),
])
def test_a_bad_system_is_refused_before_it_steps(connections, algorithm, message):
    with pytest.raises(ConfigError, match=message):
        Execution([Integrator("a", 0.0), Integrator("b", 0.0)], connections, algorithm or FixedStep(10))


def test_two_components_of_one_name_are_refused():
    with pytest.raises(ConfigError, match="two components are named 'a'"):
        Execution([Integrator("a", 0.0), Integrator("a", 0.0)], [], FixedStep(10))


def test_real_time_steps_the_fixed_step_recurrence_and_ends_each_step_at_its_tick():
    paced, a, b = oscillator("gauss-seidel")
    collected = []
    algorithm = RealTime(paced.algorithm, spin_ns=0, between=lambda: collected.append(a.x[0]))
    execution = Execution(list(paced.components.values()), paced.connections, algorithm)
    reference, _, _ = oscillator("gauss-seidel")
    execution.initialize()
    reference.initialize()
    execution.step()  # before the clock starts (a remote controller starts it on control 0): no pacing
    reference.step()
    assert algorithm.clock.tick_ns(0) is None
    algorithm.clock.start()
    for k in range(1, 6):
        execution.step()
        reference.step()
        # the step ends at its tick (integer ns from k), never before it
        assert time.perf_counter_ns() >= algorithm.clock.origin_ns + (k + 1) * 10_000_000
    assert np.array_equal(a.x, reference.components["a"].x) and np.array_equal(b.x, reference.components["b"].x)
    assert len(collected) == 6
