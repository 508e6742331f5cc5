"""Safe expressions: values on floats and arrays, CasADi values and Jacobians, and refusals."""
from __future__ import annotations

import math
import pickle

import casadi as ca
import numpy as np
import pytest

from cosim.errors import ConfigError
from cosim.scenario.expressions import (
    FUNCTIONS,
    compile_expression,
    state_expression,
    state_variables,
    time_vector,
)

pytestmark = pytest.mark.unit

NAMES = ("prey", "predator")

# (text, the same written as a Python lambda of (x1, x2)) covering every function and operator
CASES = [
    ("5 - sqrt((x1 - 100)^2 + (x2 - 51.5)^2)", lambda a, b: 5 - math.sqrt((a - 100) ** 2 + (b - 51.5) ** 2)),
    ("prey*(0.25 - 0.25*predator)", lambda a, b: a * (0.25 - 0.25 * b)),
    ("-x1^2 + 2^3^0.5 / x2", lambda a, b: -(a**2) + 2 ** (3**0.5) / b),
    ("sin(x1)*cos(x2) + tan(x1/7)", lambda a, b: math.sin(a) * math.cos(b) + math.tan(a / 7)),
    ("exp(-x1/50) + log(x2) + tanh(x1 - x2)", lambda a, b: math.exp(-a / 50) + math.log(b) + math.tanh(a - b)),
    ("abs(x1 - 2*x2) + atan2(x2, -x1) + hypot(x1, x2)", lambda a, b: abs(a - 2 * b) + math.atan2(b, -a) + math.hypot(a, b)),
    ("max(x1, x2, 30) - min(x1, 2*x2) + pi*e", lambda a, b: max(a, b, 30) - min(a, 2 * b) + math.pi * math.e),
    ("+x1 ** 2 - -x2", lambda a, b: a**2 + b),
]
POINTS = [(40.0, 40.0), (103.2, 55.1), (12.5, 77.0)]


@pytest.mark.parametrize("text, reference", CASES)
def test_float_values_equal_python_math(text, reference):
    c = state_expression(text, NAMES)
    for a, b in POINTS:
        assert c(np.array([a, b])) == pytest.approx(reference(a, b), rel=1e-14, abs=1e-14)


def test_every_function_is_covered_by_the_cases():
    used = {f for f in FUNCTIONS for text, _ in CASES if f"{f}(" in text}
    assert used == set(FUNCTIONS)


def test_caret_is_power_with_power_precedence():
    f = compile_expression("x^2 + 1", ["x"])
    assert f(3.0) == 10.0  # Python's '^' (xor) would bind looser than '+': 3 ^ 3 = 0
    assert compile_expression("-x^2", ["x"])(3.0) == -9.0
    assert compile_expression("2^3^2", ["x"])(0.0) == 512.0  # right-associative


@pytest.mark.parametrize("text, reference", CASES)
def test_arrays_evaluate_element_wise(text, reference):
    c = state_expression(text, NAMES)
    x = np.array(POINTS).T  # (nx, K)
    np.testing.assert_allclose(c(x), [reference(a, b) for a, b in POINTS], rtol=1e-14)


def test_constant_component_broadcasts_over_time_arrays():
    r = time_vector(["10*cos(t) + 100", "3"])
    t = np.linspace(0, 6, 7)
    xr = r(t)
    np.testing.assert_allclose(xr[0], 10 * np.cos(t) + 100, rtol=1e-15)
    np.testing.assert_array_equal(xr[1], np.full(7, 3.0))


@pytest.mark.parametrize("text, reference", CASES)
def test_casadi_value_and_jacobian_match_floats_and_finite_differences(text, reference):
    c = state_expression(text, NAMES)
    x = ca.SX.sym("x", 2)
    expr = c(x)
    fn = ca.Function("c", [x], [expr, ca.jacobian(expr, x)])
    for point in POINTS:
        value, jac = (np.array(v).ravel() for v in fn(np.array(point)))
        assert value[0] == pytest.approx(reference(*point), rel=1e-13, abs=1e-13)
        h = 1e-6
        fd = [
            (reference(*(np.add(point, h * e))) - reference(*(np.subtract(point, h * e)))) / (2 * h)
            for e in np.eye(2)
        ]
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-7)


def test_time_reference_differentiates_in_casadi():
    r = time_vector(["10*cos(t) + 100", "10*sin(t) + 50"])
    t = ca.SX.sym("t")
    xr = ca.vertcat(*r(t))
    fn = ca.Function("r", [t], [xr, ca.jacobian(xr, t)])
    value, rate = (np.array(v).ravel() for v in fn(0.7))
    np.testing.assert_allclose(value, [10 * np.cos(0.7) + 100, 10 * np.sin(0.7) + 50], rtol=1e-15)
    np.testing.assert_allclose(rate, [-10 * np.sin(0.7), 10 * np.cos(0.7)], rtol=1e-14)


