"""Replay MCAP logs in Rerun with a layout made for PMP-NMPC runs (``cosim replay``).

Every log becomes one run under ``/<run label>/`` of a single recording, so several logs
overlay in the same views (the paper's Fig. 5). Data goes in bulk with
``rr.send_columns`` on two timelines: ``time`` (a duration from ``k * Ts``, integer ns)
and ``sample`` (``k``). Entities of a run ``L``, one row per sample unless noted:

- ``L/state``, ``L/reference``, ``L/error`` (``x - x_ref`` per state, then the norm),
  ``L/control``, ``L/costate`` (``lam`` at the horizon start), ``L/solve_time`` [ms],
  ``L/iterations``, ``L/status`` (text log); ``L/Ts`` [ms] (two rows: first and last sample);
- ``L/phase/trajectory`` (one segment per sample, shown from the start to the cursor),
  ``L/phase/state``, ``L/phase/reference_point``, ``L/phase/horizon`` (x_hat at the
  cursor); static: ``L/phase/reference`` (the whole reference path),
  ``L/phase/forbidden`` (the disks ``C(x) > 0``), ``L/solve_time_histogram``;
- with measurements and an estimator (schema version 2, :func:`_send_estimation`):
  ``L/measured`` (what the controller received), ``L/estimate``, ``L/estimation_error``
  (``x_est - x`` and ``2 sqrt(P_ii)``), ``L/phase/estimate``, ``L/phase/measured``.
"""
from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from cosim.errors import CosimError
from cosim.log.reader import RunLog, read_log
from cosim.log.regions import disks

TIMELINE = "time"
#: One colour per run, in the order the logs are given.
PALETTE = np.array(
    [[31, 119, 180], [214, 39, 40], [44, 160, 44], [255, 127, 14], [148, 103, 189], [140, 86, 75]], dtype=np.uint8
)
_HIST_BINS = 40


def labels(runs: Sequence[RunLog]) -> list[str]:
    """Entity-path root of each run: its run id, made unique by a suffix."""
    seen: dict[str, int] = {}
    out = []
    for run in runs:
        base = run.run_id or "run"
        seen[base] = seen.get(base, 0) + 1
        out.append(base if seen[base] == 1 else f"{base}_{seen[base]}")
    return out


def _shade(color: np.ndarray, i: int, n: int) -> list[int]:
    """The i-th of n shades of a run colour (darker to lighter), so series stay apart."""
    f = 0.0 if n <= 1 else i / (n - 1) * 0.55
    return [int(c + (255 - int(c)) * f) for c in color]


def _histogram_edges(runs: Sequence[RunLog]) -> np.ndarray:
    values = np.concatenate([r.solve_time[np.isfinite(r.solve_time)] for r in runs]) * 1e3
    if values.size == 0:
        return np.linspace(0.0, 1.0, _HIST_BINS + 1)
    hi = float(np.percentile(values, 99.5))
    return np.linspace(0.0, hi if hi > 0 else 1.0, _HIST_BINS + 1)


