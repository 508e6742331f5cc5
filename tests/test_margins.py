"""The true state's margin and that of what the controller solved from named apart, in
``cosim inspect`` and the run summary.

Runs of shipped scenarios (in process, shortened): with an EKF the controller logs ``C`` of
its estimate, with noise and no estimator ``C`` of the measurement; the true state's margin
is the disk's, computed here from the plant's states.
"""
from __future__ import annotations

import numpy as np
import pytest

import cosim
from cosim.log.inspect import format_summary, summarize
from cosim.log.margins import named_metrics, true_constraint
from cosim.log.reader import read_log
from cosim.service.summary import summarize as summarize_run

pytestmark = pytest.mark.unit

CENTER, RADIUS = (100.0, 51.5), 5.0  # the disk of paper_keepout*.toml


def _log(tmp_path_factory, scenario: str):
    root = tmp_path_factory.mktemp(scenario)
    sc = cosim.load_scenario(scenario).with_overrides({"run.duration": 0.4})
    return cosim.simulate(sc).save(root / "run.mcap", run_id="lab")


@pytest.fixture(scope="module")
def ekf(tmp_path_factory):
    return _log(tmp_path_factory, "paper_keepout_noise_ekf")


@pytest.fixture(scope="module")
def exact(tmp_path_factory):
    return _log(tmp_path_factory, "paper_keepout")


def _disk_margin(x: np.ndarray) -> float:
    return float((np.hypot(x[:, 0] - CENTER[0], x[:, 1] - CENTER[1]) - RADIUS).min())


def test_the_true_states_margin_is_the_disks_on_the_plants_state_and_differs_from_the_estimates(ekf):
    run = read_log(ekf)
    x = run.x[: run.constraint.shape[0]]
    np.testing.assert_allclose(true_constraint(run)[:, 0], RADIUS - np.hypot(x[:, 0] - 100.0, x[:, 1] - 51.5),
                               rtol=1e-12)
    true, estimate = named_metrics(run).constraints
    assert (true.name, estimate.name) == ("disk (true state)", "disk (estimate)")
    assert true.margin == pytest.approx(_disk_margin(x), rel=1e-12)
    assert estimate.margin == float(-run.constraint[:, 0].max())
    assert abs(true.margin - estimate.margin) > 1e-3  # the estimate is not the state


def test_inspect_and_the_summary_print_both_margins_by_name(ekf):
    run = read_log(ekf)
    true, estimate = named_metrics(run).constraints
    inspect = format_summary(summarize(run))
    summary = summarize_run("lab", "plant", ekf, {}, {}, {}, 1.0, False).to_text()
    for text in (inspect, summary):
        assert f"disk (true state) kept out: min margin {true.margin:.3g}" in text
        assert f"disk (estimate)   kept out: min margin {estimate.margin:.3g}" in text


def test_a_run_solving_from_a_noisy_measurement_names_the_measureds_margin(tmp_path_factory):
    run = read_log(_log(tmp_path_factory, "paper_noise"))
    true, measured = named_metrics(run).constraints
    assert (true.name, measured.name) == ("disk (true state)", "disk (measured)")
    assert true.margin == pytest.approx(_disk_margin(run.x[:-1]), rel=1e-12)
    y = run.y[:-1]
    assert measured.margin == pytest.approx(_disk_margin(y), rel=1e-12)  # C of what the controller got


def test_a_run_given_the_true_state_keeps_its_one_margin(exact):
    run = read_log(exact)
    assert true_constraint(run) is None
    (disk,) = named_metrics(run).constraints
    assert disk.name == "disk" and disk.margin == pytest.approx(_disk_margin(run.x[:-1]), rel=1e-9)
    assert f"disk              kept out: min margin {disk.margin:.3g}" in format_summary(summarize(run))
