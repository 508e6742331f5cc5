"""The paper's figures as PNG from runs read from MCAP logs (``cosim plot``).

- ``fig2_phase_plane.png``: the phase plane with the forbidden disk(s) and the reference
  path (Fig. 2); with several logs ``fig5_phase_plane_overlay.png`` overlays them (Fig. 5),
  each run labelled by its scenario and method (or run id);
- ``fig3_states.png``: the populations against their references and the tracking errors;
- ``fig4_controls.png``: the control components;
- ``fig6_solve_time_histogram.png``: the solve-time histogram against Ts.
"""
from __future__ import annotations

import os
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")  # files only: never needs a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from cosim.errors import LogError  # noqa: E402
from cosim.log.labels import run_names  # noqa: E402
from cosim.log.reader import RunLog  # noqa: E402
from cosim.log.regions import disks  # noqa: E402

COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b")
_STYLE = {
    "figure.dpi": 110, "savefig.dpi": 150, "axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False,
    "axes.spines.right": False, "legend.frameon": False, "font.size": 10,
}


def _label(run: RunLog, runs: Sequence[RunLog]) -> str:
    return run_names(runs)[[id(r) for r in runs].index(id(run))] if len(runs) > 1 else "state"


def _controlled(values: np.ndarray, run: RunLog) -> np.ndarray:
    """A state-side array (K+1 rows) cut to the controlled samples (K rows)."""
    return values[: run.u.shape[0]]


def _error(run: RunLog, j: int) -> np.ndarray:
    """Tracking error of state ``j`` at the controlled samples, shape (K,)."""
    return _controlled(run.x[:, j], run) - run.x_ref[:, j]