def _send_run(rec: rr.RecordingStream, run: RunLog, label: str, color: np.ndarray, edges: np.ndarray) -> None:
    K = run.samples
    if K == 0:
        return
    index = [
        rr.TimeColumn(TIMELINE, duration=run.t_ns.astype("timedelta64[ns]")),
        rr.TimeColumn("sample", sequence=run.k),
    ]
    nx = run.x.shape[1]
    names_x, names_u = list(run.state_names), list(run.input_names)

    def series(path: str, values: np.ndarray, names: list[str], width: float = 1.5) -> None:
        n = values.shape[1]
        rec.log(path, rr.SeriesLines(
            names=[f"{label}: {s}" for s in names], colors=[_shade(color, i, n) for i in range(n)],
            widths=[width] * n,
        ), static=True)
        rr.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=values), recording=rec)

    series(f"{label}/state", run.x, names_x, 2.0)
    series(f"{label}/reference", run.x_ref, [f"{s} ref" for s in names_x], 1.0)
    error = run.x - run.x_ref
    norm = np.linalg.norm(error, axis=1)[:, None]
    series(f"{label}/error", np.hstack([error, norm]), [f"{s} - ref" for s in names_x] + ["|x - x_ref|"])
    series(f"{label}/control", run.u, names_u)
    if run.lam.shape[1] and np.isfinite(run.lam[:, 0, :]).any():
        series(f"{label}/costate", run.lam[:, 0, :], [f"lam {s}" for s in names_x])
    series(f"{label}/solve_time", run.solve_time[:, None] * 1e3, ["solve time [ms]"])
    series(f"{label}/iterations", run.iterations[:, None].astype(float), ["iterations"])
    if np.isfinite(run.Ts):
        rec.log(f"{label}/Ts", rr.SeriesLines(names=[f"{label}: Ts [ms]"], colors=[[0, 0, 0]], widths=[1.0]),
                static=True)
        ends = run.t_ns[[0, -1]]
        rr.send_columns(
            f"{label}/Ts",
            indexes=[rr.TimeColumn(TIMELINE, duration=ends.astype("timedelta64[ns]")),
                     rr.TimeColumn("sample", sequence=run.k[[0, -1]])],
            columns=rr.Scalars.columns(scalars=np.full(2, run.Ts * 1e3)),
            recording=rec,
        )
    status = [s or "missing" for s in run.status.tolist()]
    levels = ["INFO" if s == "converged" else "WARN" for s in status]
    text = [f"k={k} {s} it={i}" + (" fallback" if f else "") for k, s, i, f in
            zip(run.k.tolist(), status, run.iterations.tolist(), run.fallback.tolist(), strict=True)]
    rr.send_columns(f"{label}/status", indexes=index, columns=rr.TextLog.columns(text=text, level=levels),
                    recording=rec)

    # the slowest 0.5 % go into the last bin rather than off the chart
    solve_ms = np.clip(run.solve_time[np.isfinite(run.solve_time)] * 1e3, edges[0], edges[-1])
    counts, _ = np.histogram(solve_ms, bins=edges)
    rec.log(f"{label}/solve_time_histogram",
            rr.BarChart(counts.astype(np.float64), abscissa=(edges[:-1] + edges[1:]) / 2, color=color.tolist()),
            static=True)

    _send_estimation(rec, run, label, color, index, series)

    if nx >= 2:
        xy = run.x[:, :2]
        segments = np.stack([np.vstack([xy[:1], xy[:-1]]), xy], axis=1)
        ones = np.ones(K, dtype=np.int64)
        rr.send_columns(f"{label}/phase/trajectory", indexes=index,
                        columns=rr.LineStrips2D.columns(strips=segments).partition(ones), recording=rec)
        rec.log(f"{label}/phase/trajectory", rr.LineStrips2D.from_fields(colors=[color.tolist()], radii=[0.15]),
                static=True)
        rr.send_columns(f"{label}/phase/state", indexes=index,
                        columns=rr.Points2D.columns(positions=xy), recording=rec)
        rec.log(f"{label}/phase/state", rr.Points2D.from_fields(colors=[color.tolist()], radii=[0.6]), static=True)
        rr.send_columns(f"{label}/phase/reference_point", indexes=index,
                        columns=rr.Points2D.columns(positions=run.x_ref[:, :2]), recording=rec)
        rec.log(f"{label}/phase/reference_point", rr.Points2D.from_fields(colors=[[90, 90, 90]], radii=[0.4]),
                static=True)
        finite = np.isfinite(run.x_ref[:, :2]).all(axis=1)
        rec.log(f"{label}/phase/reference",
                rr.LineStrips2D([run.x_ref[finite, :2]], colors=[[120, 120, 120]], radii=[0.08]), static=True)
        if run.x_hat.shape[1]:
            horizon = run.x_hat[:, :, :2]
            rr.send_columns(f"{label}/phase/horizon", indexes=index,
                            columns=rr.LineStrips2D.columns(strips=horizon).partition(ones), recording=rec)
            rec.log(f"{label}/phase/horizon",
                    rr.LineStrips2D.from_fields(colors=[_shade(color, 1, 2)], radii=[0.3]), static=True)
        found = [(c, r) for c, r in disks(run) if c.size >= 2]
        if found:
            rec.log(f"{label}/phase/forbidden", rr.Ellipses2D(
                centers=[c[:2] for c, _ in found], half_sizes=[[r, r] for _, r in found],
                colors=[[200, 0, 0]], line_radii=[0.15], labels=["C(x) > 0"] * len(found),
            ), static=True)


