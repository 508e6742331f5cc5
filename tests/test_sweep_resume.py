"""Ctrl-C to a running ``cosim sweep`` keeps every finished row and log; ``--resume`` runs only
what is missing, and the table is the one an uninterrupted sweep gives (its rows are the single
runs, ``tests/test_sweep.py``)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import cosim
from cosim.sweep.results import read_results

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
X0 = [[40, 40], [30, 45], [60, 50], [50, 60], [45, 35], [35, 55], [55, 45], [65, 40], [42, 58], [38, 38]]
#: Generous caps [s]: a loaded 2-core machine starts Ray in up to tens of seconds.
FIRST_ROWS_CAP_S, STOP_CAP_S, RESUME_CAP_S = 300.0, 120.0, 600.0


def cosim_sweep(*args: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, "-m", "cosim.cli", "sweep", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kwargs)


def test_ctrl_c_keeps_the_finished_rows_and_resume_runs_only_the_missing_ones(tmp_path):
    file = tmp_path / "sweep.toml"
    file.write_text(textwrap.dedent(f"""
        scenario = "paper"
        [grid]
        "run.x0" = {X0}
        [execution]
        duration = 0.3
    """))
    root = tmp_path / "sweeps"
    sweep = cosim_sweep(str(file), "--workers", "1", "--out", str(root))
    deadline = time.monotonic() + FIRST_ROWS_CAP_S
    while not list(root.glob("*/parts/part-*.parquet")):
        assert sweep.poll() is None and time.monotonic() < deadline, sweep.communicate()
        time.sleep(0.05)
    sweep.send_signal(signal.SIGINT)
    _, err = sweep.communicate(timeout=STOP_CAP_S)
    folder = next(root.iterdir())
    assert sweep.returncode == 130 and f"cosim sweep --resume {folder}" in err, err[-3000:]
    kept = {row["run_id"]: row for row in read_results(folder)}
    assert 0 < len(kept) < len(X0) and all(row["status"] == "ok" for row in kept.values())
    assert sorted(p.stem for p in (folder / "runs").glob("*.mcap")) == sorted(kept)  # each kept row's log, no more
    assert (folder / "results.parquet").exists()

    resumed = cosim_sweep("--resume", str(folder), "--workers", "1")
    out, err = resumed.communicate(timeout=RESUME_CAP_S)
    assert resumed.returncode == 0, err
    rows = read_results(folder)
    assert [row["run_id"] for row in rows] == [f"{i:04d}" for i in range(len(X0))]
    for row in rows:
        if row["run_id"] in kept:  # not made again
            assert (row["pid"], row["wall_s"]) == (kept[row["run_id"]]["pid"], kept[row["run_id"]]["wall_s"])
        single = cosim.simulate(cosim.load_scenario("paper", {"run.duration": 0.3, "run.x0": row["run.x0"]})).metrics
        assert row["status"] == "ok" and row["log"] == f"runs/{row['run_id']}.mcap"
        assert (row["samples"], row["tracking_error"], row["constraint_margin"], row["fallbacks"]) == (
            single.samples, single.tracking_error, single.constraint_margin, single.fallbacks)
    assert len(list((folder / "runs").glob("*.mcap"))) == len(X0)
