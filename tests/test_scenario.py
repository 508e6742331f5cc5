"""Scenario loading: the paper's numbers, the shipped files, and one test per validation rule."""
from __future__ import annotations

import json
import math
import shutil
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from user_models import BRANCHY_SOURCE, MATH_G_SOURCE, PENDULUM_SCENARIO, WHERE_SOURCE

from controller.derivation import derive, symbolic_model
from controller.options import SolverOptions
from controller.problem import GaussianPenalty, QuadraticPenalty
from cosim.errors import ConfigError
from cosim.scenario import (
    Scenario,
    format_override,
    load_scenario,
    parse_override,
    parse_scenario,
    scenario_from_mapping,
    shipped_scenarios,
    write_resolved,
)
from plants.fmu import build_fmu
from plants.lotka_volterra import LotkaVolterra
from plants.spec import PlantSpec

pytestmark = pytest.mark.unit

PAPER = (resources.files("cosim.scenario") / "shipped" / "paper.toml").read_text(encoding="utf-8")


def edit(old: str, new: str, text: str = PAPER) -> str:
    assert old in text, f"{old!r} is not in the scenario text"
    return text.replace(old, new, 1)


def parse(text: str, base_dir: Path | None = None) -> Scenario:
    return parse_scenario(text, base_dir=base_dir or Path("."), name="test")


def parse_error(text: str, overrides: dict) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_scenario(text, base_dir=Path("."), name="test", overrides=overrides)
    return info.value


def error(text: str, base_dir: Path | None = None) -> str:
    with pytest.raises(ConfigError) as info:
        parse(text, base_dir)
    return str(info.value)


# --- the paper's scenario ------------------------------------------------------------------


def test_the_paper_scenario_is_the_papers_example():
    s = load_scenario("paper")
    p = s.problem
    assert s.name == "paper"
    assert isinstance(p.model, LotkaVolterra)
    assert (p.model.alpha, p.model.beta, p.model.gamma, p.model.delta) == (0.25, 0.25, 0.008, 0.008)  # Table 1
    np.testing.assert_array_equal(s.x0, [40.0, 40.0])  # Table 1
    assert s.Ts == 0.001 and p.horizon_steps == 10 and s.Tp == pytest.approx(0.01)  # Table 2
    np.testing.assert_array_equal(p.R, 500 * np.eye(2))
    np.testing.assert_array_equal(p.Q, np.diag([10.0, 35.0]))
    np.testing.assert_array_equal(p.P, np.diag([10.0, 35.0]))
    np.testing.assert_array_equal(p.u_min, [-np.inf, -np.inf])  # U_C = R^2
    np.testing.assert_array_equal(p.u_max, [np.inf, np.inf])
    assert p.u_ref == "feedforward"  # the reading that reproduces Table 3 (docs/derivation.md)
    assert s.duration == 2 * math.pi
    assert s.mode == "lockstep"
    assert s.state_names == ("prey", "predator") and s.input_names == ("u_prey", "u_predator")


def test_default_reference_is_eq_28():
    t = np.linspace(0.0, 2 * np.pi, 17)
    xr = load_scenario("paper").problem.x_ref(t)
    np.testing.assert_allclose(xr[0], 10 * np.cos(t) + 100, rtol=1e-15)
    np.testing.assert_allclose(xr[1], 10 * np.sin(t) + 50, rtol=1e-15)


def test_default_penalty_is_eq_24_on_the_disk_23():
    (penalty,) = load_scenario("paper").problem.penalties
    assert isinstance(penalty, GaussianPenalty)
    assert (penalty.a, penalty.b) == (5e5, 10.0)
    C = penalty.constraint
    assert C(np.array([100.0, 51.5])) == 5.0  # centre: 5 inside
    assert C(np.array([103.0, 55.5])) == pytest.approx(0.0, abs=1e-14)  # on the circle of radius 5
    assert C(np.array([40.0, 40.0])) == pytest.approx(5 - math.hypot(60, 11.5), rel=1e-15)


def test_default_plant_and_solver():
    s = load_scenario("paper")
    assert isinstance(s.plant, PlantSpec)
    assert (s.plant.kind, s.plant.model, s.plant.rtol, s.plant.atol) == (
        "python", "plants.lotka_volterra:LotkaVolterra", 1e-10, 1e-10,
    )  # fmt: skip
    assert s.solver == SolverOptions(time_budget=0.5 * s.Ts)  # the default budget, written in: half of Ts
    assert s.transport.listen == () and s.transport.connect == ()  # cosim run picks loopback ports
    assert s.log.dir == Path("logs") and s.log.path is None


def test_literal_and_unconstrained_variants_differ_only_where_they_say():
    paper = load_scenario("paper").resolved()
    for name, u_ref, n_penalties in [
        ("paper_literal", "zero", 1),
        ("paper_unconstrained", "feedforward", 0),
        ("paper_literal_unconstrained", "zero", 0),
    ]:
        other = load_scenario(name).resolved()
        assert other["controller"]["u_ref"] == u_ref
        assert len(other["controller"]["penalty"]) == n_penalties
        for section in ("plant", "run", "transport", "log"):
            assert other[section] == paper[section], (name, section)
        same = {k: v for k, v in other["controller"].items() if k not in ("u_ref", "penalty")}
        assert same == {k: v for k, v in paper["controller"].items() if k not in ("u_ref", "penalty")}
    assert load_scenario("paper_literal").problem.u_ref is None


def test_stabilisation_targets_the_lotka_volterra_equilibrium_inside_the_box():
    s = load_scenario("stabilisation")
    p, m = s.problem, s.problem.model
    np.testing.assert_array_equal(p.x_ref, [m.delta / m.gamma, m.alpha / m.beta])
    np.testing.assert_allclose(m.f(p.x_ref), [0.0, 0.0], atol=1e-15)  # an equilibrium with u = 0
    assert p.u_ref is None and not p.penalties
    assert np.all(p.u_min < 0) and np.all(p.u_max > 0)  # 0 strictly inside the box


