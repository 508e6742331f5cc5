"""Numerical trouble in a run: a plant whose state turns NaN, an FMU whose doStep fails, a solver
that does not converge.

Plant trouble stops the run cleanly (finished log, the plant's error in the summary and in
the log's end-of-run); controller trouble is data: the run goes on, each sample's status
and fallback flag are logged. Real processes over zenoh on 127.0.0.1, real FMU, real MCAP.
"""
from __future__ import annotations

import json
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from controller import make_controller
from cosim.inprocess import closed_loop
from cosim.log.reader import read_log
from cosim.scenario import load_scenario
from plants.spec import open_plant

pytestmark = pytest.mark.process

#: The model becomes NaN from this time on [s] (a sample boundary of Ts = 1 ms, not hit exactly).
NAN_AFTER_S = 0.0505

BLOWUP_MODEL = f'''
import math

from plants.lotka_volterra import LotkaVolterra


class Blowup:
    """The paper's model until t = {NAN_AFTER_S}, NaN afterwards (a user's model gone wrong)."""

    state_names = ("prey", "predator")
    input_names = ("u_prey", "u_predator")

    def __init__(self, **params):
        self._model = LotkaVolterra(**params)

    def rhs(self, t, x, u):
        if t > {NAN_AFTER_S}:
            return [math.nan, math.nan]
        f, g = self._model.f(x), self._model.g(x)
        return [f[0] + g[0][0] * u[0], f[1] + g[1][1] * u[1]]
'''


def _paper_with(tmp_path: Path, plant: str | None = None, solver: str | None = None) -> Path:
    """The paper's scenario with its [plant] and/or [controller.solver] table replaced."""
    text = resources.files("cosim.scenario").joinpath("shipped", "paper.toml").read_text()
    if plant is not None:
        head, rest = text.split("[plant]\n", 1)
        text = head + plant.strip() + "\n\n[controller]\n" + rest.split("[controller]\n", 1)[1]
    if solver is not None:
        text = text.replace("[controller.solver]\n", "[controller.solver]\n" + solver.strip() + "\n", 1)
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def _cosim_run(scenario: Path, log: Path, duration: float) -> tuple[int, dict, str]:
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", str(scenario), "--duration", repr(duration), "--log", str(log), "--json"],
        capture_output=True, text=True, timeout=120,
    )
    return proc.returncode, json.loads(proc.stdout), proc.stderr


def _reference(scenario_path: Path, duration: float, plant=None):
    scenario = load_scenario(scenario_path).with_overrides({"run.duration": duration})
    plant = plant or open_plant(scenario.plant, scenario.base_dir)
    return closed_loop(make_controller(scenario.problem, scenario.solver), plant, scenario.x0, scenario.duration, scenario.Ts)


def _check_stopped_by_the_plant(code, summary, err, log_path, words):
    assert code == 1 and not summary["ok"]
    # The cause, said once: the nodes that only relayed the plant's end-of-run are not repeated.
    assert summary["reason"].startswith("plant: ") and "; " not in summary["reason"].split(": ", 1)[0]
    assert summary["reason"].count("the plant failed stepping") == 1 and all(w in summary["reason"] for w in words), summary["reason"]
    assert all(w in err for w in words), err
    run = read_log(log_path)  # finished: no recovery needed
    assert run.end is not None and run.end.node == "plant" and not run.end.ok
    assert all(w in run.end.reason for w in words)
    return run


