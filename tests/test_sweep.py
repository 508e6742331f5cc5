"""``cosim sweep`` on a real local Ray: a grid's rows are the single runs bit for bit, a seed
gives the same table twice, a failing run is a row, a spec error starts nothing.

One local Ray (2 CPUs, loopback only) is shared by the module; starting Ray costs seconds.
"""
from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray on 127.0.0.1 only; read when Ray is imported

import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import textwrap  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ray  # noqa: E402

import cosim  # noqa: E402
import cosim.sweep.select as select  # noqa: E402
import cosim.sweep.worker as worker  # noqa: E402
from controller.metrics import RunMetrics  # noqa: E402
from cosim.cli import main as cli_main  # noqa: E402
from cosim.errors import ConfigError  # noqa: E402
from cosim.log.reader import read_log  # noqa: E402
from cosim.sweep import make_plan, open_sweep, parse_sweep, run_sweep  # noqa: E402
from cosim.sweep.engine import Engine  # noqa: E402
from cosim.sweep.results import metric_fields, read_table  # noqa: E402
from cosim.sweep.worker import RunTask, make_run  # noqa: E402

pytestmark = pytest.mark.cluster

#: Columns that do not depend on timing or placement.
DETERMINISTIC = ("run_id", "index", "status", "samples", "tracking_error", "constraint_margin", "violations",
                 "fallbacks", "not_converged", "statuses", "constraints")

BLOWUP_MODEL = textwrap.dedent('''
    import math

    from plants.lotka_volterra import LotkaVolterra


    class Blowup:
        """The paper's model until t = nan_after, NaN afterwards (a user's model gone wrong)."""

        state_names = ("prey", "predator")
        input_names = ("u_prey", "u_predator")

        def __init__(self, nan_after=1e9, **params):
            self.nan_after = nan_after
            self._model = LotkaVolterra(**params)

        def rhs(self, t, x, u):
            if t > self.nan_after:
                return [math.nan, math.nan]
            f, g = self._model.f(x), self._model.g(x)
            return [f[0] + g[0][0] * u[0], f[1] + g[1][1] * u[1]]
''')


@pytest.fixture(scope="module")
def local_ray():
    with Engine(workers=2):  # the sweeps below use this Ray; it stops at the end of the module
        yield


