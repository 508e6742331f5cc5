"""Rows of a run as Rerun columns: the entities of one run, sent in batches with ``send_columns``.

A :class:`RunSeries` is fed rows in sample order, all at once (``cosim replay``) or in
batches as they arrive (the live view); both give the same rows per entity, because each
batch is sent with the same code and what spans batches (the phase-plane segment back to
the previous sample, the horizon fan, the histogram, the grid, the first and last ``Ts``
row) is kept here. Entities of a run ``L``, on two timelines, ``time`` (a duration from
``k Ts``, integer ns) and ``sample`` (``k``), one row per sample unless noted:

- ``L/state``, ``L/reference``, ``L/error`` (``x - x_ref`` per state, then the norm),
  ``L/control``, ``L/costate`` (``lam`` at the horizon start), ``L/costate_settled`` (the
  same from :data:`COSTATE_FROM` of the run on, where the start's transient no longer sets
  the scale), ``L/margin`` (``-C_i``: > 0 outside), ``L/solve_time`` [ms] (drawn as the
  maximum per pixel), ``L/iterations``, ``L/status`` (text log: a warning for a sample not
  converged, a fallback or a plan that entered, none for the final state);
  ``L/Ts`` and ``L/budget`` [ms] (two rows: first and last sample);
- markers: ``L/marks/fallback``, ``L/marks/plan_entered`` (at the sample's solve time),
  ``L/marks/stalled`` (where a stalled run's last stretch starts and ends, at its distance
  to the reference; sent at the end);
- with measurements and an estimator: ``L/measured`` (what the controller received),
  ``L/estimate``, ``L/estimation_error`` (``x_est - x`` and ``2 sqrt(P_ii)``),
  ``L/phase/estimate``, ``L/phase/measured``; ``L/margin`` then holds each constraint of
  the true state and of what the controller solved from (:mod:`cosim.log.margins`);
- ``L/phase`` carries a transform that flips ``y``: the phase plane is drawn with ``x2``
  up, as the paper draws it (Rerun's 2-D views point ``y`` down); below it
  ``L/phase/trajectory`` (one segment per sample, shown from the start to the cursor),
  ``L/phase/state``, ``L/phase/reference_point``, ``L/phase/horizon`` (``x_hat`` at the
  cursor, line and nodes), ``L/phase/fan`` (one row every :data:`FAN_EVERY` samples: the
  last :data:`FAN_SIZE` predicted horizons, older ones fainter), ``L/phase/fallback`` and
  ``L/phase/plan_entered`` (the state at those samples, shown from the start to the cursor);
- with a system plant (SSP): ``L/system/<component>/<variable>``, each state as the
  output of its component (:mod:`cosim.view.components`);
- static: ``L/phase/reference`` (the reference path so far), ``L/phase/forbidden`` (the
  disks ``C(x) > 0``), ``L/phase/grid``, ``L/phase/ticks`` (tick labels and the axes'
  state names), ``L/solve_time_histogram`` (log-spaced bins, drawn over
  ``log10(solve time / 1 us)``), ``L/scenario`` (the scenario's TOML).
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import rerun as rr

from controller.budget import time_budget
from controller.metrics import STALL_SHARE, RunMetrics
from cosim.log.margins import TRUE_STATE, solved_from, true_constraint
from cosim.log.reader import RunLog
from cosim.log.regions import disks
from cosim.log.writer import SCENARIO_RECORD
from cosim.view.components import SYSTEM, component_states

#: A recording (re-exported: the modules above Rerun's room name it through this one).
RecordingStream = rr.RecordingStream
TIMELINE = "time"
#: One colour per run, in the order the logs are given ...
PALETTE = np.array(
    [[31, 119, 180], [214, 39, 40], [44, 160, 44], [255, 127, 14], [148, 103, 189], [140, 86, 75]], dtype=np.uint8
)
#: ... and its name, for the views' titles.
PALETTE_NAMES = ("blue", "red", "green", "orange", "purple", "brown")
#: Bins of the solve-time histogram (log-spaced).
HIST_BINS = 40
#: The horizon fan: one row every this many samples ...
FAN_EVERY = 100
#: ... holding this many predicted horizons (the newest opaque, the oldest faint).
FAN_SIZE = 8
#: ``L/costate_settled`` starts at this share of the run's duration.
COSTATE_FROM = 0.05
#: About this many grid lines per axis of the phase plane.
GRID_LINES = 6
#: Colours of the markers and reference lines.
FALLBACK_COLOR, ENTERED_COLOR, STALLED_COLOR = [230, 0, 0], [255, 140, 0], [150, 0, 200]
TS_COLOR, BUDGET_COLOR = [0, 0, 0], [120, 120, 120]


def new_recording(recording_id: str) -> rr.RecordingStream:
    """A fresh recording of application ``cosim``, not yet connected to a sink."""
    return rr.RecordingStream("cosim", recording_id=recording_id)


def shade(color: np.ndarray, i: int, n: int) -> list[int]:
    """The i-th of n shades of a run colour (darker to lighter), so series stay apart."""
    f = 0.0 if n <= 1 else i / (n - 1) * 0.55
    return [int(c + (255 - int(c)) * f) for c in color]


def histogram_edges(solve_times: list[np.ndarray]) -> np.ndarray:
    """Log-spaced bin edges [us], shape (HIST_BINS + 1,), from the decade below the fastest of
    ``solve_times`` [s] to the decade above the slowest (1 us to 1 ms without any)."""
    values = np.concatenate([s[np.isfinite(s) & (s > 0)] for s in solve_times] or [np.empty(0)]) * 1e6
    if values.size == 0:
        return np.geomspace(1.0, 1e3, HIST_BINS + 1)
    lo, hi = math.floor(math.log10(values.min())), math.ceil(math.log10(values.max()))
    return np.logspace(lo, max(hi, lo + 1), HIST_BINS + 1)


def phase_bounds(xy: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    """Lower and upper corner, each (2,), of the finite points of ``xy`` (each (n, 2)), padded 5 %."""
    points = np.vstack([p for p in xy if p.size] or [np.empty((0, 2))])
    points = points[np.isfinite(points).all(axis=1)]
    if points.size == 0:
        return None
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.05 * np.maximum(hi - lo, 1.0)
    return lo - pad, hi + pad


def grid_step(lo: float, hi: float, lines: int = GRID_LINES) -> float:
    """A step of 1, 2 or 5 times a power of ten giving about ``lines`` grid lines over [lo, hi]."""
    raw = max(hi - lo, 1e-12) / lines
    power = 10.0 ** math.floor(math.log10(raw))
    return next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)


def grid_values(lo: float, hi: float) -> np.ndarray:
    """The grid lines' positions in [lo, hi]: the multiples of :func:`grid_step`."""
    step = grid_step(lo, hi)
    return np.arange(math.ceil(lo / step), math.floor(hi / step) + 1) * step