def test_state_names_and_one_based_aliases_are_the_same_state():
    by_name = state_expression("prey - 2*predator", NAMES)
    by_index = state_expression("x1 - 2*x2", NAMES)
    mixed = state_expression("prey - 2*x2", NAMES)
    x = np.array([7.0, 3.0])
    assert by_name(x) == by_index(x) == mixed(x) == 1.0
    assert state_variables(NAMES) == {"prey": 0, "predator": 1, "x1": 0, "x2": 1}


def test_pickle_round_trip_rebuilds_the_same_function():
    c = state_expression(CASES[0][0], NAMES)
    back = pickle.loads(pickle.dumps(c))
    assert back.text == c.text
    assert back(np.array([103.0, 52.0])) == c(np.array([103.0, 52.0]))


def _error(text, variables=NAMES, **kw):
    with pytest.raises(ConfigError) as info:
        compile_expression(text, state_variables(variables) if variables is NAMES else variables, **kw)
    return str(info.value)


def test_unknown_name_names_text_column_and_suggests():
    message = _error("pery + 1", context="[controller] x_ref[0]")
    assert message.startswith("[controller] x_ref[0]: unknown name 'pery'")
    assert "'pery + 1' at column 1" in message
    assert "did you mean 'prey'?" in message
    message = _error("2*x1 + x3")
    assert "unknown name 'x3'" in message and "at column 8" in message and "'x1'" in message


def test_column_counts_characters_of_the_text_as_written():
    # '^' becomes '**' internally and 'é' is two UTF-8 bytes: neither shifts the column
    message = _error("x1^2 + é")
    assert "unknown name 'é'" in message and "at column 8" in message


@pytest.mark.parametrize(
    "text, words",
    [
        ("x1.real", "attribute access"),
        ("().__class__", "attribute access"),
        ("lambda: 1", "lambda"),
        ("__import__('os')", "unknown function '__import__'"),
        ("x1[0]", "indexing"),
        ("x1 < x2", "comparison"),
        ("x1 if x2 else 1", "'if ... else'"),
        ("x1 and x2", "'and'/'or'"),
        ("max(x1, key=x2)", "keyword or starred"),
        ("'text'", "'text' is not a number"),
        ("True", "True is not a number"),
        ("1j", "1j is not a number"),
        ("x1 // 2", "'//'"),
        ("x1 % 2", "'%'"),
        ("[x1, x2]", "a list"),
        ("(x1, x2)", "a tuple"),
        ("sin", "'sin' is a function"),
        ("x1(2)", "unknown function 'x1'"),
        ("sinn(x1)", "did you mean 'sin'?"),
        ("sin(x1, x2)", "sin() takes 1 argument, got 2"),
        ("atan2(x1)", "atan2() takes 2 arguments, got 1"),
        ("min()", "min() takes one or more arguments"),
    ],
)
def test_forbidden_constructs_are_refused_by_name(text, words):
    message = _error(text)
    assert words in message
    assert repr(text) in message


def test_import_statement_is_bad_syntax():
    message = _error("import os")
    assert "bad syntax in 'import os'" in message


@pytest.mark.parametrize("text, column", [("x1 + * 2", 6), ("  x1 + * 2", 8), ("x1^^2", 4), ("(x1 + 2", None)])
def test_bad_syntax_gives_the_column(text, column):
    message = _error(text)
    assert f"bad syntax in {text!r}" in message
    if column is not None:
        assert f"at column {column}" in message


def test_empty_and_non_string_expressions_are_refused():
    assert "empty" in _error("   ")
    assert "must be a string" in _error(3.0)


def test_huge_powers_and_deep_nesting_do_not_hang():
    # integer constants become floats, so this overflows at once instead of computing for ever
    with pytest.raises(OverflowError):
        compile_expression("9^9^9^9", ["x"])(1.0)
    assert "too many nested parentheses" in _error("(" * 500 + "x1" + ")" * 500)
    assert "nested too deeply" in _error("-" * 9000 + "x1")
    assert "limit" in _error("x1 + " * 3000 + "1")


def test_state_names_colliding_with_the_language_are_refused():
    with pytest.raises(ConfigError, match="'t' collides"):
        state_variables(["t", "y"])
    with pytest.raises(ConfigError, match="'x1' is not state number 1"):
        state_variables(["x2", "x1"])
