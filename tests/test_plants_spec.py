"""The plant spec (the library's checks), and Python models loaded from user files.

Reading a [plant] table from TOML (keys, types, the CLI shorthand) is the scenario's: tests/test_scenario.py.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plants.errors import ModelError, PlantConfigError
from plants.loading import construct, instantiate, load_class
from plants.lotka_volterra import LotkaVolterra
from plants.spec import PlantSpec, open_plant

pytestmark = pytest.mark.unit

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
    spec = PlantSpec(kind="python", model="my_models.py:Decay", params={"k": 2.0})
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
        open_plant(PlantSpec(kind="python", model=f"{user_file}:Helper"))


def test_control_affine_plant_matches_f_plus_g_u():
    lv = LotkaVolterra()
    with open_plant(PlantSpec(kind="python", model="plants.lotka_volterra:LotkaVolterra", rtol=1e-12, atol=1e-14)) as plant:
        x0, u, dt = np.array([2.0, 1.5]), np.array([0.1, -0.2]), 1e-6
        x1 = plant.step(u, dt) if plant.reset(x0) is not None else None
    fx, gx = np.array(lv.f(x0)), np.array(lv.g(x0))
    # over a tiny step the plant moves along F = f + g u (first order, error O(dt^2))
    np.testing.assert_allclose((x1 - x0) / dt, fx + gx @ u, rtol=1e-5)


@pytest.mark.parametrize(
    "fields, words",
    [
        ({"kind": "matlab"}, "kind 'matlab' is not known; use one of 'python', 'fmu'"),
        ({"kind": "python", "model": "a:B", "rtol": -1}, "rtol must be a positive finite number, got -1"),
        ({"kind": "python", "model": "a:B", "atol": float("inf")}, "atol must be a positive finite number, got inf"),
        ({"kind": "python", "model": "a:B", "method": "dop85"}, "method 'dop85' is not known; did you mean 'dop853'?"),
        ({"kind": "fmu", "path": "x.fmu", "interface": "cosim"}, "interface 'cosim' is not known; use 'cs' or 'me'"),
        ({"kind": "fmu", "path": "x.fmu", "fmi_version": "1.0"}, "fmi_version '1.0' is not known"),
        ({"kind": "fmu", "path": "builtin:pendulum"}, "path 'builtin:pendulum': no such built-in FMU; built-in: builtin:lotka_volterra"),
        ({"kind": "fmu", "path": "x.fmu", "method": "Radau"}, "method 'Radau' cannot integrate an FMU"),
        ({"kind": "python"}, "kind 'python' needs model"),
        ({"kind": "fmu"}, "kind 'fmu' needs path"),
    ],
)
def test_a_spec_checks_what_the_plants_library_knows(fields, words):
    with pytest.raises(PlantConfigError) as info:
        PlantSpec(**fields)
    assert words in str(info.value)