def rows(run: RunLog, keep: np.ndarray) -> RunLog:
    """The rows of ``run`` where ``keep`` (K,) of bool is true (every per-row array sliced)."""
    sliced = {f.name: getattr(run, f.name)[keep] for f in dataclasses.fields(run)
              if isinstance(getattr(run, f.name), np.ndarray)}
    return dataclasses.replace(run, **sliced)


def _index(t_ns: np.ndarray, k: np.ndarray) -> list[rr.TimeColumn]:
    """The two timelines of a batch of rows: simulated time ``t_ns`` [ns] and sample ``k``, shape (rows,)."""
    return [rr.TimeColumn(TIMELINE, duration=t_ns.astype("timedelta64[ns]")), rr.TimeColumn("sample", sequence=k)]


def _budget_s(run: RunLog) -> float:
    """The scenario's solve-time budget per sample [s] (``[controller.solver] time_budget``, default
    ``Ts / 2``; 0: none)."""
    solver = run.scenario_resolved.get("controller", {}).get("solver", {})
    asked = solver.get("time_budget") if isinstance(solver, dict) else None
    return time_budget(run.Ts, asked if isinstance(asked, int | float) else None)


class _StallRows(NamedTuple):
    """What the stall is judged on, of the controlled rows of one batch (rows,): times [ns],
    samples, states (rows, nx), references (rows, nx), constraints (rows, nc)."""

    t_ns: np.ndarray
    k: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    constraint: np.ndarray


