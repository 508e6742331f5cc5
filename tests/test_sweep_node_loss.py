"""A worker node lost mid-sweep: Ray runs its task again on another node, and the table says so
(``attempts`` 2), with the same row as an undisturbed run."""
from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray on 127.0.0.1 only; read when Ray is imported

import textwrap  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import psutil  # noqa: E402
import pytest  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402
from ray_tasks import computing, executing_tasks  # noqa: E402

import cosim  # noqa: E402
from cosim.sweep import run_sweep  # noqa: E402

pytestmark = pytest.mark.cluster

#: Generous caps [s]: Ray and its workers start slowly on a loaded 2-core machine.
FIRST_ROW_CAP_S, SWEEP_CAP_S = 300.0, 600.0


#: A run takes the node down with it only if it is in flight when the node goes: a run can end
#: in the moment between seeing it busy and removing the node; then the sweep is made again.
#: Runs of 20 s (about 1 s of work each; with 5 s runs, 0.3 s of work, a quiet machine saw all
#: three attempts miss, and with 1 s runs a suite beside two CPU burners), and the node goes
#: only while its worker computes (:func:`ray_tasks.computing`): a worker that has just ended
#: its task still bears the task's title for a moment.
ATTEMPTS = 3


def _sweep_losing_a_node(folder) -> tuple[list[dict], str]:
    """The rows of a 6-run sweep over two 1-CPU nodes, one of which is killed while it runs one; and its id."""
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    try:
        doomed = cluster.add_node(num_cpus=1)
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        file = folder / "sweep.toml"
        file.write_text(textwrap.dedent("""
            scenario = "paper"
            [grid]
            "run.x0" = [[40, 40], [30, 45], [60, 50], [50, 60], [45, 35], [35, 55]]
            [execution]
            duration = 20.0
            logs = "none"
        """))
        root = folder / "sweeps"
        results = []
        sweep = threading.Thread(target=lambda: results.append(run_sweep(file, address=cluster.address, root=root)))
        sweep.start()
        deadline = time.monotonic() + FIRST_ROW_CAP_S
        # A run has finished (its part is written), and the doomed node is in the middle of one.
        while not (list(root.glob("*/parts/part-*.parquet")) and computing(workers := executing_tasks(doomed))):
            assert sweep.is_alive() and time.monotonic() < deadline
            time.sleep(0.01)
        # The node goes as a machine does, its workers with it: a worker that outlived its raylet
        # for a moment could still hand its result to the driver, and nothing would be lost.
        cluster.remove_node(doomed, allow_graceful=False)
        for worker in workers:
            try:
                worker.kill()
            except psutil.Error:
                pass  # gone with its raylet already
        sweep.join(timeout=SWEEP_CAP_S)
        (result,) = results
        return result.rows, doomed.node_id
    finally:
        cluster.shutdown()


def test_a_run_on_a_lost_node_is_retried_elsewhere_and_its_row_counts_two_attempts(tmp_path, capsys):
    for attempt in range(ATTEMPTS):
        folder = tmp_path / f"attempt-{attempt}"
        folder.mkdir()
        rows, doomed = _sweep_losing_a_node(folder)
        # Ray's own report of the lost node (its raylet log, which Ray's listener prints through
        # sys.stdout) goes to the sweep folder, not the terminal. Python's streams, not the file
        # descriptors: the test's own cluster lives in this process and writes to fd 2 as a node
        # goes (gRPC's "Got goaway" lines; once, in a full suite, a line naming the raylet), which
        # a sweep joining a cluster from a terminal does not host.
        (sweep,) = (folder / "sweeps").iterdir()
        assert (sweep / "ray.log").is_file()
        out, err = capsys.readouterr()
        assert "raylet" not in out.lower() and "raylet" not in err.lower(), (out + err)[-3000:]
        assert [row["status"] for row in rows] == ["ok"] * 6, [(row["run_id"], row["message"]) for row in rows]
        retried = [row for row in rows if row["attempts"] > 1]
        if retried:
            break
    assert retried and all(row["node_id"] != doomed for row in retried)
    for row in retried:
        single = cosim.simulate(cosim.load_scenario("paper", {"run.duration": 20.0, "run.x0": row["run.x0"]}))
        assert (row["samples"], row["tracking_error"]) == (single.metrics.samples, single.metrics.tracking_error)
