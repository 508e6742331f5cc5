"""The [plant] spec, the CLI shorthand, and Python models loaded from user files."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plants.errors import ModelError, PlantConfigError
from plants.loading import construct, instantiate, load_class
from plants.lotka_volterra import LotkaVolterra
from plants.spec import PlantSpec, open_plant

USER_MODEL = '''
import math


class Decay:
    """x' = -k x + u (rhs form), exact solution known."""

    state_names = ("x",)
    input_names = ("u",)

    def __init__(self, k=0.5):
        self.k = k

    def rhs(self, t, x, u):
        return [-self.k * x[0] + u[0]]


class Helper:
    state_names = ("x",)
    input_names = ("u",)


class Strict:
    def __init__(self, k=0.5):
        if not isinstance(k, float):
            raise TypeError("k must be a number")
'''


@pytest.fixture
def user_file(tmp_path: Path) -> Path:
    path = tmp_path / "my_models.py"
    path.write_text(USER_MODEL)
    return path


def test_user_model_from_file_outside_the_package(user_file: Path):
    spec = PlantSpec.from_mapping({"kind": "python", "model": "my_models.py:Decay", "params": {"k": 2.0}})
    with open_plant(spec, base_dir=user_file.parent) as plant:
        assert (plant.state_names, plant.input_names) == (("x",), ("u",))
        plant.reset([3.0])
        for _ in range(200):
            x = plant.step(np.array([0.7]), 0.005)[0]
    k, t = 2.0, 1.0
    assert x == pytest.approx(3.0 * np.exp(-k * t) + 0.7 / k * (1 - np.exp(-k * t)), rel=1e-9)


def test_missing_model_file(tmp_path: Path):
    with pytest.raises(ModelError, match="does not exist"):
        load_class(str(tmp_path / "absent.py") + ":Decay")


def test_missing_module():
    with pytest.raises(ModelError, match="module 'no_such_pkg.models' cannot be imported"):
        load_class("no_such_pkg.models:Thing")


def test_missing_class_lists_the_classes(user_file: Path):
    with pytest.raises(ModelError, match=r"no class 'Pendulum'; classes defined there: Decay, Helper, Strict"):
        load_class(f"{user_file}:Pendulum")


def test_wrong_params_are_named_with_the_right_one(user_file: Path):
    with pytest.raises(ModelError, match=r"Decay takes no parameter 'kk'; did you mean 'k'\? \(it accepts: k\)"):
        instantiate(f"{user_file}:Decay", {"kk": 1.0})
    with pytest.raises(ModelError, match=r"takes no parameters 'alfa', 'zeta'; did you mean 'alpha'\? "
                                         r"\(it accepts: alpha, beta, gamma, delta\)"):
        instantiate("plants.lotka_volterra:LotkaVolterra", {"alfa": 0.3, "zeta": 1.0})
    with pytest.raises(ModelError, match=r"Strict\(k='fast'\) failed: TypeError: k must be a number \(it accepts: k\)"):
        construct(load_class(f"{user_file}:Strict"), {"k": "fast"})


def test_a_module_that_fails_to_import_is_a_model_error(tmp_path: Path, monkeypatch):
    (tmp_path / "raises_on_import.py").write_text("raise RuntimeError('no licence server')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModelError, match="importing module 'raises_on_import' failed: RuntimeError: no licence server"):
        load_class("raises_on_import:Model")


def test_model_without_dynamics_is_refused(user_file: Path):
    with pytest.raises(ModelError, match=r"neither rhs\(t, x, u\) nor both f\(x\) and g\(x\)"):
        open_plant(PlantSpec.from_mapping({"kind": "python", "model": f"{user_file}:Helper"}))


def test_control_affine_plant_matches_f_plus_g_u():
    lv = LotkaVolterra()
    with open_plant(PlantSpec.from_mapping({"kind": "python", "model": "plants.lotka_volterra:LotkaVolterra",
                                            "rtol": 1e-12, "atol": 1e-14})) as plant:
        x0, u, dt = np.array([2.0, 1.5]), np.array([0.1, -0.2]), 1e-6
        x1 = plant.step(u, dt) if plant.reset(x0) is not None else None
    fx, gx = np.array(lv.f(x0)), np.array(lv.g(x0))
    # over a tiny step the plant moves along F = f + g u (first order, error O(dt^2))
    np.testing.assert_allclose((x1 - x0) / dt, fx + gx @ u, rtol=1e-5)


def test_unknown_key_suggests_the_closest():
    with pytest.raises(PlantConfigError, match=r"unknown key 'rtoll' for kind 'python'; did you mean 'rtol'"):
        PlantSpec.from_mapping({"kind": "python", "model": "a:B", "rtoll": 1e-9})
    with pytest.raises(PlantConfigError, match=r"unknown key 'start_value'.*did you mean 'start_values'"):
        PlantSpec.from_mapping({"kind": "fmu", "path": "x.fmu", "start_value": {}})


def test_bad_values_are_named():
    with pytest.raises(PlantConfigError, match="kind = 'matlab' is not known"):
        PlantSpec.from_mapping({"kind": "matlab"})
    with pytest.raises(PlantConfigError, match="rtol must be a positive number"):
        PlantSpec.from_mapping({"kind": "python", "model": "a:B", "rtol": -1})
    with pytest.raises(PlantConfigError, match=r"method 'dop85' is not known; did you mean 'dop853'"):
        PlantSpec.from_mapping({"kind": "python", "model": "a:B", "method": "dop85"})
    with pytest.raises(PlantConfigError, match="interface 'cosim' is not known"):
        PlantSpec.from_mapping({"kind": "fmu", "path": "x.fmu", "interface": "cosim"})
    with pytest.raises(PlantConfigError, match="no such built-in FMU"):
        PlantSpec.from_mapping({"kind": "fmu", "path": "builtin:pendulum"})
    with pytest.raises(PlantConfigError, match="needs model"):
        PlantSpec.from_mapping({"kind": "python"})


def test_shorthand_swaps_the_plant_and_keeps_the_scenario_settings():
    base = PlantSpec.from_mapping({"kind": "python", "model": "plants.lotka_volterra:LotkaVolterra", "rtol": 1e-9})
    fmu = PlantSpec.from_string("fmu:builtin:lotka_volterra", base)
    assert (fmu.kind, fmu.path, fmu.rtol) == ("fmu", "builtin:lotka_volterra", 1e-9)
    mapped = PlantSpec.from_mapping({"kind": "fmu", "path": "a.fmu", "states": {"prey": "x1"}, "interface": "me"})
    other = PlantSpec.from_string("fmu:b.fmu", mapped)
    assert (other.path, other.states, other.interface) == ("b.fmu", {"prey": "x1"}, "me")
    assert PlantSpec.from_string("python:my.py:Decay").model == "my.py:Decay"
    with pytest.raises(PlantConfigError, match="must be 'python:<module:Class>' or 'fmu:<path.fmu>'"):
        PlantSpec.from_string("simulink:model.slx")
