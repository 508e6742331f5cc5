"""Rows of a run as Rerun columns: the entities of one run, sent in batches with ``send_columns``.

A :class:`RunSeries` is fed rows in sample order, all at once (``cosim replay``) or in
batches as they arrive (the live view); both give the same rows per entity, because each
batch is sent with the same code and what spans batches (the phase-plane segment back to
the previous sample, the horizon fan, the histogram, the first and last ``Ts`` row) is
kept here. Entities of a run ``L``, on two timelines, ``time`` (a duration from ``k Ts``,
integer ns) and ``sample`` (``k``), one row per sample unless noted:

- ``L/state``, ``L/reference``, ``L/error`` (``x - x_ref`` per state, then the norm),
  ``L/control``, ``L/costate`` (``lam`` at the horizon start), ``L/solve_time`` [ms],
  ``L/iterations``, ``L/status`` (text log); ``L/Ts`` [ms] (two rows: first and last sample);
- with measurements and an estimator: ``L/measured`` (what the controller received),
  ``L/estimate``, ``L/estimation_error`` (``x_est - x`` and ``2 sqrt(P_ii)``),
  ``L/phase/estimate``, ``L/phase/measured``;
- ``L/phase/trajectory`` (one segment per sample, shown from the start to the cursor),
  ``L/phase/state``, ``L/phase/reference_point``, ``L/phase/horizon`` (``x_hat`` at the
  cursor), ``L/phase/fan`` (one row every :data:`FAN_EVERY` samples: the last
  :data:`FAN_SIZE` predicted horizons, older ones fainter);
- static: ``L/phase/reference`` (the reference path so far), ``L/phase/forbidden`` (the
  disks ``C(x) > 0``), ``L/solve_time_histogram``, ``L/scenario`` (the scenario's TOML).
"""
from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np
import rerun as rr

from cosim.log.reader import RunLog
from cosim.log.regions import disks
from cosim.log.writer import SCENARIO_RECORD

#: A recording (re-exported: the modules above Rerun's room name it through this one).
RecordingStream = rr.RecordingStream
TIMELINE = "time"
#: One colour per run, in the order the logs are given.
PALETTE = np.array(
    [[31, 119, 180], [214, 39, 40], [44, 160, 44], [255, 127, 14], [148, 103, 189], [140, 86, 75]], dtype=np.uint8
)
#: Bins of the solve-time histogram.
HIST_BINS = 40
#: The horizon fan: one row every this many samples ...
FAN_EVERY = 100
#: ... holding this many predicted horizons (the newest opaque, the oldest faint).
FAN_SIZE = 8


def new_recording(recording_id: str) -> rr.RecordingStream:
    """A fresh recording of application ``cosim``, not yet connected to a sink."""
    return rr.RecordingStream("cosim", recording_id=recording_id)


def shade(color: np.ndarray, i: int, n: int) -> list[int]:
    """The i-th of n shades of a run colour (darker to lighter), so series stay apart."""
    f = 0.0 if n <= 1 else i / (n - 1) * 0.55
    return [int(c + (255 - int(c)) * f) for c in color]


def histogram_edges(solve_times: list[np.ndarray]) -> np.ndarray:
    """Bin edges [ms], shape (HIST_BINS + 1,), from 0 to the 99.5th percentile of ``solve_times`` [s]."""
    values = np.concatenate([s[np.isfinite(s)] for s in solve_times] or [np.empty(0)]) * 1e3
    if values.size == 0:
        return np.linspace(0.0, 1.0, HIST_BINS + 1)
    hi = float(np.percentile(values, 99.5))
    return np.linspace(0.0, hi if hi > 0 else 1.0, HIST_BINS + 1)


def rows(run: RunLog, keep: np.ndarray) -> RunLog:
    """The rows of ``run`` where ``keep`` (K,) of bool is true (every per-row array sliced)."""
    sliced = {f.name: getattr(run, f.name)[keep] for f in dataclasses.fields(run)
              if isinstance(getattr(run, f.name), np.ndarray)}
    return dataclasses.replace(run, **sliced)


