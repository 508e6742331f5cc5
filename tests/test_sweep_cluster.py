"""``cosim sweep`` on a two-node Ray cluster on this machine (127.0.0.1): runs land on both
nodes and every log reaches the driver's folder; the same through Ray Client (``ray://``); a sweep
left early (Ctrl-C) ends its tasks on every node."""
from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray on 127.0.0.1 only; read when Ray is imported

import _thread  # noqa: E402
import textwrap  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import psutil  # noqa: E402
import pytest  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402
from ray_tasks import executing_tasks  # noqa: E402

from cosim.log.reader import read_log  # noqa: E402
from cosim.service.transport import free_port  # noqa: E402
from cosim.sweep import run_sweep  # noqa: E402
from cosim.sweep.engine import Engine  # noqa: E402

pytestmark = pytest.mark.cluster

SWEEP = """
    scenario = "paper"
    [grid]
    "run.x0" = [[40, 40], [30, 45], [60, 50], [50, 60], [45, 35], [35, 55]]
    [execution]
    duration = 0.05
"""


@pytest.fixture(scope="module")
def cluster():
    port = free_port()
    two = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False,
                                                         "ray_client_server_port": port})
    two.add_node(num_cpus=1)
    two.wait_for_nodes()
    yield two, port
    two.shutdown()


def check_rows_and_logs(result, runs: int) -> set[str]:
    assert [row["status"] for row in result.rows] == ["ok"] * runs
    for row in result.rows:
        log = read_log(result.folder / row["log"])  # in the driver's folder, whichever node ran it
        assert log.run_id == row["run_id"] and log.samples == 51
        assert np.array_equal(log.x[0], row["run.x0"])
    assert sorted(p.name for p in (result.folder / "runs").iterdir()) == [f"{row['run_id']}.mcap" for row in result.rows]
    return {row["node_id"] for row in result.rows}


def test_runs_land_on_both_nodes_and_every_log_reaches_the_drivers_folder(cluster, tmp_path):
    two, _ = cluster
    (tmp_path / "sweep.toml").write_text(textwrap.dedent(SWEEP))
    result = run_sweep(tmp_path / "sweep.toml", address=two.address, root=tmp_path / "sweeps")
    nodes = check_rows_and_logs(result, 6)
    assert nodes == {two.head_node.node_id, *(node.node_id for node in two.worker_nodes)}


def test_a_sweep_through_ray_client(cluster, tmp_path):
    _, port = cluster
    (tmp_path / "sweep.toml").write_text(textwrap.dedent(SWEEP).replace(
        '"run.x0" = [[40, 40], [30, 45], [60, 50], [50, 60], [45, 35], [35, 55]]', '"run.x0" = [[40, 40], [30, 45]]'))
    result = run_sweep(tmp_path / "sweep.toml", address=f"ray://127.0.0.1:{port}", root=tmp_path / "sweeps")
    check_rows_and_logs(result, 2)


def alive(processes: list[psutil.Process]) -> list[psutil.Process]:
    """Those still running (a zombie has ended: only its exit status waits to be read)."""
    def running(process: psutil.Process) -> bool:
        try:
            return process.is_running() and process.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    return [p for p in processes if running(p)]


def test_a_sweep_left_early_ends_its_tasks_on_every_node(cluster):
    two, _ = cluster
    seen: list[list[psutil.Process]] = []

    def ctrl_c_once_both_nodes_run_a_task() -> None:
        deadline = time.monotonic() + 300
        nodes = [two.head_node, *two.worker_nodes]
        while len(tasks := [task for node in nodes for task in executing_tasks(node)]) < 2 \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        seen.append(tasks)
        _thread.interrupt_main()  # what Ctrl-C does: KeyboardInterrupt in the main thread

    threading.Thread(target=ctrl_c_once_both_nodes_run_a_task, daemon=True).start()
    with pytest.raises(KeyboardInterrupt), Engine(address=two.address) as engine:
        for _ in engine.map_unordered(time.sleep, [[600.0], [600.0]]):  # two tasks that would run 10 min
            pass
    assert len(seen[0]) == 2
    deadline = time.monotonic() + 120
    while alive(seen[0]) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(seen[0]), [p.cmdline() for p in alive(seen[0])]


def test_a_driver_without_the_clusters_token_gets_one_line_and_no_folder(cluster, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    two, _ = cluster
    (tmp_path / "sweep.toml").write_text(textwrap.dedent(SWEEP))
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(tmp_path / "no-token"),  # the token is not where it says
           "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", str(tmp_path / "sweep.toml"), "--address",
                           two.address, "--out", str(tmp_path / "sweeps")], capture_output=True, text=True, env=env,
                          timeout=300)
    assert done.returncode == 2 and done.stdout == "", done.stderr
    assert done.stderr.startswith(f"cosim sweep: error: cannot join the Ray cluster at {two.address}: "
                                  "AuthenticationError: ") and done.stderr.count("\n") == 1, done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "sweeps").exists()
