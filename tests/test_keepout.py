"""Keep-out constraints: the barrier's formula, the keep-out rule, closed loops that keep out, bad input.

The barrier is checked against its own definition and finite differences (value, slope and
curvature continuous at delta, value and slope zero at the cutoff, convex); its co-state term
-d kappa / dx through the derived field against differences of the Hamiltonian. The rule is
checked against the closed forms it documents (docs/derivation.md, "Keep-out rule"). Each
model keeps out from a few starts chosen to be hard; the paper's Gaussian enters from one of them.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from controller import make_controller
from controller.check import check_field, predicted_margin
from cosim.inprocess import closed_loop
from controller.derivation import derive
from controller.keepout import REACH_CAP, REACH_DEPTH, REACH_FLOOR, SLOPE_FACTOR, parameters_of
from controller.pmp import PMPController
from controller.problem import BarrierPenalty, QuadraticPenalty
from cosim.errors import ConfigError
from cosim.scenario import load_scenario, parse_scenario
from cosim.scenario.load import load_source, scenario_from_mapping
from plants.spec import open_plant

pytestmark = pytest.mark.cluster

MU, DELTA, CUTOFF = 1e5, 1.0, 2.0


def closed_loop_margins(scenario, starts):
    """The state's margin ``min_k -max_i C_i(x_k)`` of the closed loop from each start."""
    controller = make_controller(scenario.problem, scenario.solver)
    margins = []
    with open_plant(scenario.plant, scenario.base_dir) as plant:
        for x0 in starts:
            controller.reset()
            loop = closed_loop(controller, plant, np.array(x0, dtype=float), scenario.duration, scenario.Ts)
            margins.append(loop.metrics.constraint_margin)
    return margins


def barrier(z):
    return BarrierPenalty(lambda x: x[0], MU, DELTA, CUTOFF).value(np.asarray(z, dtype=float))


def derivative(fn, z, h=1e-6):
    return (fn(z + h) - fn(z - h)) / (2 * h)


# --- the barrier ---------------------------------------------------------------------------


def test_barrier_is_the_relaxed_log_between_delta_and_the_cutoff_and_zero_beyond():
    z = np.array([1.0, 1.3, 1.7, 2.0])
    expected = MU * (-np.log(z / CUTOFF) + z / CUTOFF - 1)
    np.testing.assert_allclose(barrier(z), expected, rtol=1e-14, atol=1e-9)
    np.testing.assert_array_equal(barrier(np.array([2.0, 2.5, 10.0])), 0.0)


def test_barrier_below_delta_is_the_quadratic_matching_value_slope_and_curvature():
    b0 = MU * (-math.log(DELTA / CUTOFF) + DELTA / CUTOFF - 1)
    b1 = MU * (1 / CUTOFF - 1 / DELTA)
    b2 = MU / DELTA**2
    z = np.array([-3.0, -0.5, 0.0, 0.4, 0.99])
    np.testing.assert_allclose(barrier(z), b0 + b1 * (z - DELTA) + 0.5 * b2 * (z - DELTA) ** 2, rtol=1e-13)


@pytest.mark.parametrize("at", [DELTA, CUTOFF])
def test_barrier_value_and_slope_are_continuous_and_curvature_too_at_delta(at):
    eps = 1e-7
    left, right = barrier(at - eps), barrier(at + eps)
    assert abs(left - right) <= 2 * eps * MU / DELTA  # no jump: at most the slope's change over 2 eps
    slope_left = derivative(barrier, at - 1e-3, 1e-6)
    slope_right = derivative(barrier, at + 1e-3, 1e-6)
    assert slope_left == pytest.approx(slope_right, rel=1e-2, abs=1e-2 * MU / CUTOFF)
    if at == CUTOFF:
        assert barrier(at) == 0.0 and abs(derivative(barrier, at - 1e-9, 1e-10)) < 1e-3 * MU
    else:
        curvature = [(barrier(at + s + 1e-4) - 2 * barrier(at + s) + barrier(at + s - 1e-4)) / 1e-8 for s in (-1e-3, 1e-3)]
        assert curvature[0] == pytest.approx(curvature[1], rel=1e-2)
        assert curvature[0] == pytest.approx(MU / DELTA**2, rel=1e-2)