def sweep_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_a_spec_error_is_refused_with_the_scenarios_message_before_anything_starts(tmp_path, capsys):
    root = tmp_path / "sweeps"
    with pytest.raises(ConfigError) as unknown:
        open_sweep(parse_sweep('scenario = "paper"\n[grid]\n"run.duraton" = [1.0]\n', tmp_path), root=root)
    with pytest.raises(ConfigError) as direct:
        cosim.load_scenario("paper", {"run.duraton": 1.0})
    assert str(direct.value) in str(unknown.value) and "did you mean 'duration'" in str(unknown.value)
    with pytest.raises(ConfigError) as shape:
        open_sweep(parse_sweep('scenario = "paper"\n[grid]\n"run.x0" = [[40, 40], [1, 2, 3]]\n', tmp_path),
                   root=root)
    with pytest.raises(ConfigError) as direct:
        cosim.load_scenario("paper", {"run.x0": [1, 2, 3]})
    assert str(direct.value) in str(shape.value) and "run.x0=[1, 2, 3]" in str(shape.value)
    with pytest.raises(ConfigError, match="empty"):
        parse_sweep('scenario = "paper"\n[grid]\n"run.x0" = []\n', tmp_path)
    with pytest.raises(ConfigError, match="unknown key 'sampels' in \\[random\\]; did you mean 'samples'"):
        parse_sweep('scenario = "paper"\n[random]\nsampels = 3\nseed = 1\n"run.x0" = { uniform = [0, 1] }\n',
                    tmp_path)
    file = sweep_file(tmp_path, 'scenario = "paper"\n[grid]\n"run.duraton" = [1.0]\n')
    assert cli_main(["sweep", str(file), "--out", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cosim sweep: error: [grid] run.duraton=1.0: unknown key 'duraton' in [run]")
    assert not root.exists() and not ray.is_initialized()  # no folder, no Ray, no task


def test_the_readmes_sweep_file_plans_every_grid_point_with_every_sample(tmp_path):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    text = re.search(r"## Sweeps.*?```toml\n(.*?)```", readme, re.S).group(1)
    spec = parse_sweep(text.replace("samples = 200", "samples = 2"), tmp_path)
    plan = make_plan(spec)
    assert len(plan.runs) == 3 * 2 * 2 and not any(run.invalid for run in plan.runs)
    assert plan.keys == ("run.x0", "controller.P", "controller.R", "plant.params.alpha")
    assert [run.values["run.x0"] for run in plan.runs[:4]] == [[40, 40]] * 4
    assert plan.runs[0].values["controller.R"] == plan.runs[2].values["controller.R"]  # the same draws per point


@pytest.fixture(scope="module")
def grid(local_ray, tmp_path_factory):
    """A 2 x 2 grid sweep (x0, P) of 0.02 s runs, every log kept: its file and result."""
    tmp_path = tmp_path_factory.mktemp("grid")
    file = sweep_file(tmp_path, """
        scenario = "paper"
        [grid]
        "run.x0" = [[40, 40], [30, 45]]
        "controller.P" = [[10, 35], [100, 350]]
        [execution]
        duration = 0.02
    """)
    return file, run_sweep(file, root=tmp_path / "sweeps")


def test_a_grid_sweeps_rows_and_logs_are_the_single_runs_bit_for_bit(grid):
    file, result = grid
    assert [r["run_id"] for r in result.rows] == ["0000", "0001", "0002", "0003"]
    assert [(r["run.x0"], r["controller.P"]) for r in result.rows] == [
        ([40.0, 40.0], [10.0, 35.0]), ([40.0, 40.0], [100.0, 350.0]),
        ([30.0, 45.0], [10.0, 35.0]), ([30.0, 45.0], [100.0, 350.0])]
    for row in result.rows:
        single = cosim.simulate(cosim.load_scenario("paper", {"run.duration": 0.02, "run.x0": row["run.x0"],
                                                              "controller.P": row["controller.P"]}))
        log = read_log(result.folder / row["log"])
        assert row["status"] == "ok" and row["attempts"] == 1 and row["node_ip"] == "127.0.0.1"
        assert np.array_equal(log.x, single.x) and np.array_equal(log.u, single.u)
        expected = {k: v for k, v in metric_fields(single.metrics).items() if not k.startswith("solve_time")}
        assert len(expected) == len(dataclasses.fields(RunMetrics)) - 1  # every metric but the timing
        for key, value in expected.items():  # NaN (a metric this run has not) equals NaN here
            assert row[key] == value or (value != value and row[key] != row[key]), key
    table = read_table(result.folder)  # the Parquet file holds the same rows
    assert table.num_rows == 4 and table.column("tracking_error").to_pylist() == [r["tracking_error"]
                                                                                 for r in result.rows]
    assert (result.folder / "sweep.toml").read_text() == file.read_text()


def test_replay_plot_and_inspect_take_a_sweep_folder_and_its_where(grid, tmp_path, capsys):
    _, result = grid
    folder = str(result.folder)
    chosen = [r for r in result.rows if r["controller.P"] == [100.0, 350.0]]
    assert select.sweep_logs(folder, ["controller.P=[100, 350]"]) == [result.folder / r["log"] for r in chosen]
    assert cli_main(["plot", folder, "--where", "controller.P=[100, 350]", "--out", str(tmp_path / "two")]) == 0
    assert (tmp_path / "two" / "fig5_phase_plane_overlay.png").exists()  # the chosen runs overlaid
    assert cli_main(["plot", folder, "--where", "run.x0=[30, 45]", "--where", "controller.P=[10, 35]",
                     "--out", str(tmp_path / "one")]) == 0
    assert (tmp_path / "one" / "fig2_phase_plane.png").exists()  # both conditions: one run
    assert cli_main(["replay", folder, "--where", "tracking_error>0", "--save", str(tmp_path / "all.rrd")]) == 0
    assert (tmp_path / "all.rrd").stat().st_size > 0
    capsys.readouterr()
    assert cli_main(["inspect", folder, "--json", "--where", "status=ok", "--where", "run.x0=[40, 40]"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["run_id"] for r in rows] == ["0000", "0001"]
    assert cli_main(["inspect", folder]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"sweep {result.folder.name}: 4 runs (4 ok)") and "cosim replay " in text
    assert cli_main(["plot", folder, "--where", "status=failed", "--out", str(tmp_path / "none")]) == 2
    assert "no row matches --where" in capsys.readouterr().err


@pytest.mark.parametrize("plant", [None, "fmu:builtin:lotka_volterra"])
def test_a_worker_reuses_its_solver_and_plant_and_the_run_is_unchanged(tmp_path, plant):
    overrides = {"run.duration": 0.02} | ({"plant": plant} if plant else {})
    sc = cosim.load_scenario("paper", overrides)
    tasks = [RunTask(f"r{i}", "paper", sc.source_text, str(sc.base_dir), sc.overrides + (("run.x0", x0),),
                     "inprocess", "all") for i, x0 in enumerate(([40, 40], [30, 45], [40, 40]))]
    first = make_run(tasks[0])
    opened = list(worker._PLANTS.values())  # noqa: SLF001 - the worker's cache is what is tested
    second, again = make_run(tasks[1]), make_run(tasks[2])
    assert second.built is False and again.built is False  # built at most once (the first may hit an earlier build)
    assert list(worker._PLANTS.values()) == opened  # noqa: SLF001 - the same plant (FMU unpacked once), reset
    path = tmp_path / "again.mcap"
    path.write_bytes(again.log)
    fresh = cosim.simulate(sc)
    assert np.array_equal(read_log(path).x, fresh.x)
    assert again.metrics.tracking_error == first.metrics.tracking_error == fresh.metrics.tracking_error


def test_noise_seeds_with_an_estimator_reuse_the_worker_and_equal_cosim_simulate(tmp_path):
    sc = cosim.load_scenario("paper_noise_ekf", {"run.duration": 0.02})
    for seed in (0, 1, 0):  # the plant (its noise streams) and the EKF reset between runs
        overrides = sc.overrides + (("plant.noise.seed", seed),)
        outcome = make_run(RunTask(f"s{seed}", "paper_noise_ekf", sc.source_text, str(sc.base_dir), overrides,
                                   "inprocess", "all"))
        path = tmp_path / f"s{seed}.mcap"
        path.write_bytes(outcome.log)
        single = cosim.simulate(cosim.load_scenario("paper_noise_ekf", dict(overrides)))
        log = read_log(path)
        assert np.array_equal(log.x, read_log(single.save(tmp_path / "single.mcap")).x)
        assert outcome.metrics.tracking_error == single.metrics.tracking_error


def test_a_random_sweep_with_the_same_seed_gives_the_same_table(local_ray, tmp_path):
    file = sweep_file(tmp_path, """
        scenario = "paper"
        [random]
        samples = 3
        seed = 7
        "run.x0" = { uniform = [[20, 30], [80, 70]] }
        [execution]
        duration = 0.01
        logs = "none"
    """)
    one = run_sweep(file, root=tmp_path / "a")
    two = run_sweep(file, root=tmp_path / "b")
    drawn = np.random.default_rng(7).uniform([20, 30], [80, 70], size=(3, 2))
    assert [r["run.x0"] for r in one.rows] == drawn.tolist()
    assert [[r[c] for c in DETERMINISTIC + ("run.x0",)] for r in one.rows] == \
        [[r[c] for c in DETERMINISTIC + ("run.x0",)] for r in two.rows]
    assert all(r["log"] == "" for r in one.rows) and not list((one.folder / "runs").iterdir())


def test_a_failing_run_and_a_refused_draw_are_rows_and_the_sweep_goes_on(local_ray, tmp_path):
    (tmp_path / "blowup.py").write_text(BLOWUP_MODEL)
    file = sweep_file(tmp_path, f"""
        scenario = "paper"
        [grid]
        "plant" = ["python:{tmp_path / 'blowup.py'}:Blowup"]
        "plant.params.nan_after" = [1.0, 0.0105]
        [random]
        samples = 4
        seed = 3
        "controller.Ts" = {{ choice = [0.001, -0.001] }}
        [execution]
        duration = 0.02
        logs = "failed"
    """)
    result = run_sweep(file, root=tmp_path / "sweeps")
    rows = result.rows
    assert len(rows) == 8
    draws = np.random.default_rng(3).integers(0, 2, size=4)
    for row in rows:
        sample = row["index"] % 4
        if draws[sample] == 1:  # Ts = -0.001: refused by the scenario's validation, never run
            assert row["status"] == "invalid" and "Ts" in row["message"] and row["samples"] == 0
        elif row["plant.params.nan_after"] < 1:
            assert row["status"] == "failed" and "failed on [0.01, 0.011] s" in row["message"] and row["log"] == ""
        else:
            assert row["status"] == "ok" and row["samples"] == 20 and math.isfinite(row["tracking_error"])
    assert {r["status"] for r in rows} == {"ok", "failed", "invalid"}


def test_a_cosim_mode_sweep_runs_the_three_zenoh_processes_and_logs_the_same_trajectory(local_ray, tmp_path):
    file = sweep_file(tmp_path, """
        scenario = "paper"
        [grid]
        "run.x0" = [[30, 45]]
        [execution]
        mode = "cosim"
        duration = 0.01
    """)
    (row,) = run_sweep(file, root=tmp_path / "sweeps").rows
    single = cosim.simulate(cosim.load_scenario("paper", {"run.duration": 0.01, "run.x0": [30, 45]}))
    assert row["status"] == "ok" and row["samples"] == 10 and row["tracking_error"] == single.metrics.tracking_error
    log = read_log(tmp_path / "sweeps" / next((tmp_path / "sweeps").iterdir()).name / row["log"])
    assert np.array_equal(log.x, single.x)


@pytest.mark.parametrize("foreign, rooms", [
    ("ray", ["cosim/sweep/engine.py"]), ("pyarrow", ["cosim/sweep/results.py"]),
    ("rich", ["cosim/service/console.py", "cosim/sweep/progress.py"]),  # a run's display, a sweep's
])
def test_each_foreign_library_of_sweeps_stays_in_its_module(foreign, rooms):
    import ast

    root = Path(__file__).resolve().parents[1]
    users = []
    for path in sorted((root / "cosim").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 else [])
            if any(name.split(".")[0] == foreign for name in names):
                users.append(str(path.relative_to(root)))
    assert sorted(set(users)) == rooms


def test_an_address_where_no_cluster_listens_is_refused_at_once_in_one_line_leaving_no_folder(tmp_path):
    import socket
    import subprocess
    import sys

    with socket.socket() as probe:  # a port nothing listens on: bound, then closed
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    file = sweep_file(tmp_path, 'scenario = "paper"\n[grid]\n"run.x0" = [[40, 40]]\n[execution]\nduration = 0.01\n')
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}", "localhost"):
        done = subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", str(file), "--address", address,
                               "--out", str(tmp_path / "sweeps")], capture_output=True, text=True, timeout=120)
        assert done.returncode == 2 and done.stdout == "" and done.stderr.count("\n") == 1, done.stderr
        assert done.stderr.startswith("cosim sweep: error: ")
        assert "no Ray cluster answers at" in done.stderr or "is not HOST:PORT" in done.stderr
        assert not (tmp_path / "sweeps").exists()  # no empty sweep folder


