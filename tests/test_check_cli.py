"""``cosim check`` on shipped scenarios and on a user's own model file."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from user_models import (
    DOUBLE_INTEGRATOR_SCENARIO,
    DOUBLE_INTEGRATOR_SOURCE,
    OSCILLATOR_MODEL,
    OSCILLATOR_SCENARIO,
    OSCILLATOR_SLAVE,
    PENDULUM_SOURCE,
)

from cosim import cli
from cosim.scenario import shipped_scenarios

from plants.fmu import build_fmu

pytestmark = pytest.mark.process


def run_check(*args: str) -> tuple[int, dict]:
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "check", *args, "--json"],
                          capture_output=True, text=True, timeout=120)
    return done.returncode, json.loads(done.stdout) if done.stdout else {}


def test_check_passes_on_the_paper_scenario():
    code, report = run_check()
    assert code == 0 and report["ok"]
    assert report["costate_vs_dJ"] < 1e-5 and report["field_vs_dH"] < 1e-5
    assert report["x0"] == [40.0, 40.0]


def test_check_runs_on_a_users_model_file(tmp_path):
    (tmp_path / "pendulum.py").write_text(PENDULUM_SOURCE)
    (tmp_path / "pendulum.toml").write_text(textwrap.dedent('''
        [controller]
        model = "pendulum.py:Pendulum"
        params = { damping = 0.2 }
        Ts = 0.01
        horizon_steps = 20
        Q = [10, 1]
        R = [0.1]
        P = [10, 1]
        x_ref = ["0", "0"]
        u_min = [-5]
        u_max = [5]

        [run]
        x0 = [0.5, 0.0]
        duration = 1.0
    '''))
    code, report = run_check(str(tmp_path / "pendulum.toml"))
    assert code == 0, report
    assert report["costate_vs_dJ"] < 1e-5


def test_check_opens_the_plant_and_checks_a_plant_swap(tmp_path):
    code, report = run_check("--plant", "fmu:builtin:lotka_volterra")
    assert code == 0 and report["plant"].startswith("FMU builtin:lotka_volterra (FMI 2.0 CS)")
    assert "prey <- x1" in report["plant"] and "u_predator <- u2" in report["plant"]
    fmu = tmp_path / "lv.fmu"
    shutil.copy(build_fmu("lotka_volterra"), fmu)
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "check", "--plant", f"fmu:{fmu}"],
                          capture_output=True, text=True, timeout=120)
    # The FMU's variables are x1, x2, u1, u2: nothing is bound by position; the message says what to write.
    assert done.returncode == 2 and "no variable named 'prey'" in done.stderr
    # no FMU variable has a controller name's stem, so the template pairs none and says to check
    assert 'states = { prey = "?", predator = "?" }' in done.stderr and "then run cosim check" in done.stderr


def oscillator_files(tmp_path):
    """The oscillators' FMU (built by pythonfmu), the controller's model file and the scenario, in tmp_path."""
    (tmp_path / "slave.py").write_text(OSCILLATOR_SLAVE)
    build = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(tmp_path / "slave.py"),
                            "-d", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert build.returncode == 0, build.stderr
    (tmp_path / "oscillators.py").write_text(OSCILLATOR_MODEL)
    scenario = tmp_path / "oscillators.toml"
    scenario.write_text(OSCILLATOR_SCENARIO)
    return scenario


def test_the_suggested_fmu_mapping_pairs_by_name_stem_and_check_steps_the_plant_against_the_model(tmp_path):
    scenario = oscillator_files(tmp_path)
    cwd = dict(capture_output=True, text=True, timeout=120, cwd=tmp_path)
    refused = subprocess.run([sys.executable, "-m", "cosim.cli", "check", str(scenario)], **cwd)
    assert refused.returncode == 2 and "no variable named 'x0'" in refused.stderr
    # declared x[0], x[1], v[0], v[1]; the controller's order is x0, v0, x1, v1: paired by stem, not position
    assert 'states = { x0 = "x[0]", v0 = "v[0]", x1 = "x[1]", v1 = "v[1]" }' in refused.stderr
    assert 'inputs = { u0 = "u[0]", u1 = "u[1]" }' in refused.stderr
    # the README's mapping example is this suggestion
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    (example,) = [b for b in re.findall(r"```toml\n(.*?)```", readme, flags=re.S) if "oscillators.fmu" in b]
    assert all(line in refused.stderr for line in example.splitlines() if line.startswith(("states", "inputs")))
    template = refused.stderr[refused.stderr.rindex("[plant]\n"):].strip()
    # pasted in place of the scenario's [plant], the template checks ok: one step of the FMU is the model's
    scenario.write_text(OSCILLATOR_SCENARIO.replace('[plant]\nkind = "fmu"\npath = "Oscillators.fmu"\n', template + "\n"))
    code, report = run_check(str(scenario))
    assert code == 0 and report["ok"] and report["plant_vs_model"] < 1e-6, report
    assert "x0 <- x[0], v0 <- v[0], x1 <- x[1], v1 <- v[1]" in report["plant"]
    # the mapping by declaration order (the template before) runs, but check flags it and fails
    by_order = OSCILLATOR_SCENARIO.replace(
        'path = "Oscillators.fmu"\n',
        'path = "Oscillators.fmu"\nstates = { x0 = "x[0]", v0 = "x[1]", x1 = "v[0]", v1 = "v[1]" }\n'
        'inputs = { u0 = "u[0]", u1 = "u[1]" }\n')
    scenario.write_text(by_order)
    code, report = run_check(str(scenario))
    assert code == 1 and not report["ok"] and report["plant_vs_model"] > 0.5, report
    assert report["costate_vs_dJ"] < 1e-5  # the derivation itself is right: only the plant check fails
    text = subprocess.run([sys.executable, "-m", "cosim.cli", "check", str(scenario)], **cwd)
    line = next(line for line in text.stdout.splitlines() if line.startswith("plant vs model"))
    assert "MISMATCH" in line and "check the [plant] states and inputs mapping" in line
    assert text.stdout.rstrip().endswith("FAILED: plant vs model 1.47e+00 >= 0.1")


def check_in_process(capsys, *args: str) -> tuple[int, dict]:
    code = cli.main(["check", *args, "--json"])
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("name", shipped_scenarios())
def test_check_passes_on_every_shipped_scenario(name, capsys):
    code, report = check_in_process(capsys, name)
    assert code == 0 and report["ok"] and report["failed"] == [], report
    assert report["plant_vs_model"] < 0.1


def test_check_is_right_under_input_saturation(tmp_path, capsys):
    (tmp_path / "double_integrator.py").write_text(DOUBLE_INTEGRATOR_SOURCE)
    (tmp_path / "di.toml").write_text(DOUBLE_INTEGRATOR_SCENARIO)
    code, report = check_in_process(capsys, str(tmp_path / "di.toml"))
    assert code == 0 and report["ok"], report
    # on the solver's own grid (2 RK4 steps per Ts of 0.5 s, u* saturated at first) the co-state and the
    # cost's gradient differ by the grid's error, 5.9e-4; a finer grid takes it below the threshold
    grids = report["costate_grids"]
    assert grids[0]["substeps"] == 2 and grids[0]["costate_vs_dJ"] > 1e-4
    assert grids[-1]["costate_vs_dJ"] == report["costate_vs_dJ"] < 1e-7
    assert report["lam0"] == pytest.approx(report["dJ_dx0"], rel=1e-7)
    # the crane's bound: the same, at 6.1e-5 on its solver's grid
    code, report = check_in_process(capsys, "crane_swing")
    assert report["costate_grids"][0]["costate_vs_dJ"] > 1e-5 > report["costate_vs_dJ"]
