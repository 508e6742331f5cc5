"""The one layout of a run in Rerun, for ``cosim replay`` and the live view alike.

Left: the phase plane in the paper's orientation (``x2`` up: the runs' ``L/phase`` flips
Rerun's downward ``y``, and the visual bounds here are given in that flipped frame; a grid
with tick labels and the states' names; the trajectory up to the cursor, the state, the
reference, the forbidden region, the plan at the cursor, the horizon fan, fallbacks and
plans that entered) over the solve-time histogram (log-spaced bins, drawn over
``log10(solve time / 1 us)``). Right: states with references, tracking error (and where a
run stalled), controls, the constraint margins, the co-states (a tab from
:data:`~cosim.view.series.COSTATE_FROM` of the run on, where the start's transient no
longer sets the scale, and a tab of the whole run), the solve time (the maximum per pixel)
with ``Ts``, the budget and the fallback and plan-entered markers, the solver status (and the
live viewer's own notes), the scenario.

Series are named by the scenario's names alone; each view's title names the run once
(several runs: each with its colour).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from cosim.view.components import SYSTEM
from cosim.view.series import COSTATE_FROM, PALETTE_NAMES, TIMELINE, phase_bounds

#: A layout (re-exported for the modules above Rerun's room).
Blueprint = rrb.Blueprint
#: Entity of the live viewer's own notes (e.g. "showing every 4th sample").
VIEWER_NOTES = "viewer/notes"
#: Up to this many components of a system plant get a view each side by side; more, a tab each.
COMPONENTS_SIDE_BY_SIDE = 4
__all__ = ["VIEWER_NOTES", "Blueprint", "blueprint", "phase_bounds", "phase_view", "runs_title"]


def runs_title(names: Sequence[str]) -> str:
    """The runs as a view's title names them: the one run, or each run with its colour."""
    if len(names) == 1:
        return names[0]
    return ", ".join(f"{name} ({PALETTE_NAMES[i % len(PALETTE_NAMES)]})" for i, name in enumerate(names))


def phase_view(names: Sequence[str], bounds: tuple[np.ndarray, np.ndarray] | None = None) -> rrb.Spatial2DView:
    """The phase plane of the runs under ``/<name>/`` (``bounds`` as in :func:`blueprint`).

    Each run's trajectory (one segment per sample) and its fallback and plan-entered markers
    are shown from the start to the cursor.
    """
    so_far = {
        f"/{label}/phase/{entity}": rrb.VisibleTimeRanges(
            timeline=TIMELINE, start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.cursor_relative()
        )
        for label in names for entity in ("trajectory", "fallback", "plan_entered")
    }
    # In the flipped frame of L/phase a state (x1, x2) is drawn at (x1, -x2).
    visual = None if bounds is None else rrb.VisualBounds2D(
        x_range=[float(bounds[0][0]), float(bounds[1][0])], y_range=[-float(bounds[1][1]), -float(bounds[0][1])])
    return rrb.Spatial2DView(name=f"phase plane · {runs_title(names)}", origin="/",
                             contents=[f"+ /{label}/phase/**" for label in names], overrides=so_far,
                             visual_bounds=visual)


def blueprint(names: Sequence[str], bounds: tuple[np.ndarray, np.ndarray] | None = None, *,
              estimation: bool = False, components: Sequence[str] = ()) -> rrb.Blueprint:
    """The layout for runs under ``/<name>/`` for each of ``names``.

    Parameters
    ----------
    names : sequence of str
        Entity-path roots of the runs (overlaid in every view).
    bounds : (lower (2,), upper (2,)), optional
        The phase plane's visible range in the states' coordinates (``x2`` up); None lets
        Rerun fit it to the data as it comes (live).
    estimation : bool
        Add the view of the estimation error (runs with a state estimator).
    components : sequence of str
        The components of a system plant: a view per component (side by side, or a tab
        each beyond :data:`COMPONENTS_SIDE_BY_SIDE`), its outputs under
        ``/<name>/system/<component>/`` (:mod:`cosim.view.components`).
    """
    runs = runs_title(names)

    def under(*suffixes: str) -> list[str]:
        return [f"+ /{label}/{suffix}" for label in names for suffix in suffixes]

    def titled(what: str) -> str:
        return f"{what} · {runs}"

    def plot(what: str, *suffixes: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=titled(what), origin="/", contents=under(*suffixes),
                                  plot_legend=rrb.PlotLegend(corner="RightTop"))

    phase = phase_view(names, bounds)
    histogram = rrb.BarChartView(name=titled("solve time, histogram over log10(t / 1 µs)"), origin="/",
                                 contents=under("solve_time_histogram"), plot_legend=rrb.PlotLegend(visible=False))
    costates = rrb.Tabs(
        plot(f"co-states from {COSTATE_FROM:.0%} of the run", "costate_settled"),
        plot("co-states, whole run", "costate"),
        active_tab=0,
    )
    series = [
        plot("states vs reference", "state", "reference", "measured", "estimate"),
        plot("tracking error", "error", "marks/stalled"),
        plot("controls", "control"),
        plot("margin -C (> 0: outside)", "margin"),
        costates,
        plot("solve time [ms]", "solve_time", "Ts", "budget", "marks/fallback", "marks/plan_entered"),
    ]
    if estimation:
        series.append(plot("estimation error (x_est - x, 2 sigma)", "estimation_error"))
    status = rrb.TextLogView(name=titled("solver status"), origin="/",
                             contents=[*under("status"), f"+ /{VIEWER_NOTES}"])
    scenario = rrb.TextDocumentView(name="scenario", origin="/", contents=under("scenario"))
    right = [rrb.Grid(*series, grid_columns=2), rrb.Tabs(status, scenario)]
    if components:
        # side by side below the run's series; a system of many components gets a tab each
        views = [plot(c, f"{SYSTEM}/{c}/**") for c in components]
        strip = rrb.Horizontal(*views) if len(views) <= COMPONENTS_SIDE_BY_SIDE else rrb.Tabs(*views, active_tab=0)
        right.insert(1, strip)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(phase, histogram, row_shares=[3, 2]),
            rrb.Vertical(*right, row_shares=[4, 1.5, 1] if components else [4, 1]),
            column_shares=[2, 3],
        ),
        # The views get the window: the blueprint and selection panels folded away, the time
        # panel down to its scrubber (each opens with one click).
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
    )
