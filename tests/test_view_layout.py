"""The replay's layout read back from the .rrd, as the viewer gets it: what a person would see.

The phase plane's orientation (x2 up, as in the paper), the solve time drawn as the maximum
per pixel with Ts and the budget, log-spaced histogram bins, legends by the scenario's names
with the run named once per view, no warning on the final state, co-states after the
start's transient, and the true state's and the estimate's margins named apart. Real runs
of shipped scenarios (in process, shortened), written by ``cosim replay --save``.
"""
from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
import rerun.chunk as rrc

import cosim
from cosim.cli import main as cli
from cosim.log.reader import read_log
from cosim.view.blueprint import phase_bounds
from cosim.view.series import COSTATE_FROM

pytestmark = pytest.mark.unit

DURATION = 0.4  # [s]: 400 samples of Ts = 1 ms


def _run(tmp_path_factory, scenario: str) -> tuple[object, dict, dict, dict]:
    """The log of ``scenario`` (shortened) and its .rrd: (log, temporal columns, static columns,
    blueprint components), each columns dict by entity path, then component name."""
    root = tmp_path_factory.mktemp(scenario)
    log = cosim.simulate(cosim.load_scenario(scenario).with_overrides({"run.duration": DURATION})).save(
        root / "run.mcap", run_id="lab")
    rrd = root / "run.rrd"
    assert cli(["replay", str(log), "--save", str(rrd)]) == 0
    reader = rrc.RrdReader(str(rrd))

    def columns(store=None) -> tuple[dict, dict]:
        temporal: dict[str, dict[str, list]] = {}
        static: dict[str, dict[str, list]] = {}
        for chunk in reader.stream(store=store).to_chunks():
            batch = chunk.to_record_batch()
            target = static if chunk.is_static else temporal
            for name in batch.schema.names:
                column = batch.column(name)
                if pa.types.is_duration(column.type):
                    column = column.cast(pa.int64())
                target.setdefault(chunk.entity_path, {}).setdefault(name, []).extend(column.to_pylist())
        return temporal, static

    temporal, static = columns()
    (blueprint, _), = [columns(store) for store in reader.blueprints()]
    return read_log(log), temporal, static, blueprint


@pytest.fixture(scope="module")
def keepout(tmp_path_factory):
    return _run(tmp_path_factory, "paper_keepout")


@pytest.fixture(scope="module")
def ekf(tmp_path_factory):
    return _run(tmp_path_factory, "paper_keepout_noise_ekf")


def _views(blueprint: dict) -> dict[str, str]:
    """Each view's title to its entity path in the blueprint store."""
    return {c["ViewBlueprint:display_name"][0][0]: path for path, c in blueprint.items()
            if "ViewBlueprint:display_name" in c}


def _sorted(columns: dict, component: str) -> np.ndarray:
    order = np.argsort(columns["sample"])
    return np.array(columns[component], dtype=object)[order]


def test_the_phase_plane_is_drawn_with_x2_up_over_the_states_range(keepout):
    run, _, static, blueprint = keepout
    # Rerun's 2-D view points y down; the run's phase frame flips it, so a state with a larger
    # x2 (the disk's centre at 51.5 against the reference's at 50) is drawn higher up.
    scale = np.array(static["/lab/phase"]["Transform3D:scale"][0][0])
    np.testing.assert_array_equal(scale, [1.0, -1.0, 1.0])
    disk_y, reference_y = scale[1] * 51.5, scale[1] * 50.0
    assert disk_y < reference_y  # smaller screen y: above
    views = _views(blueprint)
    phase = views["phase plane · lab"]
    (bounds,) = blueprint[f"{phase}/VisualBounds2D"]["VisualBounds2D:range"][0]
    lo, hi = phase_bounds([run.x[:, :2], run.x_ref[:, :2]])
    np.testing.assert_allclose(bounds["x_range"], [lo[0], hi[0]])
    np.testing.assert_allclose(bounds["y_range"], [-hi[1], -lo[1]])  # the states' range, flipped
    # a grid with tick labels at round values and the states' names on the axes
    labels = static["/lab/phase/ticks"]["Points2D:labels"][0]
    assert "prey (x1) →" in labels and "predator (x2) ↑" in labels
    ticks = [float(t) for t in labels if t.replace(".", "").replace("-", "").isdigit()]
    assert ticks and all(t % 5 == 0 for t in ticks)


