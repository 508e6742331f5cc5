"""Bad input to ``cosim run``: refused before any process starts, with one message naming the problem.

The loader's checks are tested in tests/test_scenario*.py; here the whole command is run
on each bad scenario in one child interpreter that records, through Python's audit hooks
(``subprocess.Popen``, ``os.posix_spawn``, ``os.fork``, ``os.exec``), whether any node
process was started. Each case must exit with status 2, print exactly one ``cosim run: error:``
line naming the problem (and the fix where there is one), start nothing and write no log.
"""
from __future__ import annotations

import json
import subprocess
import sys
from importlib import resources

import pytest

pytestmark = pytest.mark.process

PAPER = resources.files("cosim.scenario").joinpath("shipped", "paper.toml").read_text()
FMU_PLANT = '[plant]\nkind = "fmu"\npath = "builtin:lotka_volterra"\n'

#: name -> (text replaced in the paper's scenario, replacement, words the message must hold)
CASES: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "misspelt key": ("horizon_steps = 10", "horizon_step = 10", ("horizon_step", "horizon_steps")),
    "misspelt table": ("[run]", "[runn]", ("runn", "run")),
    "Q of the wrong shape": ("Q = [10.0, 35.0]", "Q = [10.0, 35.0, 1.0]", ("Q",)),
    "x0 of the wrong shape": ("x0 = [40.0, 40.0]", "x0 = [40.0]", ("x0",)),
    "Ts zero": ("Ts = 0.001", "Ts = 0.0", ("Ts",)),
    "Ts negative": ("Ts = 0.001", "Ts = -0.001", ("Ts",)),
    "Tp not a multiple of Ts": ("horizon_steps = 10", "horizon = 0.0105", ("horizon", "multiple")),
    "missing model file": ('model = "plants.lotka_volterra:LotkaVolterra"\nparams', 'model = "nowhere.py:Model"\nparams',
                           ("nowhere.py", "does not exist")),
    "missing FMU": ('[plant]\nkind = "python"', '[plant]\nkind = "fmu"\npath = "missing.fmu"\n[unused]\nkind = "python"',
                    ("missing.fmu",)),
    "unknown state in a constraint": ("(x2 - 51.5)", "(x3 - 51.5)", ("x3",)),
    "unknown FMU variable": ('[plant]\nkind = "python"', FMU_PLANT + 'states = { prey = "x9", predator = "x2" }\n[unused]\nkind = "python"',
                             ("x9",)),
    "FMU mapping of the wrong size": ('[plant]\nkind = "python"',
                                      FMU_PLANT + 'states = { prey = "x1", predator = "x2", third = "x1" }\n[unused]\nkind = "python"',
                                      ("controller's 2 states", "'third'")),
}

_CHILD = r'''
import json, os, sys
spawned = []
def hook(event, args):
    # Node processes only: importing fmpy runs `ldconfig -p` (ctypes.util.find_library).
    if event in ("subprocess.Popen", "os.posix_spawn", "os.exec", "os.spawn") and "cosim.cli" in str(args):
        spawned.append(event)
    elif event in ("os.fork", "os.system"):
        spawned.append(event)
sys.addaudithook(hook)
import contextlib, io
from cosim.cli import main
results = {}
for name, path, log in json.loads(sys.argv[1]):
    spawned.clear()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["run", path, "--log", log, "--duration", "0.01"])
    results[name] = {"code": code, "stderr": err.getvalue(), "spawned": list(spawned), "log": os.path.exists(log)}
print(json.dumps(results))
'''


def _strip_unused(text: str) -> str:
    """Drop the renamed old [plant] table's body (its keys belong to the python plant)."""
    if "[unused]" not in text:
        return text
    head, rest = text.split("[unused]\n", 1)
    return head + "\n[controller]\n" + rest.split("[controller]\n", 1)[1]


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory) -> dict[str, dict]:
    d = tmp_path_factory.mktemp("bad")
    jobs = []
    for name, (old, new, _) in CASES.items():
        assert PAPER.count(old) >= 1, f"{name}: {old!r} not in paper.toml"
        path = d / (name.replace(" ", "_") + ".toml")
        path.write_text(_strip_unused(PAPER.replace(old, new, 1)))
        jobs.append((name, str(path), str(d / (name.replace(" ", "_") + ".mcap"))))
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(jobs)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


@pytest.mark.parametrize("name", list(CASES))
def test_bad_scenario_is_refused_before_any_process_starts(outcomes, name):
    result = outcomes[name]
    lines = result["stderr"].strip().splitlines()
    assert result["code"] == 2, result
    assert len(lines) == 1 and lines[0].startswith("cosim run: error: "), lines
    assert all(word in lines[0] for word in CASES[name][2]), lines[0]
    assert result["spawned"] == [] and not result["log"]


def test_the_audit_hook_sees_a_process_start(tmp_path):
    """The check above would notice a start: a good scenario's run is seen starting its nodes."""
    good = tmp_path / "good.toml"
    good.write_text(PAPER)
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps([("good", str(good), str(tmp_path / "g.mcap"))])],
                          capture_output=True, text=True, timeout=120)
    result = json.loads(proc.stdout.splitlines()[-1])["good"]
    # Three node starts: forked from cosim run ("os.fork") or new interpreters ("subprocess.Popen").
    assert result["code"] == 0 and result["log"] and len(result["spawned"]) == 3, result["spawned"]