@pytest.mark.parametrize("name", shipped_scenarios())
def test_each_shipped_scenario_loads_and_round_trips(name):
    s = load_scenario(name)
    file = resources.files("cosim.scenario") / "shipped" / f"{name}.toml"
    assert s.source_text == file.read_text(encoding="utf-8")
    resolved = s.resolved()
    json.dumps(resolved, allow_nan=False)  # JSON-able as is
    again = scenario_from_mapping(json.loads(json.dumps(resolved)), base_dir=Path("/elsewhere"), name=name)
    assert again.resolved() == resolved



@pytest.mark.parametrize("name", shipped_scenarios())
def test_a_resolved_scenario_file_loads_back_as_the_same_scenario_without_the_keep_out_rule(name, tmp_path, monkeypatch):
    import cosim.scenario.build as build

    s = load_scenario(name)
    calls = []
    choose = build.choose
    monkeypatch.setattr(build, "choose", lambda *args, **kwargs: calls.append(args) or choose(*args, **kwargs))
    again = load_scenario(write_resolved(s, tmp_path / "resolved.json"))
    assert again.resolved() == s.resolved()
    assert (again.name, again.source_text, again.base_dir) == (s.name, s.source_text, s.base_dir.resolve())
    assert again.problem.penalties == s.problem.penalties and again.solver == s.solver
    assert calls == []  # the choices came from the chosen tables
    fresh = load_scenario(name)  # the rule does run on a scenario as given, when it holds a keep-out constraint
    assert len(calls) == (1 if fresh.constraints else 0)


def test_a_resolved_scenario_file_is_refused_with_one_line_when_it_is_not_one(tmp_path):
    (tmp_path / "other.json").write_text('{"name": "x"}')
    with pytest.raises(ConfigError, match="is no resolved scenario"):
        load_scenario(tmp_path / "other.json")
    with pytest.raises(ConfigError, match=r"a resolved scenario is a \.json file"):
        write_resolved(load_scenario("paper"), tmp_path / "paper.toml")

def test_the_shipped_set():
    assert {"paper", "paper_literal", "paper_unconstrained", "paper_literal_unconstrained", "stabilisation"} <= set(
        shipped_scenarios()
    )


def test_load_by_path_and_missing_file(tmp_path):
    (tmp_path / "mine.toml").write_text(PAPER)
    assert load_scenario(tmp_path / "mine.toml").name == "mine"
    with pytest.raises(ConfigError, match="does not exist.*paper"):
        load_scenario(tmp_path / "nope.toml")


# --- overrides -----------------------------------------------------------------------------


def test_with_overrides(tmp_path, monkeypatch):
    (tmp_path / "models").mkdir()
    shutil.copy(build_fmu("lotka_volterra"), tmp_path / "models" / "lv.fmu")
    monkeypatch.chdir(tmp_path)
    s = load_scenario("paper")
    mapping = {"plant.states": {"prey": "x1", "predator": "x2"}, "plant.inputs": {"u_prey": "u1", "u_predator": "u2"}}
    o = s.with_overrides({"run.duration": 20.0, "run.mode": "realtime", "log.path": "run.mcap",
                          "plant": "fmu:models/lv.fmu", **mapping})
    assert (o.duration, o.mode, o.log.path) == (20.0, "realtime", Path("run.mcap"))
    assert o.plant.kind == "fmu" and o.plant.path == str(tmp_path / "models" / "lv.fmu")  # from the cwd
    assert o.plant.rtol == s.plant.rtol  # kept from the scenario's plant
    assert o.resolved()["run"] == {"x0": [40.0, 40.0], "duration": 20.0, "mode": "realtime"}
    assert s.duration == 2 * math.pi and s.mode == "lockstep"  # the original is unchanged
    assert s.with_overrides({}).resolved() == s.resolved()
    python = s.with_overrides({"plant": "python:plants.lotka_volterra:LotkaVolterra"})
    assert python.plant.model == "plants.lotka_volterra:LotkaVolterra"


@pytest.mark.parametrize(
    "override, words",
    [
        ({"run.duration": 0.0}, "[run] duration must be a positive number"),
        ({"run.mode": "real-time"}, "did you mean 'realtime'?"),
        ({"plant": "fmux:a.fmu"}, "must be like 'fmu:"),
        ({"plant": {"kind": "python", "modle": "x:Y"}}, "did you mean 'model'?"),
        ({"log.path": ""}, "[log] path must be a non-empty path string"),
        ({"run.duraton": 1.0}, "unknown key 'duraton' in [run]; did you mean 'duration'?"),
        ({"controller.penalty.0.a": -1.0}, "[[controller.penalty]] number 1 a must be a positive number"),
        ({"controller.penalty.3.a": 1.0}, "override 'controller.penalty.3.a': controller.penalty has 1 entries"),
        ({"run.duration.x": 1.0}, "override 'run.duration.x': run.duration is float 6.28"),
        ({"run..duration": 1.0}, "has an empty part"),
    ],
)
def test_bad_overrides(override, words):
    with pytest.raises(ConfigError) as info:
        load_scenario("paper").with_overrides(override)
    assert words in str(info.value)
    with pytest.raises(ConfigError) as again:
        load_scenario("paper", override)
    assert str(again.value) == str(info.value)


def test_dotted_overrides_reach_every_kind_of_place():
    s = load_scenario("paper", {
        "run.x0": [30, 45], "controller.P": [100, 350], "controller.penalty.0.a": 1e4, "plant.params.alpha": 0.26,
        "controller.solver.substeps": 4, "transport.timeout_s": 3.0,
    })  # fmt: skip
    np.testing.assert_array_equal(s.x0, [30.0, 45.0])
    np.testing.assert_array_equal(s.problem.P, np.diag([100.0, 350.0]))
    assert s.problem.penalties[0].a == 1e4
    assert s.plant.params["alpha"] == 0.26 and s.problem.model.alpha == 0.25  # the plant's, not the controller's
    assert s.solver.substeps == 4 and s.transport.timeout_s == 3.0
    appended = s.with_overrides({"controller.penalty.1": {"kind": "quadratic", "constraint": "x1 - 200", "weight": 1.0}})
    assert [p.name for p in appended.problem.penalties] == ["disk", "C2"]
    created = load_scenario("paper", {"log.chunk_size": 4096})  # the paper's [log] has no chunking: the default goes
    assert created.log.chunk_size == 4096 and created.log.chunk_duration is None


