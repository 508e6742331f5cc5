"""The one layout of a run in Rerun, for ``cosim replay`` and the live view alike.

Left: the phase plane (trajectory up to the cursor, the state, the reference, the forbidden
region, the predicted horizon at the cursor and the horizon fan) over the solve-time
histogram. Right: states with references, tracking error, controls, co-states, solve time
with ``Ts``, the solver status (and the live viewer's own notes), the scenario.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from cosim.view.series import TIMELINE

#: A layout (re-exported for the modules above Rerun's room).
Blueprint = rrb.Blueprint
#: Entity of the live viewer's own notes (e.g. "showing every 4th sample").
VIEWER_NOTES = "viewer/notes"


def phase_bounds(xy: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    """Lower and upper corner, each (2,), of the finite points of ``xy`` (each (n, 2)), padded 5 %."""
    points = np.vstack([p for p in xy if p.size] or [np.empty((0, 2))])
    points = points[np.isfinite(points).all(axis=1)]
    if points.size == 0:
        return None
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.05 * np.maximum(hi - lo, 1.0)
    return lo - pad, hi + pad


def blueprint(names: Sequence[str], bounds: tuple[np.ndarray, np.ndarray] | None = None, *,
              estimation: bool = False) -> rrb.Blueprint:
    """The layout for runs under ``/<name>/`` for each of ``names``.

    Parameters
    ----------
    names : sequence of str
        Entity-path roots of the runs (overlaid in every view).
    bounds : (lower (2,), upper (2,)), optional
        The phase plane's visible range; None lets Rerun fit it to the data as it comes (live).
    estimation : bool
        Add the view of the estimation error (runs with a state estimator).
    """

    def under(*suffixes: str) -> list[str]:
        return [f"+ /{label}/{suffix}" for label in names for suffix in suffixes]

    trajectories = {
        f"/{label}/phase/trajectory": rrb.VisibleTimeRanges(
            timeline=TIMELINE, start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.cursor_relative()
        )
        for label in names
    }
    visual = None if bounds is None else rrb.VisualBounds2D(
        x_range=[float(bounds[0][0]), float(bounds[1][0])], y_range=[float(bounds[0][1]), float(bounds[1][1])])
    phase = rrb.Spatial2DView(name="phase plane", origin="/", contents=under("phase/**"), overrides=trajectories,
                              visual_bounds=visual)
    histogram = rrb.BarChartView(name="solve-time histogram [ms]", origin="/", contents=under("solve_time_histogram"))
    series = [
        rrb.TimeSeriesView(name="states vs reference", origin="/",
                           contents=under("state", "reference", "measured", "estimate")),
        rrb.TimeSeriesView(name="tracking error", origin="/", contents=under("error")),
        rrb.TimeSeriesView(name="controls", origin="/", contents=under("control")),
        rrb.TimeSeriesView(name="co-states (horizon start)", origin="/", contents=under("costate")),
        rrb.TimeSeriesView(name="solve time vs Ts [ms]", origin="/", contents=under("solve_time", "Ts")),
        rrb.TextLogView(name="solver status", origin="/", contents=[*under("status"), f"+ /{VIEWER_NOTES}"]),
    ]
    if estimation:
        series.append(rrb.TimeSeriesView(name="estimation error (x_est - x, 2 sigma)", origin="/",
                                         contents=under("estimation_error")))
    scenario = rrb.TextDocumentView(name="scenario", origin="/", contents=under("scenario"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(phase, histogram, row_shares=[3, 1]),
            rrb.Vertical(rrb.Grid(*series, grid_columns=2), scenario, row_shares=[4, 1]),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=False,
    )
