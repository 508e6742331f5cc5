"""End to end: three processes over zenoh on loopback, checked against the in-process loop."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import hand_commands, in_process, reap, start

import cosim
from cosim.cli import main as cli
from cosim.log.reader import read_log
from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD
from cosim.scenario import DEFAULT_SCENARIO, load_scenario, load_source, parse_scenario

pytestmark = pytest.mark.process

DURATION = 0.25


@pytest.fixture(scope="module")
def reference():
    """The in-process closed loop of the paper's scenario over DURATION."""
    return in_process(load_scenario(None).with_overrides({"run.duration": DURATION}))


def _cosim_run(log: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "run", "--duration", str(DURATION), "--log", str(log), "--json", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _check_log(path: Path, reference) -> None:
    log = read_log(path)
    K = len(reference.u)
    topics = {t.rsplit("/", 2)[-2] + "/" + t.rsplit("/", 1)[-1]: n for t, n in log.counts.items()}
    # Exactly one state per sample 0..K and one control and horizon per sample 0..K-1.
    assert topics == {"plant/state": K + 1, "controller/control": K, "controller/solution": K, "run/end": 1}
    assert np.array_equal(log.k, np.arange(K + 1))
    assert np.array_equal(log.x, reference.x)          # bit for bit
    assert np.array_equal(log.u, reference.u) and log.solve_time.shape == reference.solve_time.shape  # K rows
    assert np.isnan(log.by_row().u[K]).all()
    assert log.end is not None and log.end.ok and log.end.samples == K


def test_short_run_logs_the_in_process_trajectory_bit_for_bit(tmp_path, reference):
    proc = _cosim_run(tmp_path / "run.mcap")
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["ok"] and summary["samples"] == len(reference.u)
    assert summary["tracking_error"] == pytest.approx(reference.metrics.tracking_error, rel=1e-12)
    assert summary["fallbacks"] == reference.metrics.fallbacks
    _check_log(tmp_path / "run.mcap", reference)


def test_two_concurrent_runs_each_log_only_their_own(tmp_path, reference):
    procs = [_cosim_run(tmp_path / f"run{i}.mcap") for i in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    run_ids = set()
    for i, (proc, (out, err)) in enumerate(zip(procs, outs)):
        assert proc.returncode == 0, err
        summary = json.loads(out)
        run_ids.add(summary["run_id"])
        log = read_log(tmp_path / f"run{i}.mcap")
        assert log.run_id == summary["run_id"]
        assert all(topic.startswith(f"cosim/{summary['run_id']}/") for topic in log.counts)
        _check_log(tmp_path / f"run{i}.mcap", reference)
    assert len(run_ids) == 2


def test_bad_scenario_is_rejected_before_any_process_starts(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", str(tmp_path / "missing.toml"), "--log", str(tmp_path / "x.mcap")],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_kill_9_of_the_controller_stops_the_others(tmp_path):
    run_id = "kill" + os.urandom(3).hex()
    log = tmp_path / "killed.mcap"
    commands, _ = hand_commands(load_scenario(None, {"run.duration": 60}), tmp_path, run_id, log)
    procs = start(commands)
    try:
        # Wait for the run to be well under way (the recorder's progress lines).
        for line in procs["recorder"].stdout:
            if line.startswith("cosim-progress ") and json.loads(line.split(" ", 1)[1])["k"] > 300:
                break
        procs["controller"].send_signal(signal.SIGKILL)
        for node in ("plant", "recorder"):
            procs[node].wait(timeout=60)  # they stop on their own; a generous cap
            assert procs[node].returncode != 0
            err = procs[node].stderr.read()
            assert "controller node" in err and "vanished" in err, err
    finally:
        reap(procs)
    run = read_log(log)
    n = run.counts[f"cosim/{run_id}/controller/control"]
    assert n > 300
    # Every sample before the kill: states 0..n (the plant applied n controls), controls 0..n-1;
    # the controller's last control may have reached the plant but not the recorder (state n + 1).
    assert np.array_equal(run.k, np.arange(run.samples)) and run.samples in (n, n + 1, n + 2)
    assert not np.isnan(run.x).any() and not np.isnan(run.u[:n]).any()
    assert run.end is not None and not run.end.ok and "controller" in run.end.reason
    # The prefix is the in-process trajectory.
    ref = in_process(load_scenario(None).with_overrides({"run.duration": n * 1e-3}))
    assert np.array_equal(run.x[: n], ref.x[: n]) and np.array_equal(run.u[:n], ref.u[:n])


def test_a_scenario_parsed_from_text_runs_over_zenoh_as_in_process_bit_for_bit(tmp_path, reference):
    # Nodes in new interpreters (no fork): they load the scenario as resolved from a file.
    text = load_source(DEFAULT_SCENARIO).read_text(encoding="utf-8")
    scenario = parse_scenario(text, base_dir=tmp_path, name="from_text", overrides={"run.duration": DURATION})
    summary = cosim.run(scenario, log=tmp_path / "run.mcap", progress=False, fork=False)
    assert summary.ok, summary.reason
    _check_log(summary.log, reference)
    metadata = read_log(summary.log).metadata
    assert metadata[RUN_RECORD]["scenario"] == "from_text" and metadata[SCENARIO_RECORD]["toml"] == text

def test_a_real_time_summary_counts_every_state_as_solved_or_skipped(tmp_path):
    # At Ts = 1 ms on a loaded machine the controller often finds a newer state queued; whether
    # or not it did here, the states it solved and those it skipped add up to the run's samples.
    scenario = load_scenario(None, {"run.duration": 0.2, "run.mode": "realtime"})
    summary = cosim.run(scenario, log=tmp_path / "run.mcap", progress=False)
    assert summary.ok, summary.reason
    assert summary.samples + summary.skipped == 200
    assert summary.samples == int(np.count_nonzero(read_log(summary.log).controlled))
    line = f"skipped states    {summary.skipped} (real time: the controller solved a newer state instead)"
    assert (line in summary.to_text()) == (summary.skipped > 0)
    assert json.loads(summary.to_json())["skipped"] == summary.skipped


# The paper's Gaussian penalty in fast mode cuts through the disk from (40, 40); from the
# reference's start (110, 50) the path never comes near it.
@pytest.mark.parametrize("x0, enters", [([40.0, 40.0], True), ([110.0, 50.0], False)], ids=["through", "clear"])
def test_the_summary_says_in_words_which_constraint_was_entered_and_for_how_long(tmp_path, capsys, x0, enters):
    scenario = load_scenario("paper", {"run.duration": 0.2, "run.x0": x0, "controller.solver.mode": "fast"})
    summary = cosim.run(scenario, log=tmp_path / "run.mcap", progress=False)
    log = read_log(summary.log)
    inside = int(np.count_nonzero(log.constraint[log.controlled, 0] > 0))
    (disk,) = summary.metrics.constraints
    assert (disk.name, disk.violations, inside > 0) == ("disk", inside, enters)
    text = summary.to_text()
    if inside:
        assert f"disk              ENTERED: min margin {disk.margin:.3g}, {inside} samples inside" in text
    else:
        assert f"disk              kept out: min margin {disk.margin:.3g}" in text
    assert "plant             Python model plants.lotka_volterra:LotkaVolterra" in text
    # `cosim inspect` of the log says the same, in the same words and units.
    assert cli(["inspect", str(summary.log)]) == 0
    inspected = capsys.readouterr().out.splitlines()
    for label in ("disk", "solve time"):
        (line,) = [line.strip() for line in text.splitlines() if line.strip().startswith(label)]
        assert line in [printed.strip() for printed in inspected], (line, inspected)
    assert json.loads(summary.to_json())["constraints"] == [{"name": "disk", "margin": disk.margin, "violations": inside}]