def test_overrides_are_recorded_and_rebuild_the_same_scenario(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shutil.copy(build_fmu("lotka_volterra"), tmp_path / "lv.fmu")
    mapping = {"plant.states": {"prey": "x1", "predator": "x2"}, "plant.inputs": {"u_prey": "u1", "u_predator": "u2"}}
    s = load_scenario("paper", {"run.duration": 1.0, "plant": "fmu:lv.fmu", **mapping})
    assert s.source == "paper"
    assert s.overrides[:2] == (
        ("run.duration", 1.0),
        ("plant", {"kind": "fmu", "rtol": 1e-10, "atol": 1e-10, "path": str(tmp_path / "lv.fmu")}),  # as applied
    )
    again = load_scenario(s.source, dict(s.overrides))
    assert again.resolved() == s.resolved()
    # overrides on top of overrides: an override at a key makes the earlier ones at or below it moot
    t = s.with_overrides({"controller.Q": [[1.0, 0.0], [0.0, 2.0]]})
    t = t.with_overrides({"controller.Q.1.1": 5.0}).with_overrides({"controller.Q": [3.0, 4.0]})
    assert dict(t.overrides) == {"run.duration": 1.0, "plant": s.overrides[1][1], **mapping, "controller.Q": [3.0, 4.0]}
    assert load_scenario(t.source, dict(t.overrides)).resolved() == t.resolved()
    (tmp_path / "mine.toml").write_text(PAPER)
    mine = load_scenario(Path("mine.toml"), {"controller.Ts": 0.002})
    assert mine.source == str(tmp_path / "mine.toml")  # absolute: the rebuild works from any folder
    monkeypatch.chdir("/")
    assert load_scenario(mine.source, dict(mine.overrides)).resolved() == mine.resolved()


def test_plant_shorthand_keeps_the_scenarios_settings():
    fmu = load_scenario("paper", {"plant": {"kind": "fmu", "path": "builtin:lotka_volterra", "states": {"predator": "x2", "prey": "x1"},
                                         "interface": "me", "rtol": 1e-9}})
    other = fmu.with_overrides({"plant": "fmu:builtin:lotka_volterra"})
    assert (other.plant.states, other.plant.interface, other.plant.rtol) == ({"prey": "x1", "predator": "x2"}, "me", 1e-9)
    assert list(other.plant.states) == ["prey", "predator"]  # in the controller's order, whatever the table's
    python = fmu.with_overrides({"plant": "python:plants.lotka_volterra:LotkaVolterra"})
    assert (python.plant.kind, python.plant.rtol, python.plant.states) == ("python", 1e-9, {})
    no_plant = parse(_controller_first()).with_overrides({"plant": "fmu:builtin:lotka_volterra"})
    assert (no_plant.plant.rtol, no_plant.plant.atol) == (1e-10, 1e-10)  # the default plant's tolerances


@pytest.mark.parametrize(
    "text, expected",
    [
        ("run.duration=1.0", ("run.duration", 1.0)),
        ("run.x0=[30, 45]", ("run.x0", [30, 45])),
        ('description="text"', ("description", "text")),
        ("plant.params={ alpha = 0.2 }", ("plant.params", {"alpha": 0.2})),
        ("transport.tls.mtls=true", ("transport.tls.mtls", True)),
        ("plant=fmu:lv.fmu", ("plant", "fmu:lv.fmu")),  # not TOML: the text itself
        ("run.mode=realtime", ("run.mode", "realtime")),
        (" run.mode = realtime ", ("run.mode", "realtime")),
        ("controller.u_min=[-inf, 1]", ("controller.u_min", [-math.inf, 1])),
        ("description=1\nother = 2", ("description", "1\nother = 2")),  # two TOML keys: not one value
    ],
)
def test_parse_override(text, expected):
    assert parse_override(text) == expected


@pytest.mark.parametrize("text, words", [("run.duration", "has no '='"), ("=1.0", "has an empty key"),
                                         ("run.=1", "has an empty part")])
def test_parse_override_refuses_what_is_not_key_value(text, words):
    with pytest.raises(ConfigError, match=words):
        parse_override(text)


def test_format_override_writes_toml_inline_values():
    assert format_override("run.x0", (30, 45.5)) == "run.x0=[30, 45.5]"
    assert format_override("plant.params", {"alpha": 0.2, "odd key": "a\"b"}) == 'plant.params={ alpha = 0.2, "odd key" = "a\\"b" }'
    assert format_override("controller.u_max", [math.inf, -math.inf]) == "controller.u_max=[inf, -inf]"
    assert format_override("log.path", Path("run.mcap")) == 'log.path="run.mcap"'


def test_files_in_overrides_resolve_against_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "ca.pem").write_text("x")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "pendulum.py").write_text(MODEL_FILE)
    monkeypatch.chdir(tmp_path)
    s = load_scenario("paper", {"transport.listen": ["tls/127.0.0.1:7447"], "transport.tls.root_ca": "ca.pem"})
    assert s.transport.tls.root_ca == tmp_path / "ca.pem"
    assert s.overrides[1] == ("transport.tls.root_ca", str(tmp_path / "ca.pem"))
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    (folder / "pendulum.toml").write_text(PENDULUM.replace("models/pendulum.py", "builtin_absent.py"))
    p = load_scenario(folder / "pendulum.toml", {"controller.model": "models/pendulum.py:Pendulum"})
    assert p.controller_model.ref == f"{tmp_path / 'models' / 'pendulum.py'}:Pendulum"  # the cwd's, not the file's folder


# --- every structural problem at once ------------------------------------------------------


def test_two_problems_in_one_file_give_two_lines():
    text = edit("x0 = [40.0, 40.0]", "x0 = [40.0, inf]", edit("Ts = 0.001", "Ts = -1.0"))
    assert error(text).splitlines() == [
        "[controller] Ts must be a positive number of seconds, e.g. Ts = 0.001; got float -1.0",
        "[run] x0[1] must be a finite number, got float inf",
    ]


