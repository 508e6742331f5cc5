"""A run that keeps out but stops approaching its reference is reported as stalled: by
:class:`controller.metrics.RunMetrics` on constructed trajectories, and end to end by the run
summary, ``cosim inspect``, the Python API and a sweep's table, on a unicycle that parks in
front of a disk under the keep-out rule's former reach (1.0, the disk's radius)."""
from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray on 127.0.0.1 only; read when Ray is imported

import dataclasses  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import cosim  # noqa: E402
from controller.keepout import parameters_of  # noqa: E402
from controller.metrics import AT_REFERENCE, STALL_PROGRESS, STALL_SHARE, RunMetrics  # noqa: E402
from cosim.cli import main as cli  # noqa: E402
from cosim.scenario import load_scenario  # noqa: E402
from cosim.sweep import run_sweep  # noqa: E402
from cosim.sweep.driver import sweep_spec  # noqa: E402
from cosim.sweep.engine import Engine  # noqa: E402
from cosim.sweep.results import read_table  # noqa: E402

pytestmark = pytest.mark.cluster

K = 100
#: The start the former reach parked (tests/test_keepout.py), and one it did not.
PARKED, PASSES = [0.0, 0.42, 0.0], [0.0, -0.6, 0.0]


def metrics_of(distance: np.ndarray, constraint: float = -0.5) -> RunMetrics:
    """RunMetrics of a point on a line at ``distance`` (K,) from a reference at 0, a constraint
    at ``constraint`` everywhere (<= 0: kept out)."""
    x = np.asarray(distance, dtype=float)[:, None]
    return RunMetrics.of(x, np.zeros_like(x), np.full((x.shape[0], 1), constraint), np.full(x.shape[0], 1e-5),
                         np.zeros(x.shape[0], dtype=bool), np.full(x.shape[0], "converged"), constraint_names=["disk"])


