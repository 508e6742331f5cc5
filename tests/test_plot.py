"""The paper's figures drawn from a log hold the log's data (not just "a PNG exists")."""
from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.patches import Circle
from synthetic_log import CENTER, RADIUS, synth, write_run

from cosim.errors import LogError
from cosim.log.plot import FIGURES, controls, phase_plane, solve_time_histogram, states, write_figures
from cosim.log.reader import read_log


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
    paths = write_figures([run, run], tmp_path / "figs")
    assert [p.rsplit("/", 1)[-1] for p in paths] == list(FIGURES)
    for path in paths:
        image = mpimg.imread(path)
        assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
        assert image[..., :3].std() > 0.01  # something is drawn
    with pytest.raises(LogError, match="no samples"):
        write_figures([], tmp_path / "none")