def test_unknown_keys_come_first_and_a_misspelt_required_key_is_told_once():
    text = edit("[run]", "[runn]", edit("Ts = 0.001", 'Ts = "fast"'))
    assert error(text).splitlines() == [
        "unknown key 'runn' in the top level; did you mean 'run'?",  # not also "missing the [run] table"
        "[controller] Ts must be a positive number of seconds, e.g. Ts = 0.001; got str 'fast'",
    ]
    assert error("").splitlines() == ["the scenario is missing the [controller] table", "the scenario is missing the [run] table"]
    # an override has made a [run] table: still one problem, the misspelt table
    assert str(parse_error(edit("[run]", "[runn]"), {"run.duration": 1.0})) == "unknown key 'runn' in the top level; did you mean 'run'?"


def test_the_location_names_the_right_table():
    both = edit("alpha = 0.25", "alpha = inf").replace("beta = 0.25, gamma = 0.008, delta = 0.008 }\nTs", "beta = nan, gamma = 0.008, delta = 0.008 }\nTs")
    assert error(both).splitlines() == [
        "[plant] params alpha must be a finite number, got inf",
        "[controller] params beta must be a finite number, got nan",
    ]
    second = PAPER.replace("[controller.solver]", '[[controller.penalty]]\nkind = "quadratic"\nconstraint = "x1"\nweight = 0\n\n[controller.solver]')
    assert error(second) == "[[controller.penalty]] number 2 weight must be a positive number of cost units, e.g. weight = 1e5; got int 0"
    nested = edit("timeout_s = 10.0", 'timeout_s = 10.0\n[transport.auth]\nuser = ""\npassword_file = 3')
    assert error(nested).splitlines() == [
        "[transport.auth] user must be a non-empty string, got str ''",
        "[transport.auth] password_file must be a file path, got int 3",
    ]
    assert error(edit('dir = "logs"', "dir = 3")) == "[log] dir must be a non-empty path string, got int 3"
    assert error(edit("Q = [10.0, 35.0]", "Q = [[10.0, 0.0], [0.0, inf]]")) == "[controller] Q[1][1] must be a finite number, got float inf"


def test_checks_that_need_the_model_run_only_on_a_valid_structure():
    text = edit("Q = [10.0, 35.0]", "Q = [10.0, 35.0, 1.0]", edit("Ts = 0.001", "Ts = 0"))
    assert error(text).splitlines() == ["[controller] Ts must be a positive number of seconds, e.g. Ts = 0.001; got int 0"]
    assert error(edit("Ts = 0", "Ts = 0.002", text)).startswith("[controller] Q must have shape (2,)")


def with_plant(table: str) -> str:
    start, end = PAPER.index("[plant]\n"), PAPER.index("[controller]")
    return PAPER[:start] + "[plant]\n" + table + "\n\n" + PAPER[end:]


@pytest.mark.parametrize(
    "table, words",
    [
        ('kind = "python"\nmodel = "a:B"\nrtoll = 1e-9', "[plant] has unknown key 'rtoll' for kind 'python'; did you mean 'rtol'?"),
        ('kind = "fmu"\npath = "x.fmu"\nstart_value = {}', "[plant] has unknown key 'start_value' for kind 'fmu'; did you mean 'start_values'?"),
        ('kind = "fmu"\npath = "x.fmu"\nmodel = "a:B"', "[plant] has unknown key 'model' for kind 'fmu'; 'model' belongs to a plant of another kind"),
        ('kind = "matlab"', "[plant] kind = 'matlab' is not known; use one of 'python', 'fmu'"),
        ('model = "a:B"', "[plant] is missing the key 'kind'"),
        ('kind = "python"', "[plant] is missing the key 'model'"),
        ('kind = "python"\nmodel = "a:B"\nrtol = -1', "[plant] rtol must be a positive number, got -1"),
        ('kind = "python"\nmodel = "a:B"\nmethod = "dop85"', "[plant] method 'dop85' is not known; did you mean 'dop853'?"),
        ('kind = "fmu"\npath = "x.fmu"\ninterface = "cosim"', "[plant] interface 'cosim' is not known"),
        ('kind = "fmu"\npath = "builtin:pendulum"', "[plant] path 'builtin:pendulum': no such built-in FMU"),
        ('kind = "fmu"\npath = "x.fmu"\nstates = { prey = 1 }', "[plant] states must map controller names to FMU variable names"),
    ],
)
def test_plant_tables_are_checked_with_the_plants_words(table, words):
    assert words in error(with_plant(table))


def test_plant_files_resolve_against_the_scenario_folder(tmp_path):
    mapping = 'states = { prey = "x1", predator = "x2" }\ninputs = { u_prey = "u1", u_predator = "u2" }'
    s = parse(with_plant(f'kind = "fmu"\npath = "models/lv.fmu"\n{mapping}'), tmp_path)  # a mapping: no need to read it
    assert (s.plant.path, s.plant.states, s.plant.atol) == (str(tmp_path / "models" / "lv.fmu"), {"prey": "x1", "predator": "x2"}, 1e-12)
    builtin = parse(with_plant('kind = "fmu"\npath = "builtin:lotka_volterra"'), tmp_path)
    assert builtin.plant.path == "builtin:lotka_volterra"
    assert parse(with_plant('kind = "python"\nmodel = "m.py:M"'), tmp_path).plant.model == f"{tmp_path / 'm.py'}:M"