def _send_estimation(rec: rr.RecordingStream, run: RunLog, label: str, color: np.ndarray, index: list,
                     series) -> None:
    """True, measured and estimated states together: the series and the phase-plane points of the estimate."""
    names_x = list(run.state_names)
    ny = run.y.shape[1]
    if ny:
        # Dots, not a line: a noisy measurement drawn as a line hides the true state under it.
        rec.log(f"{label}/measured", rr.SeriesPoints(
            names=[f"{label}: {s} measured" for s in run.output_names], colors=[_shade(color, 3, 4)] * ny,
            marker_sizes=[1.0] * ny,
        ), static=True)
        rr.send_columns(f"{label}/measured", indexes=index, columns=rr.Scalars.columns(scalars=run.y), recording=rec)
    if not run.x_est.shape[1]:
        return
    series(f"{label}/estimate", run.x_est, [f"{s} estimate" for s in names_x], 1.5)
    sigma2 = 2.0 * np.sqrt(np.maximum(run.p_diag, 0.0))
    series(f"{label}/estimation_error", np.hstack([run.x_est - run.x, sigma2]),
           [f"{s} estimate - true" for s in names_x] + [f"2 sigma {s}" for s in names_x], 1.0)
    if run.x_est.shape[1] >= 2:
        rr.send_columns(f"{label}/phase/estimate", indexes=index,
                        columns=rr.Points2D.columns(positions=run.x_est[:, :2]), recording=rec)
        rec.log(f"{label}/phase/estimate", rr.Points2D.from_fields(colors=[_shade(color, 2, 3)], radii=[0.5]),
                static=True)
    if run.y.shape[1] >= 2 and run.output_names[:2] == tuple(names_x[:2]):
        rr.send_columns(f"{label}/phase/measured", indexes=index,
                        columns=rr.Points2D.columns(positions=run.y[:, :2]), recording=rec)
        rec.log(f"{label}/phase/measured", rr.Points2D.from_fields(colors=[[120, 120, 120]], radii=[0.3]),
                static=True)


def blueprint(runs: Sequence[RunLog], names: Sequence[str]) -> rrb.Blueprint:
    """The layout: phase plane and histogram on the left, time series on the right."""

    def under(*suffixes: str) -> list[str]:
        return [f"+ /{label}/{suffix}" for label in names for suffix in suffixes]

    trajectories = {
        f"/{label}/phase/trajectory": rrb.VisibleTimeRanges(
            timeline=TIMELINE, start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.cursor_relative()
        )
        for label in names
    }
    xy = np.vstack([r.x[:, :2] for r in runs if r.x.shape[1] >= 2 and r.samples] +
                   [r.x_ref[:, :2] for r in runs if r.x_ref.shape[1] >= 2 and r.samples] or [np.zeros((1, 2))])
    xy = xy[np.isfinite(xy).all(axis=1)]
    lo, hi = (xy.min(axis=0), xy.max(axis=0)) if xy.size else (np.zeros(2), np.ones(2))
    pad = 0.05 * np.maximum(hi - lo, 1.0)
    phase = rrb.Spatial2DView(
        name="phase plane", origin="/", contents=under("phase/**"), overrides=trajectories,
        visual_bounds=rrb.VisualBounds2D(x_range=[lo[0] - pad[0], hi[0] + pad[0]],
                                         y_range=[lo[1] - pad[1], hi[1] + pad[1]]),
    )
    histogram = rrb.BarChartView(name="solve-time histogram [ms]", origin="/", contents=under("solve_time_histogram"))
    series = [
        rrb.TimeSeriesView(name="states vs reference", origin="/",
                           contents=under("state", "reference", "measured", "estimate")),
        rrb.TimeSeriesView(name="tracking error", origin="/", contents=under("error")),
        rrb.TimeSeriesView(name="controls", origin="/", contents=under("control")),
        rrb.TimeSeriesView(name="co-states (horizon start)", origin="/", contents=under("costate")),
        rrb.TimeSeriesView(name="solve time vs Ts [ms]", origin="/", contents=under("solve_time", "Ts")),
        rrb.TextLogView(name="solver status", origin="/", contents=under("status")),
    ]
    if any(r.x_est.shape[1] for r in runs):
        series.append(rrb.TimeSeriesView(name="estimation error (x_est - x, 2 sigma)", origin="/",
                                         contents=under("estimation_error")))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(phase, histogram, row_shares=[3, 1]),
            rrb.Grid(*series, grid_columns=2),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=False,
    )