def _index(t_ns: np.ndarray, k: np.ndarray) -> list[rr.TimeColumn]:
    """The two timelines of a batch of rows: simulated time ``t_ns`` [ns] and sample ``k``, shape (rows,)."""
    return [rr.TimeColumn(TIMELINE, duration=t_ns.astype("timedelta64[ns]")), rr.TimeColumn("sample", sequence=k)]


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
        self._solve: list[np.ndarray] = []
        self._reference: list[np.ndarray] = []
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

    def send(self, run: RunLog) -> None:
        """Send the rows of ``run`` (any number, after every row sent before)."""
        if run.samples == 0:
            return
        run = run.by_row()  # the entities below are indexed by k, the final state's row without a control
        if not self._styled:
            self._style(run)
        if not np.isfinite(self._Ts):
            self._Ts = run.Ts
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
        scalars("solve_time", run.solve_time[:, None] * 1e3)
        scalars("iterations", run.iterations[:, None].astype(float))
        status = [s or "missing" for s in run.status.tolist()]
        levels = ["INFO" if s == "converged" else "WARN" for s in status]
        text = [f"k={k} {s} it={i}" + (" fallback" if f else "") for k, s, i, f in
                zip(run.k.tolist(), status, run.iterations.tolist(), run.fallback.tolist(), strict=True)]
        rr.send_columns(f"{label}/status", indexes=index, columns=rr.TextLog.columns(text=text, level=levels),
                        recording=rec)
        self._send_estimation(run, index)
        if run.x.shape[1] >= 2:
            self._send_phase(run, index)
        if self._first is None:
            self._first = (int(run.k[0]), int(run.t_ns[0]))
        self._last = (int(run.k[-1]), int(run.t_ns[-1]))
        self._solve.append(run.solve_time)
        self._reference.append(run.x_ref[:, :2])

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
            rr.send_columns(f"{label}/phase/horizon", indexes=index,
                            columns=rr.LineStrips2D.columns(strips=run.x_hat[:, :, :2]).partition(ones),
                            recording=rec)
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
        """Names, colours and widths of the series (static), and the run's fixed drawings."""
        label, rec, color = self.label, self.rec, self.color
        names_x, names_u = list(run.state_names), list(run.input_names)

        def style(path: str, names: list[str], width: float = 1.5) -> None:
            n = len(names)
            rec.log(f"{label}/{path}", rr.SeriesLines(
                names=[f"{label}: {s}" for s in names], colors=[shade(color, i, n) for i in range(n)],
                widths=[width] * n,
            ), static=True)

        style("state", names_x, 2.0)
        style("reference", [f"{s} ref" for s in names_x], 1.0)
        style("error", [f"{s} - ref" for s in names_x] + ["|x - x_ref|"])
        style("control", names_u)
        style("costate", [f"lam {s}" for s in names_x])
        style("solve_time", ["solve time [ms]"])
        style("iterations", ["iterations"])
        rec.log(f"{label}/Ts", rr.SeriesLines(names=[f"{label}: Ts [ms]"], colors=[[0, 0, 0]], widths=[1.0]),
                static=True)
        rgb = color.tolist()
        rec.log(f"{label}/phase/trajectory", rr.LineStrips2D.from_fields(colors=[rgb], radii=[0.15]), static=True)
        rec.log(f"{label}/phase/state", rr.Points2D.from_fields(colors=[rgb], radii=[0.6]), static=True)
        rec.log(f"{label}/phase/reference_point", rr.Points2D.from_fields(colors=[[90, 90, 90]], radii=[0.4]),
                static=True)
        rec.log(f"{label}/phase/horizon", rr.LineStrips2D.from_fields(colors=[shade(color, 1, 2)], radii=[0.3]),
                static=True)
        rec.log(f"{label}/phase/fan", rr.LineStrips2D.from_fields(radii=[0.15]), static=True)
        ny = run.y.shape[1]
        if ny:
            # Dots, not a line: a noisy measurement drawn as a line hides the true state under it.
            rec.log(f"{label}/measured", rr.SeriesPoints(
                names=[f"{label}: {s} measured" for s in run.output_names], colors=[shade(color, 3, 4)] * ny,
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
        self._styled = True

    def send_summary(self, edges: np.ndarray | None = None) -> None:
        """The statics that grow with the run: the reference path, the histogram; and the ``Ts`` rows.

        ``edges`` [ms] are the histogram's bins (default: from this run's solve times). Call
        it once at the end; a live view also calls it now and then (each call replaces the last).
        """
        if self._first is None:
            return
        label, rec = self.label, self.rec
        solve = np.concatenate(self._solve)
        edges = histogram_edges([solve]) if edges is None else edges
        # the slowest 0.5 % go into the last bin rather than off the chart
        counts, _ = np.histogram(np.clip(solve[np.isfinite(solve)] * 1e3, edges[0], edges[-1]), bins=edges)
        rec.log(f"{label}/solve_time_histogram",
                rr.BarChart(counts.astype(np.float64), abscissa=(edges[:-1] + edges[1:]) / 2,
                            color=self.color.tolist()), static=True)
        reference = np.vstack(self._reference)
        if reference.shape[1] >= 2:
            finite = np.isfinite(reference).all(axis=1)
            rec.log(f"{label}/phase/reference",
                    rr.LineStrips2D([reference[finite]], colors=[[120, 120, 120]], radii=[0.08]), static=True)

    def send_Ts(self) -> None:
        """The two ``Ts`` rows (first and last sample sent): call once, at the end."""
        if self._first is None or not np.isfinite(self._Ts):
            return
        (k0, t0), (k1, t1) = self._first, self._last
        rr.send_columns(
            f"{self.label}/Ts",
            indexes=_index(np.array([t0, t1]), np.array([k0, k1])),
            columns=rr.Scalars.columns(scalars=np.full(2, self._Ts * 1e3)),
            recording=self.rec,
        )