def phase_plane(runs: Sequence[RunLog]) -> plt.Figure:
    """Fig. 2 (Fig. 5 with several runs): x2 over x1, the disk and the reference path."""
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    drawn: set[tuple[float, ...]] = set()
    for i, run in enumerate(runs):
        color = COLORS[i % len(COLORS)]
        for center, radius in disks(run):
            key = (*center.round(9), round(radius, 9))
            if center.size >= 2 and key not in drawn:
                drawn.add(key)
                ax.add_patch(Circle(center[:2], radius, facecolor="#d62728", alpha=0.18, edgecolor="#d62728",
                                    lw=1.2, label="forbidden region C(x) > 0" if len(drawn) == 1 else None,
                                    zorder=1))
        if i == 0 and np.isfinite(run.x_ref[:, :2]).any():
            ax.plot(run.x_ref[:, 0], run.x_ref[:, 1], "--", color="0.35", lw=1.2, label="reference", zorder=2)
        ax.plot(run.x[:, 0], run.x[:, 1], color=color, lw=1.6, label=_label(run, runs), zorder=3)
        ax.plot(run.x[0, 0], run.x[0, 1], "o", color=color, ms=6, zorder=4)
        ax.plot(run.x[-1, 0], run.x[-1, 1], "s", color=color, ms=5, zorder=4)
    names = runs[0].state_names
    ax.set_xlabel(f"{names[0]} $x_1$")
    ax.set_ylabel(f"{names[1]} $x_2$")
    ax.set_title("Phase plane (o start, \u25a1 end)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    fig.tight_layout()
    return fig


def states(runs: Sequence[RunLog]) -> plt.Figure:
    """Fig. 3: each state against its reference (top) and its tracking error (bottom)."""
    nx = runs[0].x.shape[1]
    fig, axes = plt.subplots(2, nx, figsize=(5.0 * nx, 6.4), sharex=True, squeeze=False)
    for j in range(nx):
        top, bottom = axes[0, j], axes[1, j]
        for i, run in enumerate(runs):
            color = COLORS[i % len(COLORS)]
            label = _label(run, runs) if len(runs) > 1 else f"$x_{j + 1}$"
            top.plot(run.t, run.x[:, j], color=color, lw=1.4, label=label)
            bottom.plot(_controlled(run.t, run), _error(run, j), color=color, lw=1.2, label=label)
        if np.isfinite(runs[0].x_ref[:, j]).any():
            top.plot(_controlled(runs[0].t, runs[0]), runs[0].x_ref[:, j], "--", color="0.35", lw=1.1,
                     label=f"$x_{{r_{j + 1}}}$")
        bottom.axhline(0.0, color="0.35", lw=0.8)
        top.set_title(f"{runs[0].state_names[j]}")
        top.set_ylabel(f"$x_{j + 1}$")
        bottom.set_ylabel(f"$\\tilde x_{j + 1} = x_{j + 1} - x_{{r_{j + 1}}}$")
        bottom.set_xlabel("t [s]")
        top.legend(loc="best")
        _zoom_error(bottom, runs, j)
    fig.suptitle("Time evolution and tracking errors")
    fig.tight_layout()
    return fig


def _zoom_error(ax: plt.Axes, runs: Sequence[RunLog], j: int) -> None:
    """Clip the error axis to the settled part when a transient dwarfs it, and say so."""
    tail = np.concatenate([_error(r, j)[r.samples // 5:] for r in runs])
    full = np.concatenate([_error(r, j) for r in runs])
    tail, full = tail[np.isfinite(tail)], full[np.isfinite(full)]
    if tail.size and full.size:
        span = max(float(np.max(np.abs(tail))), 1e-12) * 3
        if np.max(np.abs(full)) > 4 * span:
            ax.set_ylim(-span, span)
            ax.text(0.98, 0.95, "transient clipped", transform=ax.transAxes, ha="right", va="top",
                    fontsize=8, color="0.4")


def controls(runs: Sequence[RunLog]) -> plt.Figure:
    """Fig. 4: the control components over time."""
    nu = runs[0].u.shape[1]
    fig, axes = plt.subplots(nu, 1, figsize=(8.0, 2.6 * nu + 0.6), sharex=True, squeeze=False)
    for j in range(nu):
        ax = axes[j, 0]
        for i, run in enumerate(runs):
            ax.step(_controlled(run.t, run), run.u[:, j], where="post", color=COLORS[i % len(COLORS)], lw=1.2,
                    label=_label(run, runs) if len(runs) > 1 else None)
        ax.set_ylabel(f"{runs[0].input_names[j]} $u_{j + 1}$")
        if len(runs) > 1:
            ax.legend(loc="best")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Control components")
    fig.tight_layout()
    return fig


def solve_time_histogram(runs: Sequence[RunLog]) -> plt.Figure:
    """Fig. 6: histogram of the solve times [ms] of each run, with Ts marked."""
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    values = [r.solve_time[np.isfinite(r.solve_time)] * 1e3 for r in runs]
    pooled = np.concatenate(values) if values else np.zeros(0)
    hi = float(np.percentile(pooled, 99.5)) if pooled.size else 1.0
    edges = np.linspace(0.0, hi if hi > 0 else 1.0, 50)
    for i, (run, v) in enumerate(zip(runs, values, strict=True)):
        if v.size == 0:
            continue
        label = f"{_label(run, runs)}: mean {v.mean():.3g} ms, SD {v.std():.2g} ms, max {v.max():.3g} ms"
        clipped = np.clip(v, 0, edges[-1])
        color = COLORS[i % len(COLORS)]
        ax.hist(clipped, bins=edges, color=color, alpha=0.25, histtype="stepfilled")
        ax.hist(clipped, bins=edges, color=color, lw=1.4, histtype="step", label=label)
    ts = runs[0].Ts * 1e3
    if np.isfinite(ts) and ts <= edges[-1] * 1.5:
        ax.axvline(ts, color="k", lw=1.2, ls="--", label=f"Ts = {ts:.3g} ms")
    elif np.isfinite(ts):
        # A legend entry, not a free text: the legend places it without overlapping anything.
        ax.plot([], [], " ", label=f"Ts = {ts:.3g} ms (off scale, to the right)")
    ax.set_xlabel("solve time [ms] (values above the 99.5th percentile in the last bin)")
    ax.set_ylabel("samples")
    ax.set_title("Histogram of the computational time")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


FIGURES = {
    "fig2_phase_plane.png": phase_plane,
    "fig3_states.png": states,
    "fig4_controls.png": controls,
    "fig6_solve_time_histogram.png": solve_time_histogram,
}


#: The phase plane's file when several runs overlay on it.
OVERLAY = "fig5_phase_plane_overlay.png"


def write_figures(runs: Sequence[RunLog], out: str | os.PathLike[str]) -> list[str]:
    """Write :data:`FIGURES` for ``runs`` into directory ``out`` (with several runs, the phase
    plane is the overlay :data:`OVERLAY`); return the paths."""
    runs = [r for r in runs if r.samples]
    if not runs:
        raise LogError("the logs hold no samples to plot")
    if any(r.x.shape[1] < 2 for r in runs):
        raise LogError("the phase plane needs at least two states")
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise LogError(f"cannot create {os.fspath(out)!r}: {exc.strerror}") from exc
    paths = []
    with plt.rc_context(_STYLE):
        for name, make in FIGURES.items():
            if make is phase_plane and len(runs) > 1:
                name = OVERLAY  # the paper's Fig. 5: several runs on one phase plane
            fig = make(runs)
            path = os.path.join(os.fspath(out), name)
            fig.savefig(path)
            plt.close(fig)
            paths.append(path)
    return paths