def test_barrier_is_convex_and_monotone():
    z = np.linspace(-5, 5, 2001)
    values = barrier(z)
    assert np.all(np.diff(values) <= 1e-9)  # non-increasing in the slack
    assert np.all(np.diff(values, 2) >= -1e-6 * MU * (z[1] - z[0]) ** 2)  # convex


def test_barrier_costate_term_in_the_derived_field_matches_differences_of_the_hamiltonian():
    sc = load_scenario("paper_keepout")
    C = sc.problem.penalties[0].constraint
    problem = dataclasses.replace(sc.problem, penalties=(BarrierPenalty(C, MU, DELTA, CUTOFF, "disk"),))
    equations = derive(problem)
    lam = np.array([-30.0, 40.0])
    # One state in each branch: the quadratic extension (z < delta), the logarithm, beyond the cutoff.
    for distance in (5.5, 6.5, 8.0):
        x = np.array([100.0 + distance * math.cos(0.3), 51.5 + distance * math.sin(0.3)])
        check = check_field(equations, 0.2, x, lam)
        assert check.relative_error < 1e-7, (distance, check)
        without = check_field(derive(dataclasses.replace(problem, penalties=())), 0.2, x, lam)
        z = distance - 5.0
        slope = derivative(barrier, z)  # d kappa / dz, z = -C = distance - 5, dz/dx = unit radial
        radial = np.array([math.cos(0.3), math.sin(0.3)])
        np.testing.assert_allclose(check.field[2:] - without.field[2:], -slope * radial, rtol=1e-5, atol=1e-6)


def test_a_barrier_with_delta_not_below_its_cutoff_is_refused():
    with pytest.raises(ValueError, match="delta .* must be below the cutoff"):
        BarrierPenalty(lambda x: x[0], 1.0, 2.0, 2.0, "box")


# --- the rule ------------------------------------------------------------------------------


def test_the_rule_reproduces_its_documented_choice_on_the_papers_disk():
    (constraint,) = load_scenario("paper_keepout").constraints
    choice, scale = constraint.choice, constraint.choice.scale
    # The reference circle passes 10 - 1.5 = 8.5 from the disk's centre: 3.5 outside the boundary;
    # the farthest boundary point from it is 11.5 + 5 = 16.5 away.
    assert scale.clearance == pytest.approx(3.5, rel=1e-3)
    assert scale.error == pytest.approx(16.5, rel=1e-3)
    # A first-order model over a short horizon: S = 2 lmax(P) e / Tp (lmax(P) = 35, Tp = 0.01 s).
    assert scale.push == pytest.approx(2 * 35 * 16.5 / 0.01, rel=0.02)
    assert choice.slope == SLOPE_FACTOR * scale.push
    # The state moves thousands of units per second at the boundary: the reach is capped by the reference.
    assert choice.reach == REACH_CAP * scale.clearance
    assert choice.formulation == "barrier"
    assert choice.parameters == parameters_of("barrier", choice.reach, choice.slope)
    assert choice.parameters["mu"] == pytest.approx(3.5 * 1.155e5 * 2.1 / 3, rel=0.02)
    assert choice.parameters["cutoff"] == pytest.approx(2.1, rel=1e-3)
    assert choice.parameters["delta"] == choice.parameters["cutoff"] / 2


def test_a_shorter_run_or_another_start_keeps_the_controller_of_the_scenario_as_written():
    sc = load_scenario("paper_keepout")
    other = load_scenario("paper_keepout", {"run.duration": 0.05, "run.x0": [70.0, 60.0]})
    assert other.problem.penalties == sc.problem.penalties and other.solver == sc.solver