def test_rows_are_written_by_a_timer_when_no_further_row_comes(tmp_path):
    import time

    from cosim.sweep.results import FLUSH_S, ResultWriter, read_results

    writer = ResultWriter(tmp_path, {})
    single = cosim.simulate(cosim.load_scenario("paper", {"run.duration": 0.01}))
    row = {"run_id": "0000", "index": 0, "status": "ok", "message": "", "attempts": 1, "wall_s": 0.1,
           "node_id": "n", "node_ip": "127.0.0.1", "pid": 1, "built": True, "log": "",
           **metric_fields(single.metrics)}
    writer.add(row)  # the first row: written at once
    assert [r["run_id"] for r in read_results(tmp_path)] == ["0000"]
    writer.add({**row, "run_id": "0001", "index": 1})  # one more right after, then nothing: a driver waiting
    deadline = time.monotonic() + 30 * FLUSH_S         # on a long run, or killed now (a generous cap; the
    while len(read_results(tmp_path)) < 2:             # timer writes it within FLUSH_S)
        assert time.monotonic() < deadline, "the row was not written without a further row"
        time.sleep(0.05)
    assert [r["run_id"] for r in read_results(tmp_path)] == ["0000", "0001"]
    writer.finish()
    assert len(list((tmp_path / "parts").glob("part-*.parquet"))) == 2  # finish found nothing left to write