# --- validation, one rule per test ---------------------------------------------------------


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("horizon_steps = 10", "horizn_steps = 10", "unknown key 'horizn_steps' in [controller]; did you mean 'horizon_steps'?"),
        ("Ts = 0.001", "ts = 0.001", "unknown key 'ts' in [controller]; did you mean 'Ts'?"),
        ("[run]", "[runn]", "unknown key 'runn' in the top level; did you mean 'run'?"),
        ("duration =", "duraton =", "unknown key 'duraton' in [run]; did you mean 'duration'?"),
        ("timeout_s = 10.0", "timeout = 10.0", "unknown key 'timeout' in [transport]; did you mean 'timeout_s'?"),
        ('dir = "logs"', 'dirs = "logs"', "unknown key 'dirs' in [log]; did you mean 'dir'?"),
        ("\na = 5e5", "\naa = 5e5", "unknown key 'aa' in [[controller.penalty]] number 1 (kind = 'gaussian'); did you mean 'a'?"),
        ("[controller.solver]", "[controller.solver]\ntolerence = 1e-8", "unknown key 'tolerence' in [controller.solver]; did you mean 'tolerance'?"),
        ("rtol = 1e-10", "rtoll = 1e-10", "[plant] has unknown key 'rtoll' for kind 'python'; did you mean 'rtol'?"),
    ],
)
def test_misspelt_keys_are_named_with_the_right_one(old, new, words):
    assert words in error(edit(old, new))


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("Ts = 0.001", 'Ts = "fast"', "[controller] Ts must be a positive number of seconds"),
        ("Ts = 0.001", "Ts = 0.0", "[controller] Ts must be a positive number"),
        ("Ts = 0.001", "Ts = -0.001", "[controller] Ts must be a positive number"),
        ("Ts = 0.001", "Ts = nan", "[controller] Ts must be a positive number"),
        ("horizon_steps = 10", "horizon_steps = 2.5", "[controller] horizon_steps must be an integer >= 1"),
        ("horizon_steps = 10", "horizon_steps = 0", "[controller] horizon_steps must be an integer >= 1"),
        ("duration = 6.283185307179586", "duration = 0", "[run] duration must be a positive number"),
        ("duration = 6.283185307179586", "duration = -1.0", "[run] duration must be a positive number"),
        ('mode = "lockstep"', 'mode = "lockstpe"', "[run] mode = 'lockstpe' must be one of ('lockstep', 'realtime'); did you mean 'lockstep'?"),
        ('u_ref = "feedforward"', 'u_ref = "feedfoward"', "[controller] u_ref = 'feedfoward' is not one of ('feedforward', 'zero'); did you mean 'feedforward'?"),
        ('kind = "gaussian"', 'kind = "gauss"', "kind = 'gauss' must be one of ('gaussian', 'quadratic', 'barrier'); did you mean 'gaussian'?"),
        ("\na = 5e5", "\na = -5e5", "[[controller.penalty]] number 1 a must be a positive number"),
        ("[controller.solver]", '[controller.solver]\nmethod = "newton"', "[controller.solver] solver method must be one of"),
        ("[controller.solver]", '[controller.solver]\nsubsteps = "two"', "[controller.solver] solver option substeps must be an integer"),
        ("timeout_s = 10.0", "timeout_s = 0", "[transport] timeout_s must be a positive number"),
    ],
)
def test_wrong_types_and_ranges_name_the_key(old, new, words):
    assert words in error(edit(old, new))


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("Q = [10.0, 35.0]", "Q = [10.0, 35.0, 1.0]", "[controller] Q must have shape (2,) (the diagonal, one per prey, predator) or (2, 2), got (3,)"),
        ("R = [500.0, 500.0]", "R = [[500.0, 0.0], [0.0, 500.0], [0.0, 0.0]]", "[controller] R must have shape (2,) (the diagonal, one per u_prey, u_predator) or (2, 2), got (3, 2)"),
        ("P = [10.0, 35.0]", "P = [[10.0], [0.0, 35.0]]", "[controller] P must have shape (2,)"),
        ("P = [10.0, 35.0]", "P = 10.0", "[controller] P must be a list of shape (2,)"),
        ("Q = [10.0, 35.0]", 'Q = [10.0, "a"]', "[controller] Q[1] must be a finite number"),
        ("x0 = [40.0, 40.0]", "x0 = [40.0]", "[run] x0 must be a list of 2 numbers (one per prey, predator), shape (2,); got 1 entries"),
        ("x0 = [40.0, 40.0]", "x0 = [40.0, inf]", "[run] x0[1] must be a finite number"),
        ('x_ref = ["10*cos(t) + 100", "10*sin(t) + 50"]', 'x_ref = ["10*cos(t) + 100"]', "[controller] x_ref must be a list of 2 expressions of t"),
        ("R = [500.0, 500.0]", "R = [500.0, -1.0]", "[controller] R must be positive definite"),
    ],
)
def test_wrong_shapes_name_the_array_and_the_expected_shape(old, new, words):
    assert words in error(edit(old, new))


def test_full_weight_matrices_are_accepted():
    s = parse(edit("Q = [10.0, 35.0]", "Q = [[10.0, 1.0], [1.0, 35.0]]"))
    np.testing.assert_array_equal(s.problem.Q, [[10.0, 1.0], [1.0, 35.0]])


def test_horizon_in_seconds_must_be_a_multiple_of_Ts():
    ok = parse(edit("horizon_steps = 10", "horizon = 0.01"))
    assert ok.problem.horizon_steps == 10
    message = error(edit("horizon_steps = 10", "horizon = 0.0105"))
    assert "[controller] horizon = 0.0105 s is not a multiple of Ts = 0.001 s (10.5 steps)" in message
    assert "horizon = 0.01 or horizon = 0.011" in message
    both = error(edit("horizon_steps = 10", "horizon_steps = 10\nhorizon = 0.01"))
    assert "either horizon_steps" in both
    assert "missing horizon_steps" in error(edit("horizon_steps = 10", ""))


@pytest.mark.parametrize(
    "old, new, words",
    [
        ('"5 - sqrt((x1 - 100)^2 + (x2 - 51.5)^2)"', '"5 - sqrt((x1 - 100)^2 + (x3 - 51.5)^2)"',
         "[[controller.penalty]] number 1 constraint: unknown name 'x3'"),
        ('"5 - sqrt((x1 - 100)^2 + (x2 - 51.5)^2)"', '"5 - sqrt((pray - 100)^2)"', "did you mean 'prey'"),
        ('"10*cos(t) + 100"', '"10*cos(tt) + 100"', "[controller] x_ref[0]: unknown name 'tt' in '10*cos(tt) + 100' at column 8; did you mean 't'?"),
        ('"10*sin(t) + 50"', '"10*sin(t) + x1"', "[controller] x_ref[1]: unknown name 'x1'"),
        ('"10*cos(t) + 100"', '"log(t)"', "[controller] x_ref = ['log(t)', '10*sin(t) + 50'] cannot be evaluated at t = 0"),
        ('"10*cos(t) + 100"', '"10*cos(t) +"', "[controller] x_ref[0]: bad syntax in '10*cos(t) +'"),
        ('"10*cos(t) + 100"', '"__import__(1)"', "[controller] x_ref[0]: unknown function '__import__'"),
        ('"10*cos(t) + 100"', '"t.real"', "[controller] x_ref[0]: attribute access is not allowed"),
    ],
)
def test_expressions_are_checked_with_their_key(old, new, words):
    assert words in error(edit(old, new))