def test_solve_time_is_the_maximum_per_pixel_beside_Ts_and_the_budget(keepout):
    run, temporal, static, blueprint = keepout
    lines = static["/lab/solve_time"]
    assert lines["SeriesLines:aggregation_policy"][0] == [rr.components.AggregationPolicy.Max.value]
    Ts = _sorted(temporal["/lab/Ts"], "Scalars:scalars")
    budget = _sorted(temporal["/lab/budget"], "Scalars:scalars")
    assert [v[0] for v in Ts] == [1.0, 1.0]  # [ms]
    assert [v[0] for v in budget] == [0.5, 0.5]  # [controller.solver] time_budget, default Ts / 2
    views = _views(blueprint)
    contents = blueprint[f"{views['solve time [ms] · lab']}/ViewContents"]["ViewContents:query"][0]
    assert {"+ /lab/solve_time", "+ /lab/Ts", "+ /lab/budget", "+ /lab/marks/fallback"} <= set(contents)


def test_the_histogram_has_log_spaced_bins_counting_every_solve(keepout):
    run, _, static, _ = keepout
    chart = static["/lab/solve_time_histogram"]
    counts = np.array(chart["BarChart:values"][0][0]["buffer"])
    centres = np.array(chart["BarChart:abscissa"][0][0]["buffer"])
    widths = np.array(chart["BarChart:widths"][0])
    edges = np.append(centres - widths / 2, centres[-1] + widths[-1] / 2)
    np.testing.assert_allclose(np.diff(edges), np.diff(edges)[0])  # equal steps of log10(us)
    solve_us = run.solve_time * 1e6
    assert 10 ** edges[0] <= solve_us.min() and solve_us.max() <= 10 ** edges[-1]
    assert counts.sum() == run.solve_time.size
    np.testing.assert_array_equal(counts, np.histogram(solve_us, bins=10 ** edges)[0])


def test_legends_name_the_series_by_the_scenario_and_the_run_once_per_view(keepout):
    run, _, static, blueprint = keepout
    assert static["/lab/state"]["SeriesLines:names"][0] == list(run.state_names)
    assert static["/lab/control"]["SeriesLines:names"][0] == list(run.input_names)
    assert static["/lab/margin"]["SeriesLines:names"][0] == ["disk"]
    titles = list(_views(blueprint))
    assert len(titles) >= 10
    assert all(t.count("lab") == 1 for t in titles if t != "scenario")


def test_the_final_state_is_no_warning_and_marks_stand_where_the_run_fell_back(keepout):
    run, temporal, _, _ = keepout
    status = temporal["/lab/status"]
    levels, text = _sorted(status, "TextLog:level"), _sorted(status, "TextLog:text")
    assert levels[-1] == ["INFO"] and "final state" in text[-1][0]
    warned = {int(t[0].split()[0][2:]) for t, level in zip(text, levels, strict=True) if level == ["WARN"]}
    fell_back = set(np.flatnonzero(run.fallback).tolist())
    entered = set(np.flatnonzero(run.predicted_margin < 0).tolist())
    not_converged = set(np.flatnonzero(run.status != "converged").tolist())
    assert warned == fell_back | entered | not_converged
    if fell_back:
        assert sorted(temporal["/lab/marks/fallback"]["sample"]) == sorted(fell_back)
        assert sorted(temporal["/lab/phase/fallback"]["sample"]) == sorted(fell_back)


def test_the_phase_plane_shows_the_path_and_its_markers_from_the_start_to_the_cursor(keepout):
    _, _, _, blueprint = keepout
    phase = _views(blueprint)["phase plane · lab"]
    for entity in ("trajectory", "fallback", "plan_entered"):
        (ranges,) = blueprint[f"{phase}/ViewContents/overrides/lab/phase/{entity}/visualizers"][
            "VisibleTimeRanges:ranges"][0]
        assert ranges["timeline"] == "time" and ranges["range"] == {"start": None, "end": 0}, entity


