"""FMU plants end to end: `cosim run --plant fmu:builtin:lotka_volterra` against the Python plant.

The scenario is the paper's unconstrained one: without the disk penalty the closed loop is
contractive, so the ~1e-10 relative per-step difference between the C FMU and the Python
model (both error-controlled) stays at that level instead of being amplified on the
penalty ridge, where Newton's choice of root is chaotic at round-off level.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from controller import make_controller
from cosim.inprocess import closed_loop
from cosim.log.reader import read_log
from cosim.scenario import load_scenario
from plants.spec import PlantSpec, open_plant

pytestmark = pytest.mark.process

SCENARIO = "paper_unconstrained"
DURATION = 0.2
#: Relative agreement of the closed loops' states on the two plants (measured: 7e-12 over 0.2 s).
RTOL_X = 1e-9
#: ... and of their controls (measured: 1.4e-9; a control is a difference of larger terms).
RTOL_U = 1e-7


def _loop(plant_spec: PlantSpec | None = None):
    scenario = load_scenario(SCENARIO).with_overrides({"run.duration": DURATION})
    spec = plant_spec or scenario.plant
    plant = open_plant(spec, scenario.base_dir)
    try:
        return closed_loop(make_controller(scenario.problem, scenario.solver), plant, scenario.x0,
                        scenario.duration, scenario.Ts)
    finally:
        plant.close()


@pytest.fixture(scope="module")
def python_loop():
    """The in-process closed loop on the Python Lotka-Volterra plant."""
    return _loop()


def _fmu_spec(fmi_version: str, interface: str) -> PlantSpec:
    base = load_scenario(SCENARIO).plant
    return PlantSpec(kind="fmu", path="builtin:lotka_volterra", fmi_version=fmi_version, interface=interface,
                     rtol=base.rtol, atol=base.atol)


def test_cosim_run_on_the_fmu_plant_matches_the_python_plant(tmp_path, python_loop):
    log_path = tmp_path / "fmu.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", SCENARIO, "--plant", "fmu:builtin:lotka_volterra",
         "--duration", str(DURATION), "--log", str(log_path), "--json"],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["ok"]
    log = read_log(log_path)
    assert log.scenario_resolved["plant"]["kind"] == "fmu"  # the run really used the FMU
    K = len(python_loop.u)
    assert np.array_equal(log.k, np.arange(K + 1))
    # Exactly the in-process loop on the same FMU (the zenoh path adds nothing) ...
    fmu_loop = _loop(_fmu_spec("2.0", "cs"))
    assert np.array_equal(log.x, fmu_loop.x) and np.array_equal(log.u[:K], fmu_loop.u)
    # ... and the Python plant's loop to tolerance, but not bit for bit (two integrators).
    np.testing.assert_allclose(log.x, python_loop.x, rtol=RTOL_X, atol=0)
    np.testing.assert_allclose(log.u[:K], python_loop.u, rtol=RTOL_U, atol=1e-12)
    assert not np.array_equal(log.x, python_loop.x)


@pytest.mark.parametrize(("fmi_version", "interface"), [("3.0", "cs"), ("2.0", "me")])
def test_fmi3_and_model_exchange_closed_loops_match_the_python_plant(python_loop, fmi_version, interface):
    loop = _loop(_fmu_spec(fmi_version, interface))
    np.testing.assert_allclose(loop.x, python_loop.x, rtol=RTOL_X, atol=0)
    np.testing.assert_allclose(loop.u, python_loop.u, rtol=RTOL_U, atol=1e-12)
    # The state moved far from x0 (relative to the tolerance): the comparison has teeth.
    assert np.max(np.abs(loop.x[-1] - loop.x[0]) / np.abs(loop.x[0])) > 1e-3