def test_references_may_be_expressions_numbers_or_words():
    s = parse(edit('u_ref = "feedforward"', 'u_ref = ["0.1*sin(t)", 0]'))
    np.testing.assert_allclose(s.problem.u_ref(np.array([0.0, 1.0])), [[0.0, 0.1 * np.sin(1.0)], [0.0, 0.0]])
    assert s.resolved()["controller"]["u_ref"] == ["0.1*sin(t)", "0.0"]
    assert parse(edit('u_ref = "feedforward"', 'u_ref = "zero"')).problem.u_ref is None
    assert parse(edit('u_ref = "feedforward"', "")).problem.u_ref is None  # omitted: u_ref = 0
    constant = parse(edit('x_ref = ["10*cos(t) + 100", "10*sin(t) + 50"]', 'x_ref = [100, "50 + 1"]'))
    np.testing.assert_array_equal(constant.problem.x_ref, [100.0, 51.0])  # t-free: a constant array
    assert "u_ref must be a list of 2 expressions" in error(edit('u_ref = "feedforward"', "u_ref = [1]"))


def test_input_bounds_accept_inf_strings_and_are_checked():
    s = parse(edit("[[controller.penalty]]", 'u_min = ["-inf", -1.0]\nu_max = [inf, "inf"]\n[[controller.penalty]]'))
    np.testing.assert_array_equal(s.problem.u_min, [-np.inf, -1.0])
    np.testing.assert_array_equal(s.problem.u_max, [np.inf, np.inf])
    assert s.resolved()["controller"]["u_min"] == ["-inf", -1.0]
    message = error(edit("[[controller.penalty]]", "u_min = [1.0, 1.0]\nu_max = [0.0, 2.0]\n[[controller.penalty]]"))
    assert message.startswith("[controller] u_min must be below u_max")
    assert "[controller] u_max[0] must be a number, 'inf' or '-inf'" in error(
        edit("[[controller.penalty]]", 'u_max = ["big", 1.0]\n[[controller.penalty]]')
    )
    assert "[controller] u_min must be a list of 2 numbers" in error(
        edit("[[controller.penalty]]", "u_min = [1.0]\n[[controller.penalty]]")
    )


def test_quadratic_penalty():
    text = edit('kind = "gaussian"', 'kind = "quadratic"')
    text = edit("a = 5e5\nb = 10.0", "weight = 1e5\nmargin = 0.5", text)
    (penalty,) = parse(text).problem.penalties
    assert isinstance(penalty, QuadraticPenalty) and (penalty.weight, penalty.margin) == (1e5, 0.5)
    assert penalty.constraint(np.array([100.0, 51.5])) == 5.0
    wrong = edit('kind = "gaussian"', 'kind = "quadratic"')
    assert "unknown key 'a' in [[controller.penalty]] number 1 (kind = 'quadratic')" in error(wrong)
    assert "[[controller.penalty]] number 1 is missing the key 'b'" in error(edit("b = 10.0", ""))


def test_missing_model_module_class_and_params():
    assert "[controller] model = 'no_such_module:Model'" in error(
        edit('model = "plants.lotka_volterra:LotkaVolterra"\nparams', 'model = "no_such_module:Model"\nparams', _controller_first())
    )
    message = error(
        edit('model = "plants.lotka_volterra:LotkaVolterra"\nparams', 'model = "plants.lotka_volterra:LotkaVoltera"\nparams', _controller_first())
    )
    assert "has no class 'LotkaVoltera'" in message and "LotkaVolterra" in message
    message = error(edit("params = { alpha = 0.25,", "params = { alph = 0.25,", _controller_first()))
    assert "[controller] params: LotkaVolterra takes no parameter 'alph'; did you mean 'alpha'?" in message
    assert "[controller] model must be 'package.module:Class'" in error(
        edit('model = "plants.lotka_volterra:LotkaVolterra"\nparams', 'model = "LotkaVolterra"\nparams', _controller_first())
    )
    message = error(edit('model = "plants.lotka_volterra:LotkaVolterra"\nparams', 'model = "lv.py:Model"\nparams', _controller_first()))
    assert message.startswith("[controller] model = '") and "lv.py:Model'" in message and "does not exist" in message


def _controller_first() -> str:
    """The paper's text with the [plant] table removed, so that edits hit [controller]."""
    start, end = PAPER.index("[plant]"), PAPER.index("[controller]")
    return PAPER[:start] + PAPER[end:]


def test_model_params_of_the_wrong_type_or_not_finite_fail_at_load():
    assert "[controller] params alpha must be a finite number, got inf" in error(edit("alpha = 0.25", "alpha = inf", _controller_first()))
    assert "[plant] rtol must be a finite number" in error(edit("rtol = 1e-10", "rtol = inf"))
    assert "[controller.solver] tolerance must be a finite number" in error(edit("[controller.solver]", "[controller.solver]\ntolerance = inf"))
    message = error(edit("alpha = 0.25", 'alpha = "x"', _controller_first()))
    assert message.startswith("[controller] model = 'plants.lotka_volterra:LotkaVolterra' cannot be evaluated at x0")


MODEL_FILE = '''
import numpy as np

class Pendulum:
    state_names = ("angle", "rate")
    input_names = ("torque",)

    def __init__(self, length=1.0):
        self.length = length

    def f(self, x):
        return [x[1], -9.81 / self.length * np.sin(x[0])]

    def g(self, x):
        return [[0.0], [1.0]]
'''