def test_the_rule_doubles_the_push_for_relative_degree_two():
    # Double integrator: the penalty reaches the input through the velocity's co-state, on
    # average over half the horizon: S = 4 lmax(P) e / Tp, twice the first-order value.
    (constraint,) = load_scenario("vehicle_obstacle").constraints
    scale = constraint.choice.scale
    assert scale.push == pytest.approx(4 * 10 * scale.error / 0.5, rel=1e-3)


def test_a_slow_models_reach_is_bounded_by_the_obstacles_depth_not_floored_at_the_clearance():
    # The unicycle moves 1 m/s: two samples of travel are 0.02 C-units, below the floor, a quarter of
    # the reference's clearance 4 (1.0, the disk's whole radius); the floor is bounded by the depth.
    (constraint,) = load_scenario("unicycle_obstacle").constraints
    choice, scale = constraint.choice, constraint.choice.scale
    assert scale.clearance == pytest.approx(4.0, rel=1e-3)
    assert scale.depth == pytest.approx(1.0, rel=1e-3)  # C = 1 - |x - c|: the radius, at the centre
    assert REACH_DEPTH * scale.depth < REACH_FLOOR * scale.clearance
    assert choice.reach == REACH_DEPTH * scale.depth
    assert any("of the obstacle's depth" in reason for reason in choice.reasons)


def test_the_depth_is_infinite_where_the_forbidden_set_has_no_far_side():
    for constraint in load_scenario("crane_swing").constraints:  # a half-space in the swing angle
        assert constraint.choice.scale.depth == math.inf


def test_barrier_parameters_have_the_chosen_slope_at_the_boundary():
    p = parameters_of("barrier", 2.0, 3e5)
    b = BarrierPenalty(lambda x: x[0], p["mu"], p["delta"], p["cutoff"])
    slope = -derivative(lambda z: b.value(np.asarray(z)), 0.0)
    assert slope == pytest.approx(3e5, rel=1e-6)
    assert b.value(np.asarray(2.0)) == 0.0


def test_the_choice_is_written_into_the_resolved_scenario_and_loads_back_unchanged():
    sc = load_scenario("paper_keepout")
    resolved = sc.resolved()
    (table,) = resolved["controller"]["constraint"]
    assert table["chosen"]["formulation"] == "barrier"
    back = scenario_from_mapping(resolved, base_dir=sc.base_dir, name="back")
    assert back.problem.penalties == sc.problem.penalties
    assert back.solver == sc.solver and back.solver.mode == "feasible"
    assert back.resolved()["controller"] == resolved["controller"]


def test_a_forced_quadratic_formulation_is_used():
    sc = load_scenario("paper_keepout", {"controller.constraint.0.formulation": "quadratic"})
    (penalty,) = sc.problem.penalties
    assert isinstance(penalty, QuadraticPenalty)
    assert penalty.margin == pytest.approx(2.1, rel=1e-3)


# --- closed loops that keep out ------------------------------------------------------------

HARD_STARTS = {
    # Straight behind the disk from the reference (the paper's Gaussian enters from the first).
    "paper_keepout": ([80.8, 51.6], [95.5, 45.0], [108.0, 52.0]),
    # On the obstacle's line to the goal, and just off it on either side.
    "vehicle_obstacle": ([0.0, 0.2, 0.0, 0.0], [2.0, 0.0, 0.5, 0.0], [2.5, 0.6, 0.8, 0.0]),
    # The load already swinging toward each limit.
    "crane_swing": ([0.0, 0.3, 0.1, 0.15], [0.0, -0.3, -0.1, -0.15]),
    # Heading at the disk's centre; the line to the goal through it; the starts the former reach (1.0) parked.
    "unicycle_obstacle": ([0.0, 0.2, 0.0], [0.0, 0.4, 0.0], [0.0, 0.371, 0.0], [0.0, 0.42, 0.0], [0.0, 0.469, 0.0]),
}
DURATIONS = {"paper_keepout": 0.3, "vehicle_obstacle": 4.0, "crane_swing": 2.0, "unicycle_obstacle": 15.0}