class RunSeries:
    """The entities of one run in a recording, fed rows in sample order.

    Parameters
    ----------
    rec : rr.RecordingStream
    label : str
        Entity-path root of the run.
    color : ndarray of uint8, shape (3,)
    """

    def __init__(self, rec: rr.RecordingStream, label: str, color: np.ndarray) -> None:
        self.rec, self.label, self.color = rec, label, color
        self._styled = False
        self._last_xy: np.ndarray | None = None
        self._fan: deque[np.ndarray] = deque(maxlen=FAN_SIZE)
        self._first: tuple[int, int] | None = None  # (k, t_ns) of the first row sent
        self._last: tuple[int, int] | None = None
        self._Ts = float("nan")
        self._budget = float("nan")
        self._names = ["x1", "x2"]  # the phase plane's axes: the first two states' names, once styled
        self._settled_from_ns = 0
        self._true_margins = False  # L/margin also holds the true state's (decided on the first batch)
        self._solve: list[np.ndarray] = []
        self._reference: list[np.ndarray] = []
        self._controlled: list[_StallRows] = []  # of each batch, for the stall at the end
        # A run has costates once a row carries a finite one (PMP; a direct solver's rows have
        # none). Rows sent before that (a live view's first batch may hold only NaN rows, e.g.
        # just the final state) get NaN costates then, as a replay of the whole log has them.
        self._costates = False
        self._rows_without_costate: list[tuple[np.ndarray, np.ndarray]] = []  # (t_ns, k) per batch

    # --- per-row entities ---------------------------------------------------------------

    def _send_costate(self, t_ns: np.ndarray, k: np.ndarray, lam: np.ndarray) -> None:
        """``L/costate``: ``lam`` (rows, nx) at the horizon start, from the first finite row on."""
        if not self._costates and np.isfinite(lam).any():
            self._costates = True
            for held_t, held_k in self._rows_without_costate:
                self._costate_columns(held_t, held_k, np.full((held_k.size, lam.shape[1]), np.nan))
            self._rows_without_costate.clear()
        if self._costates:
            self._costate_columns(t_ns, k, lam)
        else:
            self._rows_without_costate.append((t_ns, k))

    def _costate_columns(self, t_ns: np.ndarray, k: np.ndarray, lam: np.ndarray) -> None:
        rr.send_columns(f"{self.label}/costate", indexes=_index(t_ns, k), columns=rr.Scalars.columns(scalars=lam),
                        recording=self.rec)
        settled = t_ns >= self._settled_from_ns
        if settled.any():
            rr.send_columns(f"{self.label}/costate_settled", indexes=_index(t_ns[settled], k[settled]),
                            columns=rr.Scalars.columns(scalars=lam[settled]), recording=self.rec)

    def send(self, run: RunLog) -> None:
        """Send the rows of ``run`` (any number, after every row sent before)."""
        if run.samples == 0:
            return
        run = run.by_row()  # the entities below are indexed by k, the final state's row without a control
        if not self._styled:
            self._style(run)
        if not np.isfinite(self._Ts):
            self._Ts = run.Ts
            self._budget = _budget_s(run) if np.isfinite(run.Ts) else float("nan")
        label, rec = self.label, self.rec
        index = _index(run.t_ns, run.k)

        def scalars(path: str, values: np.ndarray) -> None:
            rr.send_columns(f"{label}/{path}", indexes=index, columns=rr.Scalars.columns(scalars=values),
                            recording=rec)

        scalars("state", run.x)
        scalars("reference", run.x_ref)
        error = run.x - run.x_ref
        scalars("error", np.hstack([error, np.linalg.norm(error, axis=1)[:, None]]))
        scalars("control", run.u)
        # A batch without any horizon has no costate columns at all (width 0): NaN rows then.
        self._send_costate(run.t_ns, run.k, run.lam[:, 0, :] if run.lam.shape[1] else np.full(run.x.shape, np.nan))
        if run.constraint.shape[1]:
            scalars("margin", self._margins(run))
        scalars("solve_time", run.solve_time[:, None] * 1e3)
        scalars("iterations", run.iterations[:, None].astype(float))
        self._send_status(run, index)
        self._send_marks(run)
        self._send_estimation(run, index)
        if run.x.shape[1] >= 2:
            self._send_phase(run, index)
        self._send_components(run, index)
        if self._first is None:
            self._first = (int(run.k[0]), int(run.t_ns[0]))
        self._last = (int(run.k[-1]), int(run.t_ns[-1]))
        self._solve.append(run.solve_time)
        self._reference.append(run.x_ref[:, :2])
        controlled = run.status != ""
        self._controlled.append(_StallRows(run.t_ns[controlled], run.k[controlled], run.x[controlled],
                                           run.x_ref[controlled], run.constraint[controlled]))

    def _margins(self, run: RunLog) -> np.ndarray:
        """``-C_i`` per row (rows, nc); (rows, 2 nc) where the controller solved from an estimate or a
        measurement (as the first batch said): per constraint the true state's, then the logged one."""
        logged = -run.constraint
        if not self._true_margins:
            return logged
        true = true_constraint(run)
        true = np.full(logged.shape, np.nan) if true is None else -true
        return np.stack([true, logged], axis=2).reshape(logged.shape[0], -1)

    def _send_status(self, run: RunLog, index: list[rr.TimeColumn]) -> None:
        """``L/status``: one line per sample, a warning where it did not go as planned."""
        entered = self._entered(run)
        text, levels = [], []
        for i, (k, status) in enumerate(zip(run.k.tolist(), run.status.tolist(), strict=True)):
            if not status:
                final = i == run.samples - 1 and not np.isfinite(run.solve_time[i])
                text.append(f"k={k} final state (no control)" if final else f"k={k} no control logged")
                levels.append("INFO" if final else "WARN")
                continue
            notes = [*(["fallback"] if run.fallback[i] else []), *(["plan entered"] if entered[i] else [])]
            text.append(f"k={k} {status} it={run.iterations[i]}" + "".join(f" {n}" for n in notes))
            levels.append("INFO" if status == "converged" and not notes else "WARN")
        rr.send_columns(f"{self.label}/status", indexes=index, columns=rr.TextLog.columns(text=text, level=levels),
                        recording=self.rec)

    @staticmethod
    def _entered(run: RunLog) -> np.ndarray:
        """Rows whose predicted plan entered a forbidden region (``predicted_margin < 0``), shape (rows,)."""
        m = run.predicted_margin
        return np.zeros(run.samples, dtype=bool) if m is None else np.nan_to_num(m, nan=0.0) < 0

    def _send_marks(self, run: RunLog) -> None:
        """The fallback and plan-entered markers at the sample's solve time [ms], in state too."""
        for name, where in (("fallback", run.fallback), ("plan_entered", self._entered(run))):
            at = np.flatnonzero(where)
            if at.size == 0:
                continue
            index = _index(run.t_ns[at], run.k[at])
            rr.send_columns(f"{self.label}/marks/{name}", indexes=index,
                            columns=rr.Scalars.columns(scalars=run.solve_time[at, None] * 1e3), recording=self.rec)
            if run.x.shape[1] >= 2:
                rr.send_columns(f"{self.label}/phase/{name}", indexes=index,
                                columns=rr.Points2D.columns(positions=run.x[at, :2]), recording=self.rec)

    def _send_estimation(self, run: RunLog, index: list[rr.TimeColumn]) -> None:
        """What the controller measured and estimated, beside the true state."""
        label, rec = self.label, self.rec

        def send(path: str, column: rr.ComponentColumnList) -> None:
            rr.send_columns(f"{label}/{path}", indexes=index, columns=column, recording=rec)

        if run.y.shape[1]:
            send("measured", rr.Scalars.columns(scalars=run.y))
        if not run.x_est.shape[1]:
            return
        send("estimate", rr.Scalars.columns(scalars=run.x_est))
        sigma2 = 2.0 * np.sqrt(np.maximum(run.p_diag, 0.0))
        send("estimation_error", rr.Scalars.columns(scalars=np.hstack([run.x_est - run.x, sigma2])))
        if run.x_est.shape[1] >= 2:
            send("phase/estimate", rr.Points2D.columns(positions=run.x_est[:, :2]))
        if run.y.shape[1] >= 2 and run.output_names[:2] == tuple(run.state_names[:2]):
            send("phase/measured", rr.Points2D.columns(positions=run.y[:, :2]))

    def _send_components(self, run: RunLog, index: list[rr.TimeColumn]) -> None:
        """``L/system/<component>/<variable>``: each output of a system plant's components, a state
        or a signal, under its component."""
        for component, outputs in component_states(run).items():
            for o in outputs:
                values = getattr(run, o.column)[:, o.index]
                rr.send_columns(f"{self.label}/{SYSTEM}/{component}/{o.variable}", indexes=index,
                                columns=rr.Scalars.columns(scalars=(values - o.offset) / o.factor), recording=self.rec)

    def _style_components(self, run: RunLog) -> None:
        """Each component output named by its variable, with the state it is (static)."""
        for component, outputs in component_states(run).items():
            for i, o in enumerate(outputs):
                state = run.state_names[o.index] if o.column == "x" else f"{component}.{o.variable}"
                name = o.variable if state == f"{component}.{o.variable}" else f"{o.variable} (state {state})"
                self.rec.log(f"{self.label}/{SYSTEM}/{component}/{o.variable}", rr.SeriesLines(
                    names=[name], colors=[shade(self.color, i, len(outputs))], widths=[2.0]), static=True)

    def _send_phase(self, run: RunLog, index: list[rr.TimeColumn]) -> None:
        label, rec = self.label, self.rec
        xy = run.x[:, :2]
        before = xy[:1] if self._last_xy is None else self._last_xy[None, :]
        segments = np.stack([np.vstack([before, xy[:-1]]), xy], axis=1)
        self._last_xy = xy[-1].copy()
        ones = np.ones(run.samples, dtype=np.int64)
        rr.send_columns(f"{label}/phase/trajectory", indexes=index,
                        columns=rr.LineStrips2D.columns(strips=segments).partition(ones), recording=rec)
        rr.send_columns(f"{label}/phase/state", indexes=index, columns=rr.Points2D.columns(positions=xy),
                        recording=rec)
        rr.send_columns(f"{label}/phase/reference_point", indexes=index,
                        columns=rr.Points2D.columns(positions=run.x_ref[:, :2]), recording=rec)
        if run.x_hat.shape[1]:
            nodes = run.x_hat.shape[1]
            rr.send_columns(f"{label}/phase/horizon", indexes=index,
                            columns=rr.LineStrips2D.columns(strips=run.x_hat[:, :, :2]).partition(ones),
                            recording=rec)
            rr.send_columns(f"{label}/phase/horizon_nodes", indexes=index,
                            columns=rr.Points2D.columns(positions=run.x_hat[:, :, :2].reshape(-1, 2))
                            .partition(np.full(run.samples, nodes, dtype=np.int64)), recording=rec)
            self._send_fan(run)

    def _send_fan(self, run: RunLog) -> None:
        at = np.flatnonzero(run.k % FAN_EVERY == 0)
        if at.size == 0:
            return
        strips, counts = [], []
        for i in at:
            self._fan.append(run.x_hat[i, :, :2])
            strips.extend(reversed(self._fan))  # newest first: it gets the opaque colour
            counts.append(len(self._fan))
        alphas = np.concatenate([np.linspace(255, 40, FAN_SIZE)[:n] for n in counts]).astype(np.uint8)
        colors = np.hstack([np.tile(np.asarray(shade(self.color, 1, 2), dtype=np.uint8), (alphas.size, 1)),
                            alphas[:, None]])
        counts = np.asarray(counts, dtype=np.int64)
        rr.send_columns(
            f"{self.label}/phase/fan",
            indexes=_index(run.t_ns[at], run.k[at]),
            columns=rr.LineStrips2D.columns(strips=strips, colors=colors).partition(counts),
            recording=self.rec,
        )

    # --- styles and statics -------------------------------------------------------------

    def _style(self, run: RunLog) -> None:
        """Names, colours and widths of the series (static), and the run's fixed drawings.

        The series are named by the scenario's state, input and constraint names alone (the
        run is named once, in each view's title: :func:`cosim.view.blueprint.blueprint`).
        """
        label, rec, color = self.label, self.rec, self.color
        names_x, names_u = list(run.state_names), list(run.input_names)
        duration = run.scenario_resolved.get("run", {}).get("duration")
        if isinstance(duration, int | float) and duration > 0:
            self._settled_from_ns = int(round(COSTATE_FROM * duration * 1e9)) + int(run.t_ns[0])

        def style(path: str, names: list[str], width: float = 1.5, aggregation: str | None = None) -> None:
            n = len(names)
            rec.log(f"{label}/{path}", rr.SeriesLines(
                names=names, colors=[shade(color, i, n) for i in range(n)], widths=[width] * n,
                aggregation_policy=aggregation,
            ), static=True)

        def marks(path: str, name: str, rgb: list[int], marker: str) -> None:
            rec.log(f"{label}/{path}", rr.SeriesPoints(names=[name], colors=[rgb], markers=[marker],
                                                       marker_sizes=[4.0]), static=True)

        style("state", names_x, 2.0)
        style("reference", [f"{s} ref" for s in names_x], 1.0)
        style("error", [f"{s} - ref" for s in names_x] + ["|x - x_ref|"])
        style("control", names_u)
        style("costate", [f"λ {s}" for s in names_x])
        style("costate_settled", [f"λ {s}" for s in names_x])
        constraints = list(run.constraint_names)
        self._true_margins = true_constraint(run) is not None
        if self._true_margins:
            constraints = [f"{c}{suffix}" for c in constraints for suffix in (TRUE_STATE, f" ({solved_from(run)})")]
        style("margin", constraints)
        # The maximum per pixel: zoomed out, a peak keeps its height (the default averages it away).
        style("solve_time", ["solve time"], aggregation="max")
        style("iterations", ["iterations"])
        marks("marks/fallback", "fallback", FALLBACK_COLOR, "cross")
        marks("marks/plan_entered", "plan entered", ENTERED_COLOR, "diamond")
        marks("marks/stalled", "stalled", STALLED_COLOR, "square")
        rec.log(f"{label}/Ts", rr.SeriesLines(names=["Ts"], colors=[TS_COLOR], widths=[1.0]), static=True)
        rec.log(f"{label}/budget", rr.SeriesLines(names=["budget"], colors=[BUDGET_COLOR], widths=[1.0]),
                static=True)
        rgb = color.tolist()
        # Rerun's 2-D views point y down: flipped here, so x2 points up as in the paper's figures.
        rec.log(f"{label}/phase", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        rec.log(f"{label}/phase/trajectory", rr.LineStrips2D.from_fields(colors=[rgb], radii=[0.15]), static=True)
        rec.log(f"{label}/phase/state", rr.Points2D.from_fields(colors=[rgb], radii=[0.45], draw_order=32.0),
                static=True)
        rec.log(f"{label}/phase/reference_point", rr.Points2D.from_fields(colors=[[90, 90, 90]], radii=[0.4]),
                static=True)
        rec.log(f"{label}/phase/horizon", rr.LineStrips2D.from_fields(colors=[ENTERED_COLOR], radii=[0.12]),
                static=True)
        rec.log(f"{label}/phase/horizon_nodes", rr.Points2D.from_fields(colors=[ENTERED_COLOR], radii=[0.15]),
                static=True)
        rec.log(f"{label}/phase/fan", rr.LineStrips2D.from_fields(radii=[0.15]), static=True)
        rec.log(f"{label}/phase/fallback", rr.Points2D.from_fields(colors=[FALLBACK_COLOR], radii=[0.5],
                                                                    draw_order=31.0), static=True)
        # wider than the fallback's dot, which is drawn over it (as the state over both): a sample
        # with both shows both
        rec.log(f"{label}/phase/plan_entered", rr.Points2D.from_fields(colors=[ENTERED_COLOR], radii=[0.75]),
                static=True)
        ny = run.y.shape[1]
        if ny:
            # Dots, not a line: a noisy measurement drawn as a line hides the true state under it.
            rec.log(f"{label}/measured", rr.SeriesPoints(
                names=[f"{s} measured" for s in run.output_names], colors=[shade(color, 3, 4)] * ny,
                marker_sizes=[1.0] * ny), static=True)
        if run.x_est.shape[1]:
            style("estimate", [f"{s} estimate" for s in names_x])
            style("estimation_error", [f"{s} estimate - true" for s in names_x] + [f"2 sigma {s}" for s in names_x],
                  1.0)
            rec.log(f"{label}/phase/estimate", rr.Points2D.from_fields(colors=[shade(color, 2, 3)], radii=[0.5]),
                    static=True)
            rec.log(f"{label}/phase/measured", rr.Points2D.from_fields(colors=[[120, 120, 120]], radii=[0.3]),
                    static=True)
        found = [(c, r) for c, r in disks(run) if c.size >= 2]
        if found:
            rec.log(f"{label}/phase/forbidden", rr.Ellipses2D(
                centers=[c[:2] for c, _ in found], half_sizes=[[r, r] for _, r in found],
                colors=[[200, 0, 0]], line_radii=[0.15], labels=["C(x) > 0"] * len(found),
            ), static=True)
        toml = run.metadata.get(SCENARIO_RECORD, {}).get("toml", "")
        if toml:
            rec.log(f"{label}/scenario", rr.TextDocument(f"```toml\n{toml}\n```", media_type="text/markdown"),
                    static=True)
        self._style_components(run)
        self._names = names_x[:2]
        self._styled = True

    def send_summary(self, edges: np.ndarray | None = None) -> None:
        """The statics that grow with the run: the reference path, the grid, the histogram; and the ``Ts`` rows.

        ``edges`` [us] are the histogram's bins (default: from this run's solve times,
        :func:`histogram_edges`). Call it once at the end; a live view also calls it now and
        then (each call replaces the last).
        """
        if self._first is None:
            return
        label, rec = self.label, self.rec
        solve = np.concatenate(self._solve)
        edges = histogram_edges([solve]) if edges is None else edges
        # solve times outside the edges go into the first and last bin rather than off the chart
        counts, _ = np.histogram(np.clip(solve[np.isfinite(solve)] * 1e6, edges[0], edges[-1]), bins=edges)
        logs = np.log10(edges)
        rec.log(f"{label}/solve_time_histogram",
                rr.BarChart(counts.astype(np.float64), abscissa=(logs[:-1] + logs[1:]) / 2,
                            widths=np.diff(logs), color=self.color.tolist()), static=True)
        reference = np.vstack(self._reference)
        if reference.shape[1] >= 2:
            finite = np.isfinite(reference).all(axis=1)
            rec.log(f"{label}/phase/reference",
                    rr.LineStrips2D([reference[finite]], colors=[[120, 120, 120]], radii=[0.08]), static=True)
            states = np.vstack([r.x[:, :2] for r in self._controlled] + [self._last_xy[None, :]])
            bounds = phase_bounds([states, reference])
            if bounds is not None:
                self._send_grid(*bounds)

    def _send_grid(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """The phase plane's grid over [lo, hi] (each (2,)), its tick labels along the lower and
        left edge, and the axes' state names."""
        xs, ys = grid_values(lo[0], hi[0]), grid_values(lo[1], hi[1])
        strips = [[[x, lo[1]], [x, hi[1]]] for x in xs] + [[[lo[0], y], [hi[0], y]] for y in ys]
        span = hi - lo
        self.rec.log(f"{self.label}/phase/grid", rr.LineStrips2D(strips, colors=[[200, 200, 200, 110]],
                                                                 radii=[0.002 * float(span.min())]),
                     static=True)
        bottom, left = lo[1] + 0.025 * span[1], lo[0] + 0.025 * span[0]
        # none in the lower left corner (the y labels) nor under the x axis' name at the right
        xs_inside = xs[(xs - lo[0] > 0.06 * span[0]) & (hi[0] - xs > 0.15 * span[0])]
        positions = [[x, bottom] for x in xs_inside] + [[left, y] for y in ys]
        labels = [f"{x:g}" for x in xs_inside] + [f"{y:g}" for y in ys]
        # the axes' names in the lower right and upper left corners, clear of the tick labels
        positions += [[hi[0] - 0.07 * span[0], bottom], [lo[0] + 0.2 * span[0], hi[1] - 0.03 * span[1]]]
        labels += [f"{self._names[0]} (x1) →", f"{self._names[1]} (x2) ↑"]
        self.rec.log(f"{self.label}/phase/ticks", rr.Points2D(positions, labels=labels, radii=[0.0],
                                                              colors=[[150, 150, 150]], show_labels=True),
                     static=True)

    def send_Ts(self) -> None:
        """The rows known at the end: ``Ts`` and the budget (first and last sample sent), and
        where a stalled run stalled. Call once, at the end."""
        if self._first is None or not np.isfinite(self._Ts):
            return
        (k0, t0), (k1, t1) = self._first, self._last
        index = _index(np.array([t0, t1]), np.array([k0, k1]))
        lines = [("Ts", self._Ts)] + ([("budget", self._budget)] if self._budget > 0 else [])
        for path, seconds in lines:
            rr.send_columns(f"{self.label}/{path}", indexes=index,
                            columns=rr.Scalars.columns(scalars=np.full(2, seconds * 1e3)), recording=self.rec)
        self._send_stall()

    def _send_stall(self) -> None:
        """``L/marks/stalled``: the first and last sample of a stalled run's judged stretch."""
        # A batch without controls (a live view's last: the final state alone) has no widths to join.
        batches = [rows for rows in self._controlled if rows.k.size]
        if not batches:
            return
        t_ns, k, x, x_ref, constraint = (np.concatenate(c) for c in zip(*batches, strict=True))
        stalled = RunMetrics.of(x, x_ref, constraint, np.zeros(k.size), np.zeros(k.size, dtype=bool),
                                np.full(k.size, "converged")).stalled
        if not stalled:
            return
        at = np.array([k.size - math.ceil(STALL_SHARE * k.size), k.size - 1])
        rr.send_columns(f"{self.label}/marks/stalled", indexes=_index(t_ns[at], k[at]),
                        columns=rr.Scalars.columns(scalars=np.linalg.norm(x[at] - x_ref[at], axis=1)[:, None]),
                        recording=self.rec)