PENDULUM = '''
[controller]
model = "models/pendulum.py:Pendulum"
params = { length = 2.0 }
Ts = 0.01
horizon_steps = 20
Q = [1.0, 0.1]
R = [0.01]
P = [10.0, 1.0]
x_ref = ["0.1*sin(t)", 0.0]

[[controller.penalty]]
kind = "quadratic"
constraint = "abs(angle) - 0.5"
weight = 100.0

[run]
x0 = [0.2, 0.0]
duration = 1.0
'''


def test_user_model_file_resolves_against_the_scenario_folder(tmp_path, monkeypatch):
    folder = tmp_path / "study"
    (folder / "models").mkdir(parents=True)
    (folder / "models" / "pendulum.py").write_text(MODEL_FILE)
    (folder / "pendulum.toml").write_text(PENDULUM)
    monkeypatch.chdir(tmp_path)  # elsewhere: relative paths must not depend on the cwd
    s = load_scenario(folder / "pendulum.toml")
    assert s.state_names == ("angle", "rate") and s.input_names == ("torque",)
    assert s.problem.model.length == 2.0
    model_path = str((folder / "models" / "pendulum.py").resolve())
    assert s.controller_model.ref == f"{model_path}:Pendulum"
    # no [plant]: the controller's model as a Python plant with tight tolerances
    assert (s.plant.kind, s.plant.model, s.plant.rtol) == ("python", f"{model_path}:Pendulum", 1e-10)
    assert s.problem.penalties[0].constraint(np.array([-0.7, 0.0])) == pytest.approx(0.2)
    assert s.transport.timeout_s == 10.0 and s.mode == "lockstep"
    missing = error(PENDULUM, base_dir=tmp_path)
    assert "[controller] model = " in missing and "does not exist" in missing


INCOMPLETE_MODELS = '''
class NoG:
    state_names = ("angle", "rate")
    input_names = ("torque",)

    def f(self, x):
        return [x[1], 0.0]


class BadNames:
    state_names = "angle"
    input_names = ("torque",)

    def f(self, x):
        return [x[1], 0.0]

    def g(self, x):
        return [[0.0], [1.0]]
'''


def test_a_controller_model_needs_names_f_and_g(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "incomplete.py").write_text(INCOMPLETE_MODELS)
    text = PENDULUM.replace("params = { length = 2.0 }\n", "")
    no_g = error(text.replace("pendulum.py:Pendulum", "incomplete.py:NoG"), tmp_path)
    assert no_g.startswith("[controller] model = '") and "a controller model needs state_names, input_names, f(x) and g(x); g is missing" in no_g
    names = error(text.replace("pendulum.py:Pendulum", "incomplete.py:BadNames"), tmp_path)
    assert "needs state_names as a non-empty tuple of str, got 'angle'" in names


def test_a_model_that_cannot_be_traced_on_symbols_is_refused_naming_its_function(tmp_path):
    for name, source in (("branchy", BRANCHY_SOURCE), ("math_g", MATH_G_SOURCE), ("where", WHERE_SOURCE)):
        (tmp_path / f"{name}.py").write_text(source)
    # `if x[0] > 0:` in f: refused at load, naming f (not the keep-out constraint the rule would try first)
    branchy = error(PENDULUM_SCENARIO.replace("pendulum.py", "branchy.py"), tmp_path)
    assert branchy.startswith("[controller] model = '") and branchy.count("\n") == 0
    assert "the controller model's f(x) cannot be evaluated on symbols: RuntimeError: Cannot compute the truth value" in branchy
    assert "use np.where(condition, a, b)" in branchy and "constraint" not in branchy
    # math.cos in g: NaN on symbols, refused naming g
    math_g = error(PENDULUM_SCENARIO.replace("pendulum.py", "math_g.py"), tmp_path)
    assert "the controller model's g(x) evaluates to NaN on symbols (entry 1)" in math_g
    # the advice, followed, gives a model that loads and derives, equal to the branch on both sides
    scenario = parse(PENDULUM_SCENARIO.replace("pendulum.py", "where.py"), tmp_path)
    derive(scenario.problem)
    x, f, _ = symbolic_model(scenario.problem.model, 2, 1)
    traced = ca.Function("f", [x], [f])
    numeric = load_class_from(tmp_path / "branchy.py")
    for point in ([0.5, 0.3], [-0.5, 0.3]):
        assert np.array(traced(point)).ravel().tolist() == numeric.f(np.array(point))


def load_class_from(path: Path):
    from plants.loading import load_class

    return load_class(f"{path}:Pendulum")()


@pytest.mark.parametrize(
    "endpoint, words",
    [
        ("tcp:127.0.0.1:7447", "is not an endpoint; write it like 'tcp/127.0.0.1:7447'"),
        ("tcp/127.0.0.1", "is not an endpoint"),
        ("tcp/127.0.0.1:99999", "port must be 0-65535"),
        ("ftp/127.0.0.1:7447", "protocol must be one of"),
        ("tcp/999.0.0.1:7447", "'999.0.0.1' is not an IP address"),
        ("tcp/[::1:7447", "is not an endpoint"),
    ],
)
def test_bad_endpoints_are_refused(endpoint, words):
    message = error(edit("timeout_s = 10.0", f'timeout_s = 10.0\nlisten = ["{endpoint}"]'))
    assert message.startswith("[transport] listen[0] = ")
    assert words in message


def test_good_endpoints_are_kept():
    s = parse(edit("timeout_s = 10.0", 'listen = ["tcp/127.0.0.1:7447"]\nconnect = ["tcp/[::1]:7448", "udp/plant-host.lan:7449"]'))
    assert s.transport.listen == ("tcp/127.0.0.1:7447",)
    assert s.transport.connect == ("tcp/[::1]:7448", "udp/plant-host.lan:7449")


