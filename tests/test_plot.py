"""The paper's figures drawn from a log hold the log's data (not just "a PNG exists")."""
from __future__ import annotations

import dataclasses
import json

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.patches import Circle
from synthetic_log import CENTER, RADIUS, synth, write_run

from cosim.errors import LogError
from cosim.log.labels import run_names
from cosim.log.plot import FIGURES, OVERLAY, controls, phase_plane, solve_time_histogram, states, write_figures
from cosim.log.reader import read_log
from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("plot") / "pmp.mcap"
    write_run(str(path), synth(500), run_id="pmp")
    return read_log(path)


def test_phase_plane_draws_the_disk_reference_and_trajectory(run):
    ax = phase_plane([run]).axes[0]
    [disk] = [p for p in ax.patches if isinstance(p, Circle)]
    assert tuple(disk.center) == CENTER and disk.radius == RADIUS
    lines = {line.get_label(): line for line in ax.get_lines()}
    np.testing.assert_array_equal(np.column_stack(lines["state"].get_data()), run.x)
    np.testing.assert_array_equal(np.column_stack(lines["reference"].get_data()), run.x_ref)


def test_states_and_errors_and_controls_hold_the_log(run):
    fig = states([run])
    top, bottom = fig.axes[0], fig.axes[2]
    np.testing.assert_array_equal(top.get_lines()[0].get_ydata(), run.x[:, 0])
    np.testing.assert_array_equal(bottom.get_lines()[0].get_ydata(), run.x[:, 0] - run.x_ref[:, 0])
    fig = controls([run])
    np.testing.assert_array_equal(fig.axes[1].get_lines()[0].get_ydata(), run.u[:, 1])


def test_histogram_counts_every_sample(run):
    ax = solve_time_histogram([run]).axes[0]
    ms = run.solve_time * 1e3
    edges = np.linspace(0, np.percentile(ms, 99.5), 50)
    counts, _ = np.histogram(np.clip(ms, 0, edges[-1]), bins=edges)
    assert counts.sum() == run.samples  # the slowest samples sit in the last bin
    outline = [p for p in ax.patches if not p.get_fill()][0]
    heights = outline.get_xy()[:, 1]
    assert set(counts.tolist()) <= set(heights.tolist())
    legend = " ".join(t.get_text() for t in ax.get_legend().get_texts())
    assert f"max {ms.max():.3g} ms" in legend and f"mean {ms.mean():.3g} ms" in legend


def test_write_figures_writes_readable_pngs(tmp_path, run):
    assert [p.rsplit("/", 1)[-1] for p in write_figures([run], tmp_path / "one")] == list(FIGURES)
    paths = write_figures([run, run], tmp_path / "figs")
    # Several logs: the phase plane is the paper's Fig. 5 overlay.
    assert [p.rsplit("/", 1)[-1] for p in paths] == [OVERLAY if n == "fig2_phase_plane.png" else n for n in FIGURES]
    for path in paths:
        image = mpimg.imread(path)
        assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
        assert image[..., :3].std() > 0.01  # something is drawn
    with pytest.raises(LogError, match="no samples"):
        write_figures([], tmp_path / "none")


def test_legends_name_runs_by_scenario_and_method_and_the_off_scale_ts_is_a_legend_entry(run):
    named = dataclasses.replace(run, metadata={**run.metadata, RUN_RECORD: {"scenario": "paper", "method": "pmp"}})
    fig = phase_plane([named, run])
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "paper: pmp" in texts and "reference" in texts
    # Same scenario twice: told apart by the setting in which they differ.
    a = dataclasses.replace(named, metadata={**named.metadata, RUN_RECORD: {"scenario": "paper"}})
    resolved = a.scenario_resolved
    b_meta = {**a.metadata, SCENARIO_RECORD: {**a.metadata.get(SCENARIO_RECORD, {}), "resolved": json.dumps(
        {**resolved, "run": {**resolved.get("run", {}), "x0": [30.0, 45.0]}})}}
    assert run_names([a, dataclasses.replace(a, metadata=b_meta)]) == [
        f"paper, run.x0={resolved.get('run', {}).get('x0')}", "paper, run.x0=[30.0, 45.0]"]
    slow = dataclasses.replace(run, solve_time=run.solve_time * 0 + 5e-6)  # 5 us against Ts = 1 ms
    legend = [t.get_text() for t in solve_time_histogram([slow]).axes[0].get_legend().get_texts()]
    assert any("off scale" in text for text in legend)
    assert not [t for t in solve_time_histogram([slow]).axes[0].texts if "Ts" in t.get_text()]
