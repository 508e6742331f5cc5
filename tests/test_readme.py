"""The README's examples run: the model and scenario example, and the Python API."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from cosim import simulate
from cosim.scenario import parse_scenario

pytestmark = pytest.mark.process

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_model_and_scenario_example_keeps_off_the_end_stop_and_settles(tmp_path):
    (model,) = [block for block in _blocks("python") if "class Pendulum" in block]
    (tmp_path / "my_models.py").write_text(model)
    example = _blocks("toml")[0]
    scenario = parse_scenario(example, base_dir=tmp_path, name="readme")
    assert scenario.state_names == ("angle", "rate") and scenario.solver.mode == "feasible"
    result = simulate(scenario)
    assert result.metrics.fallbacks == 0
    # What the README says of it: unconstrained it swings past the end stop 0.6 rad (to about
    # 0.65); with the constraint it turns before 0.6 and settles on the reference 0.5.
    free = simulate(scenario.with_overrides({"controller.constraint": []}))
    assert free.x[:, 0].max() > 0.62
    assert result.x[:, 0].max() < 0.58
    assert result.metrics.constraint_margin > 0
    np.testing.assert_allclose(result.x[-1], [0.5, 0.0], atol=2e-3)
    assert np.all(np.abs(result.u) <= 8.0)


def test_readme_python_api_example_runs_and_its_zenoh_run_equals_the_in_process_one(tmp_path, monkeypatch, capsys):
    (example,) = [block for block in _blocks("python") if "import cosim" in block]
    monkeypatch.chdir(tmp_path)  # the log goes to ./logs
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)  # noqa: S102 - the README's own code
    res, summary, log = namespace["res"], namespace["summary"], namespace["log"]
    assert summary.ok and summary.samples == len(res.u) == 1000
    assert np.array_equal(log.u, res.u) and np.array_equal(log.x, res.x)
    # One truth per number: the same metrics from both paths (but the solve times, measured twice).
    assert dataclasses.replace(summary.metrics, solve_time=None) == dataclasses.replace(res.metrics, solve_time=None)
    assert (tmp_path / summary.log).is_file() or Path(summary.log).is_file()