def test_tls_and_auth_files_resolve_and_must_exist(tmp_path):
    for name in ("ca.pem", "node.pem", "node.key", "password", "users.txt"):
        (tmp_path / name).write_text("x")
    secure = """listen = ["tls/127.0.0.1:7447"]
[transport.tls]
root_ca = "ca.pem"
cert = "node.pem"
key = "node.key"
mtls = true
[transport.auth]
user = "plant"
password_file = "password"
dictionary_file = "users.txt"
"""
    s = parse(edit("timeout_s = 10.0\n", "timeout_s = 10.0\n" + secure), tmp_path)
    assert s.transport.tls.root_ca == tmp_path / "ca.pem" and s.transport.tls.mtls
    assert s.transport.auth.user == "plant" and s.transport.auth.password_file == tmp_path / "password"
    assert s.resolved()["transport"]["tls"]["key"] == str(tmp_path / "node.key")
    gone = error(edit("timeout_s = 10.0\n", "timeout_s = 10.0\n" + secure.replace('"ca.pem"', '"nope.pem"')), tmp_path)
    assert gone.startswith("[transport.tls] root_ca = 'nope.pem': file") and "does not exist" in gone
    bare = error(edit("timeout_s = 10.0", 'timeout_s = 10.0\nlisten = ["tls/127.0.0.1:7447"]'))
    assert "needs a [transport.tls] table with root_ca" in bare
    half = error(edit("timeout_s = 10.0\n", "timeout_s = 10.0\n" + secure.replace('password_file = "password"\n', "")), tmp_path)
    assert "[transport.auth] needs both user and password_file" in half
    typo = error(edit("timeout_s = 10.0\n", "timeout_s = 10.0\n" + secure.replace("mtls", "mtsl")), tmp_path)
    assert "unknown key 'mtsl' in [transport.tls]; did you mean 'mtls'?" in typo


def test_log_options():
    s = parse(edit('dir = "logs"', 'dir = "out"\npath = "run.mcap"\nchunk_size = 65536'))
    assert (s.log.dir, s.log.path, s.log.chunk_size, s.log.chunk_duration) == (Path("out"), Path("run.mcap"), 65536, None)
    assert load_scenario("paper").log.chunk_duration == 1.0
    assert "either chunk_size (bytes) or chunk_duration" in error(edit('dir = "logs"', "chunk_size = 10\nchunk_duration = 0.1"))
    assert "[log] chunk_size must be an integer number of bytes >= 1" in error(edit('dir = "logs"', "chunk_size = -1"))


def test_missing_tables_and_keys_are_named():
    assert "[controller] in the top level must be a table, got int 3" in error("controller = 3\n")
    assert "missing the [controller] table" in error("[run]\nx0 = [1.0, 1.0]\nduration = 1.0\n")
    assert "[run] is missing the key 'x0'" in error(edit("x0 = [40.0, 40.0]", ""))
    assert "[controller] is missing the key 'Q'" in error(edit("Q = [10.0, 35.0]", ""))


def test_toml_syntax_errors_give_the_line():
    message = error(edit("Ts = 0.001", "Ts = = 0.001"))
    assert message.startswith("scenario 'test' is not valid TOML") and "line" in message


# --- an FMU's mapping: by name, never by position -------------------------------------------


def _fmu_copy(tmp_path: Path) -> Path:
    path = tmp_path / "lv.fmu"
    shutil.copy(build_fmu("lotka_volterra"), path)
    return path


def test_an_fmu_without_a_mapping_is_bound_by_name(tmp_path):
    fmu = _fmu_copy(tmp_path)
    text = _controller_first().replace("x0 = [40.0, 40.0]", "x0 = [40.0, 40.0]")
    renamed = text.replace('model = "plants.lotka_volterra:LotkaVolterra"', 'model = "plants.chained_lv:ChainedLotkaVolterra"')
    renamed = renamed.replace("params = { alpha = 0.25, beta = 0.25, gamma = 0.008, delta = 0.008 }", "params = { n = 2 }")
    s = parse(renamed).with_overrides({"plant": f"fmu:{fmu}"})  # states x1, x2 and inputs u1, u2: the FMU's names
    assert (s.plant.states, s.plant.inputs) == ({"x1": "x1", "x2": "x2"}, {"u1": "u1", "u2": "u2"})


def test_an_fmu_whose_names_differ_is_refused_with_its_variables_and_a_mapping_to_fill_in(tmp_path):
    fmu = _fmu_copy(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_scenario("paper", {"plant": f"fmu:{fmu}"})  # the paper's states are prey, predator
    message = str(info.value)
    assert message.startswith("[plant] lv.fmu has no variable named 'prey'")
    assert "Its outputs and locals: x1, x2" in message and "its inputs: u1, u2" in message
    assert 'states = { prey = "?", predator = "?" }' in message and "[plant]" in message  # no name shares a stem


def test_an_fmu_files_fmi_version_is_read_from_its_model_description(tmp_path):
    from cosim.scenario.build import check_plant

    fmu = tmp_path / "lv3.fmu"
    shutil.copy(build_fmu("lotka_volterra", "3.0"), fmu)
    mapping = {"plant": f"fmu:{fmu}", "plant.states": {"prey": "x1", "predator": "x2"},
               "plant.inputs": {"u_prey": "u1", "u_predator": "u2"}}
    s = load_scenario("paper", mapping)
    # the summary's plant line and the log's resolved scenario (what cosim inspect shows) both say 3.0
    assert s.plant.fmi_version == "3.0" and s.resolved()["plant"]["fmi_version"] == "3.0"
    assert f"FMU {fmu} (FMI 3.0 CS)" in check_plant(s)
    assert "(FMI 2.0 CS)" in check_plant(load_scenario("paper", {**mapping, "plant": f"fmu:{_fmu_copy(tmp_path)}"}))
    with pytest.raises(ConfigError, match=r"^\[plant\] fmi_version = '2.0', but lv3.fmu is an FMI 3.0 FMU; leave"):
        load_scenario("paper", {**mapping, "plant.fmi_version": "2.0"})


def test_an_fmu_mapping_of_the_wrong_size_is_refused_at_load(tmp_path):
    fmu = _fmu_copy(tmp_path)
    three = {"plant": f"fmu:{fmu}", "plant.states": {"prey": "x1", "predator": "x2", "third": "x1"},
             "plant.inputs": {"u_prey": "u1", "u_predator": "u2"}}
    with pytest.raises(ConfigError, match=r"states must map each of the controller's 2 states .* 'third' is not one"):
        load_scenario("paper", three)
