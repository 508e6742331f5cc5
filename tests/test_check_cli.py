"""``cosim check`` on shipped scenarios and on a user's own model file."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

from user_models import PENDULUM_SOURCE

from plants.fmu import build_fmu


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
    assert 'states = { prey = "x1", predator = "x2" }' in done.stderr
