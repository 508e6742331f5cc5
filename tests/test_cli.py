"""The command line's own verbs and flags: ``--version``, ``cosim scenarios``."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tomllib
from importlib import metadata

import pytest
from user_models import BRANCHY_SOURCE, PENDULUM_SCENARIO

from cosim.scenario import load_scenario, shipped_scenarios

pytestmark = pytest.mark.process


def cosim(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, timeout=60)


def test_version_is_the_installed_distributions():
    done = cosim("--version")
    assert done.returncode == 0 and done.stdout.strip() == f"cosim {metadata.version('cosim-pmp')}"


def test_scenarios_lists_every_shipped_scenario_with_its_description():
    lines = cosim("scenarios").stdout.splitlines()
    for name in shipped_scenarios():
        description = load_scenario(name).description
        assert description and any(line.split()[0] == name and line.endswith(description) for line in lines if line)


def test_a_shown_scenario_copied_to_a_file_is_the_same_scenario(tmp_path):
    text = cosim("scenarios", "--show", "stabilisation").stdout
    (tmp_path / "mine.toml").write_text(text)
    assert tomllib.loads(text)["description"] == load_scenario("stabilisation").description
    mine, shipped = load_scenario(tmp_path / "mine.toml").resolved(), load_scenario("stabilisation").resolved()
    assert {k: v for k, v in mine.items() if k != "name"} == {k: v for k, v in shipped.items() if k != "name"}
    missing = cosim("scenarios", "--show", "nope")
    assert missing.returncode == 2 and "no shipped scenario 'nope'; shipped: " in missing.stderr
    assert "paper_keepout" in missing.stderr.split("shipped: ")[1]


def test_a_model_that_cannot_be_traced_is_refused_before_any_process_starts(tmp_path):
    (tmp_path / "pendulum.py").write_text(BRANCHY_SOURCE)
    # without a keep-out constraint, whose rule would trace the model at load, as the controller does
    unconstrained = PENDULUM_SCENARIO.replace('[[controller.constraint]]\nexpr = "angle - 1.0"\nhold = "hard"\n', "")
    assert "constraint" not in unconstrained
    (tmp_path / "pendulum.toml").write_text(unconstrained)
    for verb in ("run", "check"):
        done = subprocess.run([sys.executable, "-m", "cosim.cli", verb, str(tmp_path / "pendulum.toml")],
                              capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert done.returncode == 2 and done.stdout == ""
        assert done.stderr.count("\n") == 1 and "the controller model's f(x) cannot be evaluated on symbols" in done.stderr
    assert not (tmp_path / "logs").exists()  # no node started, no log written


def test_a_reader_that_leaves_the_pipe_ends_the_verb_quietly(tmp_path):
    """`cosim inspect LOG | head`: no BrokenPipeError traceback, the status of a filter killed by SIGPIPE."""
    from cosim.inprocess import simulate

    log = simulate(load_scenario("paper", {"run.duration": 0.01})).save(tmp_path / "run.mcap")
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first line: every write fails
    try:
        done = subprocess.run([sys.executable, "-m", "cosim.cli", "inspect", str(log)], stdout=write,
                              stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write)
    assert done.returncode == 128 + signal.SIGPIPE and done.stderr == "", done.stderr