@pytest.mark.parametrize("name", sorted(HARD_STARTS))
def test_each_model_keeps_out_from_hard_starts(name):
    sc = load_scenario(name, {"run.duration": DURATIONS[name]})
    margins = closed_loop_margins(sc, HARD_STARTS[name])
    assert all(m > 0 for m in margins), margins


def test_the_unicycle_passes_the_disk_it_heads_at_and_reaches_its_goal():
    sc = load_scenario("unicycle_obstacle")
    controller = make_controller(sc.problem, sc.solver)
    with open_plant(sc.plant, sc.base_dir) as plant:
        for x0 in HARD_STARTS["unicycle_obstacle"]:
            controller.reset()
            loop = closed_loop(controller, plant, np.array(x0), sc.duration, sc.Ts)
            assert loop.metrics.constraint_margin > 0, x0
            assert np.linalg.norm(loop.x[-1, :2] - [10.0, 0.0]) < 0.05, (x0, loop.x[-1])


def test_the_papers_gaussian_enters_from_the_first_hard_start():
    sc = load_scenario("paper", {"run.duration": 0.3})
    (margin,) = closed_loop_margins(sc, HARD_STARTS["paper_keepout"][:1])
    assert margin < 0


def test_the_predicted_margin_is_the_fine_grid_margin_of_the_applied_horizon():
    sc = load_scenario("paper_keepout")
    controller = PMPController(sc.problem, sc.solver)
    x = np.array([95.5, 45.0])
    for k in range(30):
        result = controller.step(k * sc.Ts, x)
        x = result.x[1]
        twin = predicted_margin(controller.equations, result.t, result.x, result.lam, sc.solver.eval_substeps)
        assert controller.check_plan() == pytest.approx(twin, rel=1e-12, abs=1e-12)
        if result.predicted_fine:  # where roots competed; else on the solver grid
            assert result.predicted_margin == pytest.approx(twin, rel=1e-12, abs=1e-12)


# --- bad input -----------------------------------------------------------------------------


def edited(old: str, new: str) -> str:
    text = load_source("paper_keepout").read_text()
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize(
    "old, new, words",
    [
        ('expr = "5', 'exp = "5', "unknown key 'exp' in [[controller.constraint]] number 1; did you mean 'expr'?"),
        ('\nhold = "hard"', '\nhold = "soft"', "[[controller.constraint]] number 1 hold = 'soft' must be one of ('hard',)"),
        ('\nhold = "hard"', '\nhold = "hrad"', "did you mean 'hard'?"),
        ('\nhold = "hard"', '', "[[controller.constraint]] number 1 is missing the key 'hold'"),
        ('\nhold = "hard"', '\nhold = "hard"\nformulation = "log"', "formulation = 'log' must be one of"),
        ('expr = "5 - sqrt((x1 - 100)^2 + (x2 - 51.5)^2)"', 'expr = "5 - sqrt((x1 - 100)^2 + (x3 - 51.5)^2)"',
         "[[controller.constraint]] number 1 expr"),
        ('\nhold = "hard"', '\nhold = "hard"\nchosen = { formulation = "quadratic", weight = 1e5 }',
         "[[controller.constraint]] number 1 chosen of formulation 'quadratic' needs exactly weight, margin; missing margin"),
    ],
)
def test_bad_constraint_tables_get_one_clear_message(old, new, words):
    with pytest.raises(ConfigError) as info:
        parse_scenario(edited(old, new), base_dir=load_source("paper_keepout").parent, name="bad")
    assert words in str(info.value)


def test_a_bad_barrier_penalty_table_names_its_key():
    text = load_source("paper").read_text().replace('kind = "gaussian"', 'kind = "barrier"').replace(
        "a = 5e5\nb = 10.0", "mu = 1e5\ndelta = 3.0\ncutoff = 2.0")
    with pytest.raises(ConfigError, match=r"\[\[controller.penalty\]\] number 1: .*delta \(3.0\) must be below the cutoff"):
        parse_scenario(text, base_dir=load_source("paper").parent, name="bad")


