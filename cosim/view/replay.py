"""MCAP logs in Rerun (``cosim replay``), in the layout of :mod:`cosim.view.blueprint`.

Every log becomes one run under ``/<run label>/`` of a single recording, so several logs
overlay in the same views (the paper's Fig. 5). The rows go in bulk with ``send_columns``
through :class:`cosim.view.series.RunSeries`, the same code the live view streams with
(its docstring lists the entities).
"""
from __future__ import annotations

import os
import time
from collections.abc import Sequence

from cosim.log.reader import RunLog
from cosim.view.blueprint import Blueprint, blueprint, phase_bounds
from cosim.view.components import component_states
from cosim.view.series import PALETTE, RecordingStream, RunSeries, histogram_edges, new_recording


def labels(runs: Sequence[RunLog]) -> list[str]:
    """Entity-path root of each run: its run id, made unique by a suffix."""
    seen: dict[str, int] = {}
    out = []
    for run in runs:
        base = run.run_id or "run"
        seen[base] = seen.get(base, 0) + 1
        out.append(base if seen[base] == 1 else f"{base}_{seen[base]}")
    return out


def layout(runs: Sequence[RunLog]) -> Blueprint:
    """The shared layout, its phase plane fitted to the states and references of ``runs``, a tab per
    component of their system plants."""
    xy = [a[:, :2] for r in runs for a in (r.x, r.x_ref) if a.shape[1] >= 2]
    components = list(dict.fromkeys(c for r in runs for c in component_states(r)))
    return blueprint(labels(runs), phase_bounds(xy), estimation=any(r.x_est.shape[1] for r in runs),
                     components=components)


def recording(runs: Sequence[RunLog]) -> tuple[RecordingStream, Blueprint]:
    """A fresh recording stream (not yet connected to a sink) and the layout for ``runs``."""
    names = labels(runs)
    rec = new_recording(f"replay-{'-'.join(names)}-{time.time_ns()}")
    return rec, layout(runs)


def send(rec: RecordingStream, runs: Sequence[RunLog]) -> None:
    """Send every run's columns to ``rec`` (connect its sink first)."""
    names = labels(runs)
    edges = histogram_edges([r.solve_time for r in runs])
    rec.send_recording_name(" vs ".join(names))
    for i, (run, label) in enumerate(zip(runs, names, strict=True)):
        series = RunSeries(rec, label, PALETTE[i % len(PALETTE)])
        series.send(run)
        series.send_summary(edges)
        series.send_Ts()


def save(runs: Sequence[RunLog], path: str | os.PathLike[str]) -> None:
    """Write the recording of ``runs`` with its layout to an ``.rrd`` file (headless)."""
    rec, layout_ = recording(runs)
    rec.save(os.fspath(path), default_blueprint=layout_)
    send(rec, runs)
    rec.flush()
    rec.disconnect()
