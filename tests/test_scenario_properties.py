"""Property tests: malformed scenarios and expressions raise ConfigError, never anything else.

Documents are generated as TOML text (random tables, random characters, and the paper's
scenario with one value replaced, removed or added) and handed to ``parse_scenario``; so
are random dotted overrides of the paper's scenario. A document that happens to be valid
must give a scenario whose resolved form is strict JSON and reads back as the same
scenario. ``--set KEY=VALUE`` text written by ``format_override`` reads back as the value.
"""
from __future__ import annotations

import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cosim.errors import ConfigError
from cosim.scenario import Scenario, format_override, parse_override, parse_scenario, scenario_from_mapping
from cosim.scenario.expressions import compile_expression, state_variables

pytestmark = pytest.mark.unit

PAPER = (resources.files("cosim.scenario") / "shipped" / "paper.toml").read_text(encoding="utf-8")
PAPER_DOC = tomllib.loads(PAPER)
# A folder with nothing in it: relative model/FMU/certificate paths never resolve to a file.
EMPTY = Path(__file__).resolve().parent / "no-such-folder-for-scenario-tests"
# "Never hang": an example taking this long fails; typical examples take about a millisecond.
def guard(max_examples: int = 100) -> settings:
    return settings(max_examples=max_examples, suppress_health_check=[HealthCheck.too_slow])  # no deadline: see conftest.py

WORDS = [
    "inf", "-inf", "nan", "feedforward", "zero", "lockstep", "realtime", "gaussian", "quadratic",
    "python", "fmu", "t", "x1 + t", "5 - sqrt(x1^2)", "log(t)", "1/x1", "tcp/127.0.0.1:7447",
    "tls/127.0.0.1:7447", "plants.lotka_volterra:LotkaVolterra", "fmu:builtin:lotka_volterra",
    "builtin:lotka_volterra", "x.py:Model", "pmp", "solve_bvp", "fast", "feasible", "",
]  # fmt: skip
KEYS = [
    "description", "plant", "controller", "run", "transport", "log", "model", "params", "Ts",
    "horizon_steps", "horizon", "Q", "R", "P", "x_ref", "u_ref", "u_min", "u_max", "penalty",
    "solver", "x0", "duration", "mode", "listen", "connect", "timeout_s", "tls", "auth", "kind",
    "constraint", "a", "b", "weight", "margin", "name", "dir", "path", "chunk_size", "rtol",
]  # fmt: skip

