"""The README's scenario example is a valid scenario (examples are run by the tests)."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
from user_models import PENDULUM_SOURCE

from controller import make_controller
from cosim.scenario import parse_scenario

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_scenario_example_loads_and_controls(tmp_path):
    example = re.findall(r"```toml\n(.*?)```", README.read_text(), flags=re.S)[0]
    (tmp_path / "my_models.py").write_text(PENDULUM_SOURCE)
    scenario = parse_scenario(example, base_dir=tmp_path, name="readme")
    assert scenario.state_names == ("angle", "rate")
    assert scenario.solver.mode == "feasible"
    result = make_controller(scenario.problem, scenario.solver).step(0.0, scenario.x0)
    assert result.status == "converged"
    assert -5.0 <= result.u[0] <= 5.0
    # The soft constraint 0.3 - angle <= 0 is active at x0 = 0.5: the control pushes the angle up.
    np.testing.assert_array_less(0.0, result.x[-1, 0] - result.x[0, 0] + 1e-9)


def test_readme_python_api_example_runs_and_its_zenoh_run_equals_the_in_process_one(tmp_path, monkeypatch, capsys):
    (example,) = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    monkeypatch.chdir(tmp_path)  # the log goes to ./logs
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)  # noqa: S102 - the README's own code
    res, summary, log = namespace["res"], namespace["summary"], namespace["log"]
    assert summary.ok and summary.samples == len(res.u) == 1000
    assert np.array_equal(log.u[:-1], res.u) and np.array_equal(log.x, res.x)
    # One truth per number: the same metrics from both paths (but the solve times, measured twice).
    assert dataclasses.replace(summary.metrics, solve_time=None) == dataclasses.replace(res.metrics, solve_time=None)
    assert (tmp_path / summary.log).is_file() or Path(summary.log).is_file()