def recording(runs: Sequence[RunLog]) -> tuple[rr.RecordingStream, rrb.Blueprint]:
    """A fresh recording stream (not yet connected to a sink) and the layout for ``runs``."""
    names = labels(runs)
    rec = rr.RecordingStream("cosim", recording_id=f"replay-{'-'.join(names)}-{time.time_ns()}")
    return rec, blueprint(runs, names)


def send(rec: rr.RecordingStream, runs: Sequence[RunLog]) -> None:
    """Send every run's columns to ``rec`` (connect its sink first)."""
    names = labels(runs)
    edges = _histogram_edges(runs)
    rec.send_recording_name(" vs ".join(names))
    for i, (run, label) in enumerate(zip(runs, names, strict=True)):
        _send_run(rec, run, label, PALETTE[i % len(PALETTE)], edges)


def save(runs: Sequence[RunLog], path: str | os.PathLike[str]) -> None:
    """Write the recording of ``runs`` with its layout to an ``.rrd`` file (headless)."""
    rec, layout = recording(runs)
    rec.save(os.fspath(path), default_blueprint=layout)
    send(rec, runs)
    rec.flush()
    rec.disconnect()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim replay``."""
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap",
                        help="one or more cosim MCAP logs or sweep folders (overlaid)")
    parser.add_argument("--where", action="append", default=[], metavar="KEY=VALUE",
                        help="of a sweep folder, only the runs where KEY=VALUE (also !=, <, >; repeatable)")
    parser.add_argument("--save", metavar="OUT.rrd", help="write a .rrd file instead of opening a viewer")
    parser.add_argument("--serve", action="store_true", help="serve the recording for a remote viewer (gRPC + web)")
    parser.add_argument("--port", type=int, default=9876, help="gRPC port for --serve (default 9876)")
    parser.add_argument("--web-port", type=int, default=9090, help="web viewer port for --serve (default 9090)")
    parser.add_argument("--png", metavar="DIR", help="also write the paper's figures as PNG into DIR")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim replay``."""
    from cosim.sweep.select import expand_logs

    runs = [read_log(path) for path in expand_logs(args.logs, args.where)]
    if args.png:
        from cosim.log.plot import write_figures

        for path in write_figures(runs, args.png):
            print(path)
    if args.save:
        save(runs, args.save)
        print(f"wrote {args.save}")
    if args.serve:
        rec, layout = recording(runs)
        url = rec.serve_grpc(grpc_port=args.port, default_blueprint=layout)
        send(rec, runs)
        rr.serve_web_viewer(web_port=args.web_port, open_browser=False, connect_to=url)
        print(f"serving {url}\n  native viewer: rerun {url}\n"
              f"  web viewer:    http://<this host>:{args.web_port}/?url={url}\nCtrl-C to stop")
        try:
            while True:
                time.sleep(3600)
        finally:
            rec.disconnect()
    if not (args.save or args.serve or args.png):
        rec, layout = recording(runs)
        try:
            rec.spawn(default_blueprint=layout)
        except Exception as exc:  # no display, no viewer binary: say what to do instead
            raise CosimError(f"cannot open the Rerun viewer ({exc}); use --save OUT.rrd or --serve") from exc
        send(rec, runs)
        rec.flush()
    return 0