scalars = st.one_of(
    st.integers(-(2**63), 2**63 - 1),
    st.integers(-3, 12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(WORDS),
)
keys = st.one_of(st.sampled_from(KEYS), st.text(min_size=1, max_size=8))
values = st.recursive(
    scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(keys, children, max_size=4),
    max_leaves=12,
)


def toml_value(value: Any) -> str:
    """TOML for a value, tables inline (valid TOML for every nesting)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(str(k), ensure_ascii=False)} = {toml_value(v)}" for k, v in value.items()) + "}"


def toml_document(doc: dict[str, Any]) -> str:
    return "".join(f"{json.dumps(str(k), ensure_ascii=False)} = {toml_value(v)}\n" for k, v in doc.items())


def outcome(text: str) -> Scenario | None:
    """The scenario, or None when it was refused with a ConfigError (anything else fails the test)."""
    try:
        return parse_scenario(text, base_dir=EMPTY, name="fuzz")
    except ConfigError as exc:
        assert str(exc), "a ConfigError must say what is wrong"
        return None


def check_valid(scenario: Scenario) -> None:
    resolved = scenario.resolved()
    strict = json.loads(json.dumps(resolved, allow_nan=False))
    assert scenario_from_mapping(strict, base_dir=EMPTY, name="fuzz").resolved() == resolved
    assert scenario.x0.shape == (len(scenario.state_names),) and np.all(np.isfinite(scenario.x0))
    assert scenario.duration > 0 and scenario.Ts > 0


def test_the_serializer_reproduces_the_paper():
    assert tomllib.loads(toml_document(PAPER_DOC)) == PAPER_DOC
    check_valid(outcome(toml_document(PAPER_DOC)))


@guard()
@given(st.text(max_size=300))
def test_random_text_is_refused_with_config_error(text):
    assert outcome(text) is None  # no [controller] table can come out of random characters


@guard()
@given(st.dictionaries(keys, values, max_size=6))
def test_random_tables_are_refused_with_config_error(doc):
    assert outcome(toml_document(doc)) is None


def _paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    found = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            found += _paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            found += _paths(v, prefix + (i,))
    return found


PATHS = _paths(PAPER_DOC)


def _mutate(doc: Any, path: tuple, action: str, new: Any, key: str) -> Any:
    doc = json.loads(json.dumps(doc))  # a deep copy
    *parents, last = path
    node = doc
    for p in parents:
        node = node[p]
    if action == "replace":
        node[last] = new
    elif action == "delete":
        del node[last]
    elif isinstance(node[last], dict):
        node[last][key] = new
    else:
        node[last] = [node[last], new]
    return doc


@guard(300)
@given(
    st.sampled_from(PATHS),
    st.sampled_from(["replace", "delete", "add"]),
    values,
    keys,
)
def test_mutated_paper_scenarios_load_or_raise_config_error(path, action, new, key):
    scenario = outcome(toml_document(_mutate(PAPER_DOC, path, action, new, key)))
    if scenario is not None:
        check_valid(scenario)


@guard(150)
@given(st.text(max_size=200))
def test_random_characters_spliced_into_the_paper_text(junk):
    position = len(junk) * 7919 % len(PAPER)
    scenario = outcome(PAPER[:position] + junk + PAPER[position:])
    if scenario is not None:
        check_valid(scenario)


dotted_keys = st.lists(st.sampled_from(KEYS + ["0", "1"]) | st.from_regex(r"[a-z0-9_]{1,6}", fullmatch=True),
                       min_size=1, max_size=4).map(".".join)


# Keys of the paper's document (run.x0.1, controller.penalty.0.a, ...) or made up; values of
# the right type now and then (a number), else random.
override_keys = st.sampled_from([".".join(map(str, p)) for p in PATHS]) | dotted_keys


@guard(300)
@given(st.dictionaries(override_keys, st.floats(0.5, 50.0) | values, max_size=3))
def test_random_overrides_load_or_raise_config_error(overrides):
    try:
        scenario = parse_scenario(PAPER, base_dir=EMPTY, name="fuzz", overrides=overrides)
    except ConfigError as exc:
        assert str(exc)
        return
    check_valid(scenario)


toml_scalars = st.one_of(
    st.floats(allow_nan=False), st.integers(-(2**63), 2**63 - 1), st.booleans(), st.text(max_size=12)
)
toml_values = st.recursive(
    toml_scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=12,
)


def same(a: Any, b: Any) -> bool:
    """Equal and of the same types all the way down (``True`` is not ``1``, ``1`` is not ``1.0``)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    return a == b


@guard(300)
@given(dotted_keys, toml_values)
@example("description", {"0\n": 0.0})  # a key ending in a newline once passed for a bare key ("$" matched before it)
def test_format_override_is_the_inverse_of_parse_override(key, value):
    assert same(parse_override(format_override(key, value)), (key, value))


EXPRESSION_ALPHABET = st.sampled_from(
    list("0123456789.+-*/^() ,e") + ["x1", "x2", "prey", "t", "sin", "max", "atan2", "pi", "**", "1e308", "_", "[", ".real", "'"]
)


@guard(300)
@given(st.lists(EXPRESSION_ALPHABET, max_size=30).map("".join))
def test_random_expressions_compile_or_raise_config_error(text):
    variables = state_variables(["prey", "predator"])
    try:
        expr = compile_expression(text, variables)
    except ConfigError:
        return
    # What compiles is arithmetic: on floats it gives a number or an arithmetic error.
    try:
        with np.errstate(all="ignore"):
            value = expr(1.5, 2.5)
    except (ArithmeticError, ValueError):
        return
    assert np.ndim(value) == 0 and isinstance(float(value), float)
