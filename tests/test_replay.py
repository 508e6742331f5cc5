"""Replay to Rerun: the .rrd passes Rerun's verifier and reads back with one row per sample."""
from __future__ import annotations

import socket
import subprocess

import numpy as np
import pyarrow as pa
import pytest
import rerun.chunk as rrc
from synthetic_log import CENTER, RADIUS, synth, write_run

from cosim.cli import main as cli
from cosim.log.reader import read_log
from cosim.view.replay import labels

pytestmark = pytest.mark.process

PER_SAMPLE = ("state", "reference", "error", "control", "costate", "solve_time", "iterations", "status",
              "phase/trajectory", "phase/state", "phase/reference_point", "phase/horizon")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay")
    a, b = root / "pmp.mcap", root / "sqp.mcap"
    write_run(str(a), synth(400, seed=1), run_id="pmp")
    write_run(str(b), synth(250, seed=2), run_id="sqp")
    return a, b


def _rows(path) -> tuple[dict[str, int], dict[str, dict[str, list]], list]:
    """Rows per temporal entity, the temporal columns by entity, and the blueprint stores."""
    reader = rrc.RrdReader(str(path))
    rows: dict[str, int] = {}
    columns: dict[str, dict[str, list]] = {}
    static: dict[str, dict[str, list]] = {}
    for chunk in reader.store().stream().to_chunks():
        batch = chunk.to_record_batch()
        target = static if chunk.is_static else columns
        for name in batch.schema.names:
            column = batch.column(name)
            if pa.types.is_duration(column.type):  # to_pylist would round ns to us timedeltas
                column = column.cast(pa.int64())
            target.setdefault(chunk.entity_path, {}).setdefault(name, []).extend(column.to_pylist())
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    columns["__static__"] = static  # type: ignore[assignment]
    return rows, columns, reader.blueprints()


def test_replay_save_verifies_and_reads_back_one_row_per_sample(tmp_path, logs):
    out = tmp_path / "both.rrd"
    assert cli(["replay", str(logs[0]), str(logs[1]), "--save", str(out)]) == 0
    verify = subprocess.run(["rerun", "rrd", "verify", str(out)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr
    rows, columns, blueprints = _rows(out)
    assert blueprints, "the .rrd carries our layout"
    for label, samples in (("pmp", 400), ("sqp", 250)):
        for entity in PER_SAMPLE:
            assert rows[f"/{label}/{entity}"] == samples, entity
        assert rows[f"/{label}/Ts"] == 2
    run = read_log(logs[0])
    state = columns["/pmp/state"]
    order = np.argsort(state["sample"])
    np.testing.assert_array_equal(np.array(state["Scalars:scalars"])[order], run.x)
    # the duration timeline is k * Ts in integer ns
    np.testing.assert_array_equal(np.sort(state["time"]), run.t_ns)
    horizon = columns["/pmp/phase/horizon"]
    k = horizon["sample"].index(123)
    # 2D positions are float32 in Rerun
    np.testing.assert_array_equal(np.array(horizon["LineStrips2D:strips"][k][0], dtype=np.float32),
                                  run.x_hat[123].astype(np.float32))
    error = np.array(columns["/pmp/error"]["Scalars:scalars"])[np.argsort(columns["/pmp/error"]["sample"])]
    rows = run.by_row()
    np.testing.assert_allclose(error[:, 2], np.linalg.norm(rows.x - rows.x_ref, axis=1), rtol=1e-12)
    forbidden = columns["__static__"]["/pmp/phase/forbidden"]
    np.testing.assert_array_equal(forbidden["Ellipses2D:centers"][0], [CENTER])
    np.testing.assert_array_equal(forbidden["Ellipses2D:half_sizes"][0], [[RADIUS, RADIUS]])
    bars = columns["__static__"]["/pmp/solve_time_histogram"]["BarChart:values"]
    counts = np.array(bars[0][0]["buffer"])
    assert counts.sum() == 400  # every sample in some bin
    both = np.concatenate([run.solve_time, read_log(logs[1]).solve_time]) * 1e6  # [us]
    edges = np.logspace(np.floor(np.log10(both.min())), np.ceil(np.log10(both.max())), 41)  # shared, log-spaced
    np.testing.assert_array_equal(counts, np.histogram(run.solve_time * 1e6, bins=edges)[0])


def test_replay_png_writes_the_figures(tmp_path, logs):
    assert cli(["replay", str(logs[0]), "--png", str(tmp_path / "png")]) == 0
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == [
        "fig2_phase_plane.png", "fig3_states.png", "fig4_controls.png", "fig6_solve_time_histogram.png"]


def test_labels_are_unique():
    runs = [type("R", (), {"run_id": r})() for r in ("a", "a", "b", "")]
    assert labels(runs) == ["a", "a_2", "b", "run"]


def test_replay_of_a_truncated_log_fails_clearly(tmp_path, logs, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(logs[0].read_bytes()[:-64])
    assert cli(["replay", str(cut), "--save", str(tmp_path / "x.rrd")]) == 2
    assert "cosim recover" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_replay_serve_accepts_connections_on_loopback(logs):
    grpc_port, web_port = _free_port(), _free_port()
    child = subprocess.Popen(["cosim", "replay", str(logs[0]), "--serve", "--port", str(grpc_port),
                              "--web-port", str(web_port)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().startswith(f"serving rerun+http://127.0.0.1:{grpc_port}/proxy")
        for port in (grpc_port, web_port):
            with socket.create_connection(("127.0.0.1", port), timeout=10):
                pass
    finally:
        child.kill()
        child.wait(timeout=10)
        child.stdout.close()