def parked_until_the_end(at: float) -> np.ndarray:
    """Approaches from 10 to ``at`` over the first half, then stays there."""
    return np.concatenate([np.linspace(10.0, at, K // 2), np.full(K - K // 2, at)])


def test_a_run_that_stops_short_of_its_reference_is_stalled():
    m = metrics_of(parked_until_the_end(6.7))
    assert m.stalled and not m.at_reference and m.final_error == 6.7
    assert "progress          STALLED: kept out, but stopped, no closer to the reference over the last 20% of the " \
           "run; it ends 6.7 away" in m.in_words


def test_a_run_still_approaching_or_at_its_reference_is_not_stalled():
    last = int(np.ceil(STALL_SHARE * K))
    closest = 6.0
    # Over its last 20 % it comes closer than the closest before by a bit more than the stated fraction...
    creeping = np.concatenate([np.linspace(10.0, closest, K - last),
                               np.full(last, closest * (1 - 1.5 * STALL_PROGRESS))])
    assert not metrics_of(creeping).stalled
    # ... by a bit less: stalled.
    creeping[-last:] = closest * (1 - 0.5 * STALL_PROGRESS)
    assert metrics_of(creeping).stalled
    # Stopped, but at the reference (within the stated fraction of the largest distance).
    done = metrics_of(parked_until_the_end(0.9 * AT_REFERENCE * 10.0))
    assert done.at_reference and not done.stalled
    assert "progress          not stalled: ends at the reference (0.9 away)" in done.in_words


def test_a_run_that_moves_without_coming_closer_is_not_stalled():
    # Circling its reference at a distance of 5 (as a vehicle speeding up from rest moves while
    # its distance to a goal at rest grows): no closer, but not stopped.
    angle = np.linspace(0.0, 2 * np.pi, K)
    circling = 5.0 * np.column_stack([np.cos(angle), np.sin(angle)])
    on_circle = RunMetrics.of(circling, np.zeros_like(circling), np.full((K, 1), -0.5), np.full(K, 1e-5),
                              np.zeros(K, dtype=bool), np.full(K, "converged"))
    assert not on_circle.stalled and not on_circle.at_reference
    stopped = circling.copy()
    stopped[K // 2:] = stopped[K // 2]  # the same, stopped halfway round
    assert RunMetrics.of(stopped, np.zeros_like(stopped), np.full((K, 1), -0.5), np.full(K, 1e-5),
                         np.zeros(K, dtype=bool), np.full(K, "converged")).stalled


def test_only_a_run_that_kept_out_is_judged():
    distance = parked_until_the_end(6.7)
    assert not metrics_of(distance, constraint=0.1).stalled  # it entered: reported as ENTERED instead
    x = distance[:, None]
    without = RunMetrics.of(x, np.zeros_like(x), np.zeros((K, 0)), np.full(K, 1e-5), np.zeros(K, dtype=bool),
                            np.full(K, "converged"))
    assert not without.stalled and not any(line.startswith("progress") for line in without.in_words)
    assert not metrics_of(distance[:5]).stalled  # too short to judge


def former_reach(tmp_path) -> cosim.Scenario:
    """unicycle_obstacle with the keep-out rule's former reach 1.0 (the same slope), as a file."""
    slope = load_scenario("unicycle_obstacle").constraints[0].choice.slope
    chosen = ", ".join(f"{k} = {v!r}" for k, v in parameters_of("barrier", 1.0, slope).items())
    text = load_scenario("unicycle_obstacle").source_text.replace(
        'hold = "hard"', f'hold = "hard"\nchosen = {{ formulation = "barrier", {chosen} }}')
    path = tmp_path / "unicycle_former_reach.toml"
    path.write_text(text)
    return load_scenario(path)


def test_a_parked_run_is_stalled_in_the_summary_inspect_and_the_python_api(tmp_path, capsys):
    scenario = former_reach(tmp_path).with_overrides({"run.x0": PARKED})
    summary = cosim.run(scenario, log=tmp_path / "parked.mcap", progress=False)
    assert summary.ok, summary.reason
    m = summary.metrics
    assert m.violations == 0 and m.stalled and m.final_error > 5.0
    text = summary.to_text()
    assert text.startswith(f"run {summary.run_id} completed but STALLED: ") and "progress          STALLED" in text
    assert json.loads(summary.to_json())["stalled"] is True
    assert cli(["inspect", summary.log]) == 0
    (line,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("progress")]
    assert line.startswith("progress          STALLED: kept out") and line in text
    inprocess = cosim.simulate(scenario).metrics  # the same loop, bit for bit: the same verdict
    assert dataclasses.replace(inprocess, solve_time=m.solve_time) == m
    # The keep-out rule's reach of today passes the disk from the same start and reaches the goal.
    passes = cosim.simulate(load_scenario("unicycle_obstacle", {"run.x0": PARKED})).metrics
    assert passes.violations == 0 and passes.at_reference and not passes.stalled


def test_a_sweeps_table_and_summary_name_the_stalled_run(tmp_path, capsys):
    scenario = former_reach(tmp_path)
    spec = sweep_spec(scenario.source, {"run.x0": [PARKED, PASSES]})
    with Engine(workers=2):
        result = run_sweep(spec, root=tmp_path / "sweeps")
    assert [(r["status"], r["stalled"], r["at_reference"]) for r in result.rows] == [("ok", True, False),
                                                                                     ("ok", False, True)]
    assert read_table(result.folder).schema.field("stalled").type == "bool"
    assert cli(["inspect", str(result.folder)]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"sweep {result.folder.name}: 2 runs (2 ok (1 of them STALLED))")
    assert re.search(r"^  STALLED 0000 \(run.x0=\[0, 0.42, 0\]\): kept out, but stopped approaching", text, re.M)
    assert cli(["inspect", str(result.folder), "--json", "--where", "stalled=true"]) == 0
    assert [json.loads(line)["run_id"] for line in capsys.readouterr().out.splitlines()] == ["0000"]