def test_the_settled_co_states_start_after_the_start_transient(keepout):
    run, temporal, _, _ = keepout
    settled = temporal["/lab/costate_settled"]
    start = min(settled["time"])
    assert start == round(COSTATE_FROM * DURATION * 1e9) > 0
    assert len(settled["sample"]) == np.count_nonzero(run.t_ns >= start)


def test_an_estimator_run_names_the_true_states_and_the_estimates_margin_apart(ekf):
    run, temporal, static, _ = ekf
    assert static["/lab/margin"]["SeriesLines:names"][0] == ["disk (true state)", "disk (estimate)"]
    margins = np.array([v for v in _sorted(temporal["/lab/margin"], "Scalars:scalars")], dtype=float)
    x = run.x[: run.constraint.shape[0]]
    true = np.hypot(x[:, 0] - 100.0, x[:, 1] - 51.5) - 5.0  # the disk of the scenario, from the plant's state
    np.testing.assert_allclose(margins[: true.size, 0], true, rtol=1e-12)
    np.testing.assert_array_equal(margins[: true.size, 1], -run.constraint[:, 0])
    assert not np.allclose(margins[:, 0], margins[:, 1])


def test_a_stalled_run_is_marked_where_its_judged_stretch_starts_and_ends(tmp_path):
    from test_stalled import PARKED, former_reach

    from controller.metrics import STALL_SHARE

    log = cosim.simulate(former_reach(tmp_path).with_overrides({"run.x0": PARKED})).save(tmp_path / "parked.mcap",
                                                                                        run_id="lab")
    run = read_log(log)
    assert run.metrics.stalled
    rrd = tmp_path / "parked.rrd"
    assert cli(["replay", str(log), "--save", str(rrd)]) == 0
    marks = [c.to_record_batch() for c in rrc.RrdReader(str(rrd)).stream().to_chunks()
             if c.entity_path == "/lab/marks/stalled" and not c.is_static]
    samples = sorted(s for batch in marks for s in batch.column("sample").to_pylist())
    K = int(run.controlled.sum())
    assert samples == [K - int(np.ceil(STALL_SHARE * K)), K - 1]


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    return _run(tmp_path_factory, "motor_load_sensor")


def test_each_component_of_a_system_plant_has_its_own_entity_and_view(system):
    """The three-FMU plant: each state drawn again as its component's output, equal to the log's state,
    and the motor's torque (no state, logged as a signal) beside its current, in a view per component."""
    run, temporal, static, blueprint = system
    sources = {"motor/i": "current", "load/omega": "speed", "sensor/y": "measured"}
    drawn = {path.removeprefix("/lab/system/") for path in temporal if path.startswith("/lab/system/")}
    assert drawn == {*sources, "motor/tau"}
    for entity, state in sources.items():
        values = _sorted(temporal[f"/lab/system/{entity}"], "Scalars:scalars")
        logged = run.by_row().x[:, run.state_names.index(state)]
        np.testing.assert_array_equal(np.array([v[0] for v in values]), logged)
        variable = entity.split("/")[1]
        assert static[f"/lab/system/{entity}"]["SeriesLines:names"][0] == [f"{variable} (state {state})"]
    torque = _sorted(temporal["/lab/system/motor/tau"], "Scalars:scalars")
    np.testing.assert_array_equal(np.array([v[0] for v in torque]), run.signals[:, run.signal_names.index("motor.tau")])
    assert static["/lab/system/motor/tau"]["SeriesLines:names"][0] == ["tau"]
    views = _views(blueprint)
    for component in ("motor", "load", "sensor"):
        contents = blueprint[f"{views[f'{component} · lab']}/ViewContents"]["ViewContents:query"][0]
        assert contents == [f"+ /lab/system/{component}/**"]


def test_a_run_without_a_system_plant_has_no_component_entity_nor_view(keepout, system):
    _, temporal, static, blueprint = keepout
    assert not [p for p in (*temporal, *static) if p.startswith("/lab/system")]
    assert set(_views(system[3])) - set(_views(blueprint)) == {"motor · lab", "load · lab", "sensor · lab"}