def test_nan_state_of_a_python_plant_stops_the_run_cleanly(tmp_path):
    (tmp_path / "blowup.py").write_text(BLOWUP_MODEL)
    scenario = _paper_with(tmp_path, plant='''
[plant]
kind = "python"
model = "blowup.py:Blowup"
params = { alpha = 0.25, beta = 0.25, gamma = 0.008, delta = 0.008 }
rtol = 1e-10
atol = 1e-10
''')
    code, summary, err = _cosim_run(scenario, tmp_path / "run.mcap", 0.2)
    run = _check_stopped_by_the_plant(code, summary, err, tmp_path / "run.mcap", ["the plant failed stepping sample 50 (t = 0.05 s)"])
    # States 0..50 (t <= 0.05) and their controls are logged, the control under which the
    # step to t = 0.051 failed included, and equal the in-process loop on the healthy model
    # (the NaN branch is never taken before t = 0.0505).
    assert np.array_equal(run.k, np.arange(51)) and summary["samples"] == 51
    ref = _reference(_paper_with(tmp_path), 0.051)
    assert np.array_equal(run.x, ref.x[:51]) and np.array_equal(run.u, ref.u)


def test_fmu_do_step_error_names_the_fmi_call_and_status(tmp_path):
    # max_steps = 1 internal step per communication step at a tolerance the step cannot meet
    # on the first, large control: fmi2DoStep fails (a C code path of the built-in FMU).
    scenario = _paper_with(tmp_path, plant='''
[plant]
kind = "fmu"
path = "builtin:lotka_volterra"
parameters = { max_steps = 1 }
rtol = 1e-13
atol = 1e-13
''')
    loaded = load_scenario(scenario)
    plant = open_plant(loaded.plant, loaded.base_dir)
    try:
        closed_loop(make_controller(loaded.problem, loaded.solver), plant, loaded.x0, 1.0, loaded.Ts)
        failed_at = None
    except Exception as exc:  # the in-process loop meets the same FMU error
        failed_at = exc
    finally:
        plant.close()
    assert failed_at is not None and "fmi2DoStep returned fmi2Error" in str(failed_at)
    code, summary, err = _cosim_run(scenario, tmp_path / "run.mcap", 1.0)
    run = _check_stopped_by_the_plant(
        code, summary, err, tmp_path / "run.mcap", ["FMU call fmi2DoStep returned fmi2Error", "max_steps = 1"]
    )
    k = summary["samples"] - 1  # the sample whose step failed; its control is logged
    assert 0 <= k < 999 and f"sample {k} " in summary["reason"]
    assert np.array_equal(run.k, np.arange(k + 1)) and not np.isnan(run.x).any()


def test_non_converging_solver_falls_back_and_the_run_goes_on(tmp_path):
    # One Newton iteration per sample with a tolerance it cannot reach: nearly every sample
    # ends on the work budget, some without a usable root (fallback to the shifted solution).
    scenario = _paper_with(tmp_path, solver="max_iterations = 1\ntolerance = 1e-14")
    code, summary, err = _cosim_run(scenario, tmp_path / "run.mcap", 0.3)
    assert code == 0 and summary["ok"], err
    run = read_log(tmp_path / "run.mcap")
    statuses = set(run.status[:300])
    assert statuses and "converged" not in statuses and statuses <= {"max_iterations", "fallback", "non_finite"}
    assert np.isfinite(run.u[:300]).all()
    assert summary["fallbacks"] == int(np.count_nonzero(run.fallback[:300]))
    # What was logged is what the controller decided in process: statuses and controls, bit for bit.
    ref = _reference(scenario, 0.3)
    assert list(run.status[:300]) == list(ref.status)
    assert np.array_equal(run.u[:300], ref.u) and np.array_equal(run.x, ref.x)


def test_a_budget_too_small_for_the_problem_is_said_on_stderr_and_the_run_goes_on(tmp_path):
    # A budget too small for any pass: every sample but the warm-up holds the shifted plan, and
    # the controller node says once, on cosim run's stderr, which key to raise.
    scenario = _paper_with(tmp_path, solver="time_budget = 1e-9")
    code, summary, err = _cosim_run(scenario, tmp_path / "run.mcap", 0.05)
    assert code == 0 and summary["ok"], err
    said = [line for line in err.splitlines() if "budget ran out" in line]
    assert len(said) == 1 and "cosim controller:" in said[0] and "[solver] time_budget" in said[0], err
    run = read_log(tmp_path / "run.mcap")
    assert summary["fallbacks"] == int(np.count_nonzero(run.fallback)) == 49