# --- the benchmarks ------------------------------------------------------------------------


def test_constraints_bench_rows_agree_with_their_starts():
    from cosim.bench.constraints import MODELS, run_constraints, start_row, with_choices

    report = run_constraints(starts=2, seed=3, duration=0.01, models=["lotka_volterra"], own_duration=0.01)
    formulations, sampler = MODELS["lotka_volterra"]
    assert [r.formulation for r in report.rows] == [f.name for f in formulations]
    rng = np.random.default_rng(3)
    points = [sampler(rng) for _ in range(2)]
    quadratic = report.rows[0]
    assert quadratic.parameters[0]["kind"] == "quadratic" and quadratic.starts == 2
    scenario = with_choices(load_scenario("paper_keepout", {"controller.constraint.0.formulation": "quadratic"}))
    rows = [start_row(scenario, {"run.x0": x0, "run.duration": 0.01}) for x0 in points]
    assert quadratic.worst_margin == min(r.margin for r in rows)  # the same closed loops, deterministic
    assert quadratic.entered == sum(r.entered for r in rows)
    assert (quadratic.reached, quadratic.stalled) == (sum(r.reached for r in rows), sum(r.stalled for r in rows))
    assert quadratic.plan_entered_share == sum(r.plan_entered for r in rows) / sum(r.solve_time.size + 1 for r in rows)
    assert all(r.solve_time.size == 9 and r.warm_up > 0 for r in rows)  # 10 samples: the warm-up timed apart
    assert 0 < quadratic.warm_up_max_us < math.inf
    assert quadratic.max_us >= quadratic.p99_us >= quadratic.median_us > 0
    assert all(r.repeats_equal for r in rows) and quadratic.unequal_repeats == 0
    for r in rows:  # the smaller of two identical runs, sample by sample
        assert np.all(r.solve_time_min <= r.solve_time) and r.solve_time_min.shape == r.solve_time.shape
    assert quadratic.min_max_us <= quadratic.max_us


def test_constraints_bench_drives_the_unicycle_across_the_disk_to_its_goal():
    from cosim.bench.constraints import MODELS, run_constraints

    _, sampler = MODELS["unicycle"]
    rng = np.random.default_rng(11)
    y0 = np.array([sampler(rng)[1] for _ in range(200)])
    assert y0.min() < -0.8 and y0.max() > 1.2  # across the whole disk (y from -0.8 to 1.2)
    report = run_constraints(starts=2, models=["unicycle"])
    for row in report.rows:
        assert (row.starts, row.entered, row.reached, row.stalled) == (2, 0, 2, 0), row
        assert row.own["reached"] and not row.own["stalled"]


def test_table3_has_the_keep_out_row_beside_the_papers(tmp_path):
    from cosim.bench.table3 import KEEPOUT_METHOD, run_table3

    report = run_table3(tmp_path, None, duration=0.004, methods=["pmp", KEEPOUT_METHOD], scenarios=["paper"])
    (table,) = report.tables
    pmp, keepout = (row.ours for row in table.rows)
    assert keepout.method == KEEPOUT_METHOD and table.rows[1].paper_column == "PMP"
    assert keepout.samples == pmp.samples == 4


def test_cosim_check_reports_the_choice_and_why(capsys):
    from cosim.cli import main

    assert main(["check", "paper_keepout", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    (keep_out,) = report["keep_out"]
    chosen = load_scenario("paper_keepout").constraints[0].choice
    assert keep_out["name"] == "disk" and keep_out["formulation"] == chosen.formulation == "barrier"
    assert keep_out["parameters"] == pytest.approx(chosen.parameters, rel=1e-12)
    assert any("push S" in reason for reason in keep_out["reasons"]) and report["solver_mode"] == "feasible"
