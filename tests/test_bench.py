"""``cosim bench`` at tiny sizes: table structure, numbers recomputed independently from the
MCAP logs and the closed loops, the paper's Table 3 values, the starts geometry, and Theorem
5.8's monotonicity on a case where it must hold. No timing is asserted."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import cosim
from cosim.bench.common import to_json
from cosim.bench.solver import DISK_CENTRE, DISK_RADIUS, format_solver, ring_starts, run_solver
from cosim.bench.stability import run_stability, stability_run
from cosim.bench.table3 import PAPER, format_table3, run_table3
from cosim.cli import main as cli_main
from cosim.log.reader import read_log

pytestmark = pytest.mark.cluster

TABLE3_METHODS = ["pmp", "solve_bvp", "SQP-1", "casadi-sqp-ms10"]
TABLE3_SCENARIOS = ["paper", "paper_literal_unconstrained"]


def strict_json(text: str):
    """json.loads that refuses NaN/Infinity (not JSON)."""
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def table3(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    report = run_table3(out / "logs", out / "figures", duration=0.004, methods=TABLE3_METHODS,
                        scenarios=TABLE3_SCENARIOS)
    return report, out


def test_table3_rows_logs_and_metrics_agree(table3):
    report, _ = table3
    assert [t.scenario for t in report.tables] == TABLE3_SCENARIOS
    for table in report.tables:
        assert [row.ours.method for row in table.rows] == TABLE3_METHODS
        for row in table.rows:
            r = row.ours
            assert r.samples == 4 and math.isfinite(r.tracking_error) and r.all_finite
            assert r.mean_ms > 0 and r.median_ms <= r.max_ms and r.p99_ms <= r.max_ms
            log = read_log(row.log)  # readable, and it is this run: recompute the row from it
            n = r.samples  # the log may add the final state x_K as a row without a control
            assert log.run_id == r.method and log.samples in (n, n + 1)
            error = float(np.mean(np.linalg.norm(log.x[:n] - log.x_ref[:n], axis=1)))
            assert error == pytest.approx(r.tracking_error, rel=1e-12)
            assert float(np.mean(log.solve_time[:n])) * 1e3 == pytest.approx(r.mean_ms, rel=1e-9)
            if table.scenario == "paper":
                margin = float(np.min(-log.constraint[:n].max(axis=1)))
                assert r.constraint_margin == pytest.approx(margin, rel=1e-12)
            else:
                assert r.constraint_margin == math.inf and log.constraint.shape[1] == 0
        pmp = table.rows[0].ours
        assert pmp.mean_ratio == 1.0
        for row in table.rows:
            assert row.ours.mean_ratio == pytest.approx(row.ours.mean_ms / pmp.mean_ms)


def test_table3_paper_columns_are_the_papers_table3(table3):
    report, _ = table3
    rows = {row.ours.method: row for row in report.tables[0].rows}
    assert (rows["SQP-1"].paper_mean_ms, rows["SQP-1"].paper_max_ms, rows["SQP-1"].paper_sd_ms,
            rows["SQP-1"].paper_tracking_error) == (7.2, 28.7, 1.4, 0.376)
    assert rows["pmp"].paper_column == rows["solve_bvp"].paper_column == "PMP"
    assert rows["pmp"].paper_tracking_error == 0.173 and rows["solve_bvp"].paper_mean_ms == 4.5
    assert rows["casadi-sqp-ms10"].paper_column is None and math.isnan(rows["casadi-sqp-ms10"].paper_mean_ms)
    assert set(PAPER) == {"PMP", "SQP-1", "IP-1", "NM-1", "SQP-10", "IP-10", "NM-10"}


def test_table3_text_json_and_figures(table3):
    report, out = table3
    text = format_table3(report)
    for method in TABLE3_METHODS:
        assert sum(line.startswith(f"{method} ") for line in text.splitlines()) == len(TABLE3_SCENARIOS)
    assert "machine:" in text and "OPENBLAS_NUM_THREADS=" in text and "code " in text
    data = strict_json(to_json(report))
    assert data["tables"][1]["rows"][0]["ours"]["constraint_margin"] == "inf"
    assert data["tables"][0]["rows"][2]["ours"]["method"] == "SQP-1"
    names = sorted(p.name for p in (out / "figures").iterdir())
    assert names == ["fig2_phase_plane.png", "fig3_states.png", "fig4_controls.png", "fig5_phase_plane_methods.png",
                     "fig6_solve_time_histogram.png"]
    for path in (out / "figures").iterdir():
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table3_cli_refuses_unknown_method(tmp_path, capsys):
    code = cli_main(["bench", "table3", "--methods", "pmp,SQP-3", "--scenarios", "paper", "--out", str(tmp_path)])
    assert code == 2
    assert "SQP-3" in capsys.readouterr().err


def test_bench_cli_refuses_a_negative_duration(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli_main(["bench", "solver", "--duration", "-1"])
    assert exit_.value.code == 2 and "positive number of seconds" in capsys.readouterr().err


def test_ring_starts_lie_on_their_rings():
    starts = ring_starts((10.0, 30.0), 6)
    assert starts[0] == (40.0, 40.0) and len(starts) == 13
    radii = np.linalg.norm(np.array(starts[1:]) - DISK_CENTRE, axis=1)
    np.testing.assert_allclose(radii, [10.0] * 6 + [30.0] * 6, atol=1e-5)


def test_solver_bench_at_tiny_size():
    starts = ring_starts((20.0,), 2)
    report = run_solver(duration=0.004, slow_duration=0.002, methods=["pmp", "solve_bvp"], nx_values=(2, 3),
                        steps_values=(5,), scaling_duration=0.003, starts=starts, starts_duration=0.004,
                        fresh_cache=False)
    assert [r.method for r in report.rows] == ["pmp", "solve_bvp"]
    assert [r.samples for r in report.rows] == [4, 2]  # solve_bvp capped by slow_duration
    assert all(math.isfinite(r.tracking_error) and r.all_finite for r in report.rows)
    assert [(s.nx, s.steps, s.samples) for s in report.scaling] == [(2, 5, 3), (3, 5, 3)]
    assert all(s.median_us > 0 and s.compile_s >= 0 and s.derive_s > 0 for s in report.scaling)
    assert len(report.start_runs) == 2 * len(starts)
    for summary in report.starts:
        mine = [r for r in report.start_runs if r.mode == summary.mode]
        assert summary.starts == len(starts)
        assert summary.kept_out == sum(r.min_distance >= DISK_RADIUS for r in mine)
        assert summary.worst_distance == min(r.min_distance for r in mine)
    # 4 ms from (40, 40) moves a few units at most: the distance is the start's, to rounding
    first = next(r for r in report.start_runs if r.x0 == (40.0, 40.0))
    assert 50 < first.min_distance <= float(np.linalg.norm(np.array([40.0, 40.0]) - DISK_CENTRE)) + 1e-9
    names = [t[0] for t in report.targets]
    assert "ours median <= 15 us" in names and "mean >= 50x below solve_bvp" in names
    strict_json(to_json(report))
    # a missed target says the load it was measured under, a met one does not
    targets = format_solver(report).split("targets (issue 2):\n")[1].splitlines()
    assert len(targets) == len(report.targets) and any(not met for *_, met in report.targets)  # 4 ms runs miss some
    for line, (*_, met) in zip(targets, report.targets, strict=True):
        assert line.startswith("  [met ]" if met else "  [MISS]") and ("1-min load average" in line) != met, line


def test_solver_bench_help_names_every_method_it_runs(capsys):
    with pytest.raises(SystemExit):
        cli_main(["bench", "solver", "--help"])
    text = capsys.readouterr().out
    assert "do-mpc" in text and "solve_bvp" in text and "CasADi SQP" in text


def test_stability_limsup_falls_as_p_grows(tmp_path):
    """From (2, 0.5) the loop converges; a larger P settles it faster and tighter (Theorem 5.8)."""
    report = run_stability(p_values=(1.0, 10.0, 100.0), starts=((2.0, 0.5),), duration=3.0,
                           plot=tmp_path / "stability.png")
    limsups = [r.limsup for r in report.rows]
    assert report.monotone and limsups[0] > limsups[1] > limsups[2]
    assert all(r.final_error <= r.limsup for r in report.rows)
    assert all(r.fallbacks == 0 for r in report.rows)
    assert (tmp_path / "stability.png").read_bytes()[:4] == b"\x89PNG"


def test_a_bench_run_on_a_system_plant_is_the_scenarios_own_run(tmp_path):
    """The stability bench on the three-FMU plant (opened as ``cosim run`` opens it): its error
    is that of the in-process run of the same scenario with P = p I, bit for bit."""
    row, t, error = stability_run(("motor_load_sensor", (0.0, 0.0, 0.0), 10.0, 0.2))
    scenario = cosim.load_scenario("motor_load_sensor").with_overrides(
        {"run.duration": 0.2, "run.x0": [0.0, 0.0, 0.0], "controller.P": [10.0, 10.0, 10.0]})
    run = read_log(cosim.simulate(scenario).save(tmp_path / "run.mcap", run_id="ssp"))
    np.testing.assert_allclose(t, run.t[:-1], rtol=0, atol=1e-15)  # k Ts, rounded apart
    np.testing.assert_array_equal(error, np.linalg.norm(run.x[:-1] - run.x_ref, axis=1))
    assert row.final_error == error[-1] and row.fallbacks == int(run.fallback.sum())
