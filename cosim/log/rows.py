"""Row k of a run: :class:`Sample`, and :func:`assemble`, the one way samples become a :class:`RunLog`.

Every path that produces a run makes the same rows and the same result: the in-process
loop (:mod:`cosim.execution.closed_loop`, its recorder), the reader of an MCAP log
(:func:`cosim.log.reader.read_log`) and the live view (:func:`cosim.log.reader.from_messages`).
A sample's parts are either the messages a log holds for it (``PlantState`` fields,
``Control``, ``HorizonSolution``, ``Estimate``) or, in process, the objects they are made of
(``controller.result.ControlResult``, ``controller.estimator.Estimate``); :func:`assemble`
reads either alike, so ``cosim.simulate(sc)`` equals ``cosim.read_log(res.save(path))`` array
for array (bit for bit: doubles travel unchanged).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from operator import attrgetter
from pathlib import Path
from typing import Any

import numpy as np

from controller.metrics import RunMetrics
from controller.result import ControlResult
from cosim.errors import LogError
from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD, write_closed_loop


@dataclass(frozen=True)
class RunEnd:
    """The run's :class:`cosim.messages.EndOfRun`, if it was logged."""

    samples: int
    ok: bool
    reason: str
    node: str
    code: str


@dataclass(slots=True, eq=False)
class Sample:
    """What a run holds for sample ``k`` (read-only by convention: built once per sample).

    Attributes
    ----------
    k : int
    t_ns : int
        ``k * Ts`` [ns].
    x : sequence of float, shape (nx,)
        The plant's true state.
    y : sequence of float, shape (ny,)
        What the controller received; empty when it received ``x``.
    signals : sequence of float, shape (nsignals,)
        A system plant's component outputs behind no state; empty for other plants.
    deadline_miss : bool
        Real time: the control of sample ``k - 1`` missed its tick.
    wall_time_ns : int
        Wall clock [ns] at which the plant published the state (0: not published).
    control : Control or ControlResult, optional
        The controller's answer: ``u``, ``x_ref``, ``constraint``, ``solve_time_ns``,
        ``iterations``, ``status``, ``candidate``, ``residual``, ``fallback``, ``cost``,
        ``predicted_margin`` (and ``optimizer_time_ns`` in process). None: not controlled
        (the final state, or a control that was not logged).
    horizon : HorizonSolution or ControlResult, optional
        The plan behind the control: ``t`` (N+1,), ``x`` and ``lam`` (N+1, nx), ``u`` or
        ``u_hat`` (N+1, nu), flattened in a message.
    estimate : Estimate message or ``controller.estimator.Estimate``, optional
        ``x``, ``p_diag`` (nx,), ``innovation`` (ny,), ``time_ns``.
    """

    k: int
    t_ns: int
    x: Sequence[float] = ()
    y: Sequence[float] = ()
    signals: Sequence[float] = ()
    deadline_miss: bool = False
    wall_time_ns: int = 0
    control: Any = None
    horizon: Any = None
    estimate: Any = None


#: The arrays of a :class:`RunLog` that the controller's side fills: one row per controlled sample.
CONTROL_SIDE = ("x_ref", "constraint", "u", "solve_time", "optimizer_time", "iterations", "status", "candidate",
                "residual", "fallback", "cost", "predicted_margin", "horizon_t", "x_hat", "lam", "u_hat", "x_est",
                "p_diag", "innovation", "estimate_time")


@dataclass(frozen=True, eq=False)
class RunLog:
    """A run as time-major arrays: what :func:`cosim.simulate` returns and :func:`cosim.read_log` reads.

    The one result shape of a run, whatever produced it (in process, a zenoh run's log, the
    live view's batches). The samples are the union of those with a state and those with a
    control, sorted; a field whose part is missing for a sample is NaN (or ``""`` / ``False``
    / 0). A whole run of K controlled samples has ``K + 1`` states (the final ``x_K`` is
    logged, not controlled) and K controls: the state-side arrays (``k``, ``t_ns``, ``t``,
    ``x``, ``y``, ``deadline_miss``, ``wall_time_ns``) have ``K + 1`` rows, the control-side
    ones (:data:`CONTROL_SIDE`) ``K`` rows. Precisely: the control-side arrays leave out the
    last sample when it has a state and no control. :meth:`by_row` gives every array one row
    per sample, the layout the views index.

    Attributes
    ----------
    k : ndarray of int64, shape (K+1,)
    t_ns : ndarray of int64, shape (K+1,)
        ``k * Ts`` [ns].
    t : ndarray, shape (K+1,)
        ``t_ns`` in s.
    x : ndarray, shape (K+1, nx)
        The plant's true state.
    x_ref : ndarray, shape (K, nx)
        Reference at the controlled samples.
    constraint : ndarray, shape (K, nc)
        ``C_i(x_k)``; ``<= 0`` is admissible.
    u : ndarray, shape (K, nu)
        The control answered for sample k, held over ``[t_k, t_k + Ts)``.
    solve_time : ndarray, shape (K,)
        The controller's time per sample [s]: in process its own step (the estimator's
        update included), in a zenoh run the node's clock from the state to the command.
    optimizer_time : ndarray, shape (K,)
        The numerical solver's call alone [s] (in process; NaN where not known, and in logs).
    iterations : ndarray of int64, shape (K,)
    status, candidate : ndarray of str, shape (K,)
    residual, cost : ndarray, shape (K,)
        Of the solution behind the control; NaN where the control is a fallback (the shifted
        previous plan: no root was accepted that sample, so it has no residual or cost of its own).
    fallback : ndarray of bool, shape (K,)
    deadline_miss : ndarray of bool, shape (K+1,)
    predicted_margin : ndarray, shape (K,)
        Margin of each predicted path, finely evaluated (NaN where not logged).
    horizon_t : ndarray, shape (K, N+1)
        Horizon grid [s].
    x_hat, lam : ndarray, shape (K, N+1, nx)
        Predicted state and co-state (``lam`` is NaN for methods without co-state).
    u_hat : ndarray, shape (K, N+1, nu)
    run_id : str
    metadata : dict of str to dict of str to str
        The MCAP metadata records by name (in process: those its log would have).
    state_names, input_names : tuple of str
    counts : dict of str to int
        Messages per topic.
    end : RunEnd or None
    wall_time_ns : ndarray of int64, shape (K+1,)
        Wall clock [ns] at which the plant published each state (0 where none was published).
    truncated : bool
        Read with ``salvage`` from a file whose end is missing or damaged.
    y : ndarray, shape (K+1, ny)
        What the controller received (no columns when the plant sent its state, and in logs
        of schema version 1).
    x_est, p_diag : ndarray, shape (K, nx)
        The estimate the solve started from and its covariance's diagonal (no columns
        without an estimator, and in older logs).
    innovation : ndarray, shape (K, ny)
    estimate_time : ndarray, shape (K,)
        Wall time of the estimator's step [s] (NaN where none).
    signals : ndarray, shape (K+1, nsignals)
        A system plant's component outputs behind no state (:attr:`signal_names`); no
        columns for other plants and in logs of schema version < 3.
    results : tuple of ControlResult
        In process only: the controller's result per controlled sample, as returned (empty
        when read from a log, which keeps their arrays above).
    estimates : tuple
        In process only: the estimator's result per controlled sample
        (``controller.estimator.Estimate``; empty without an estimator and when read).
    """

    k: np.ndarray
    t_ns: np.ndarray
    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    constraint: np.ndarray
    u: np.ndarray
    solve_time: np.ndarray
    optimizer_time: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    candidate: np.ndarray
    residual: np.ndarray
    fallback: np.ndarray
    cost: np.ndarray
    deadline_miss: np.ndarray
    predicted_margin: np.ndarray
    horizon_t: np.ndarray
    x_hat: np.ndarray
    lam: np.ndarray
    u_hat: np.ndarray
    run_id: str
    metadata: dict[str, dict[str, str]]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    counts: dict[str, int]
    end: RunEnd | None
    wall_time_ns: np.ndarray
    y: np.ndarray
    x_est: np.ndarray
    p_diag: np.ndarray
    innovation: np.ndarray
    estimate_time: np.ndarray
    signals: np.ndarray
    truncated: bool = False
    results: tuple[ControlResult, ...] = field(default=(), repr=False)
    estimates: tuple[Any, ...] = field(default=(), repr=False)

    def save(self, path: str | os.PathLike[str], run_id: str = "inprocess") -> Path:
        """Write this in-process run as the MCAP log a zenoh run of its scenario writes; return the path.

        Raises
        ------
        LogError
            This run was read from a log (it keeps no controller results to write).
        """
        if len(self.results) != self.u.shape[0]:
            raise LogError("only a run made in process can be saved: a run read from a log is saved already")
        metadata = {k: v for k, v in self.metadata.get(RUN_RECORD, {}).items() if k != "run_id"}
        scenario = self.metadata.get(SCENARIO_RECORD, {})
        Ts = float(metadata.get("Ts", self.Ts))
        write_closed_loop(path, run_id, Ts, self, metadata=metadata, scenario_toml=scenario.get("toml", ""),
                          scenario_resolved=scenario.get("resolved", ""))
        return Path(path)

    @property
    def samples(self) -> int:
        """Number of samples (``K + 1`` for a whole run: its states)."""
        return int(self.k.size)

    @property
    def controlled(self) -> np.ndarray:
        """Which rows of the control-side arrays carry a control, shape (K,) of bool."""
        return self.status != ""

    def by_row(self) -> RunLog:
        """This log with one row per sample ``k`` in every array: the control-side arrays get a
        row of NaN (``""``, ``False``, 0) for the final state, as views indexed by ``k`` want."""
        n = self.k.size
        padded = {}
        for name in CONTROL_SIDE:
            value = getattr(self, name)
            if value.shape[0] < n:
                fill = {"U": "", "b": False, "i": 0}.get(value.dtype.kind, np.nan)
                tail = np.full((n - value.shape[0], *value.shape[1:]), fill, dtype=value.dtype)
                padded[name] = np.concatenate([value, tail])
        return dataclasses.replace(self, **padded) if padded else self

    @property
    def metrics(self) -> RunMetrics:
        """The run's metrics over its controlled rows (:class:`controller.metrics.RunMetrics`)."""
        rows = self.controlled
        x = self.x[: rows.size]
        return RunMetrics.of(x[rows], self.x_ref[rows], self.constraint[rows], self.solve_time[rows],
                             self.fallback[rows], self.status[rows], self.deadline_miss, self.constraint_names,
                             self.predicted_margin[rows])

    @property
    def schema_version(self) -> int:
        """The message schema's version the log was written with (1 for logs that do not say)."""
        text = self.metadata.get(RUN_RECORD, {}).get("schema_version", "1")
        return int(text) if text.isdigit() else 1

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of the measurement columns ``y`` (``y1 ... yny`` for a log that does not name them)."""
        return names(_json(self.metadata.get(RUN_RECORD, {}).get("output_names", "")), "y", self.y.shape[1])

    @property
    def signal_names(self) -> tuple[str, ...]:
        """Names of the columns of ``signals`` (``component.variable``; ``s1 ...`` for a log that does not name them)."""
        return names(_json(self.metadata.get(RUN_RECORD, {}).get("signal_names", "")), "s", self.signals.shape[1])

    @property
    def constraint_names(self) -> tuple[str, ...]:
        """Names of the constraint columns (``C1 ... Cnc`` for a log that does not name them)."""
        return names(_json(self.metadata.get(RUN_RECORD, {}).get("constraint_names", "")), "C",
                     self.constraint.shape[1])

    @property
    def wall_s(self) -> float:
        """Wall time from the first to the last state the plant published [s] (NaN if < 2)."""
        published = self.wall_time_ns[self.wall_time_ns > 0]
        return float(published.max() - published.min()) * 1e-9 if published.size >= 2 else math.nan

    @property
    def Ts(self) -> float:
        """Sampling period [s]: the median spacing of the sample times (NaN if < 2 rows)."""
        if self.k.size < 2:
            return math.nan
        return float(np.median(np.diff(self.t_ns) / np.diff(self.k))) * 1e-9

    @property
    def scenario_resolved(self) -> dict[str, Any]:
        """The resolved scenario (empty if the log has none or it is not a JSON object)."""
        value = _json(self.metadata.get(SCENARIO_RECORD, {}).get("resolved", ""))
        return value if isinstance(value, dict) else {}


def names(given: Any, stem: str, n: int) -> tuple[str, ...]:
    """``given`` if it is a list of ``n`` str, else ``stem1 ... stem<n>``: the one place fallback names are made."""
    if isinstance(given, list | tuple) and len(given) == n and all(isinstance(s, str) for s in given):
        return tuple(given)
    return tuple(f"{stem}{i + 1}" for i in range(n))


def assemble(samples: Sequence[Sample], *, run_id: str, metadata: dict[str, dict[str, str]],
             counts: dict[str, int] | None = None, end: Any = None, results: Sequence[ControlResult] = (),
             estimates: Sequence[Any] = ()) -> RunLog:
    """The :class:`RunLog` of ``samples`` (sorted by ``k``, one per ``k``).

    Parameters
    ----------
    samples : sequence of Sample
        Sorted by ``k``; the last one's control-side arrays are left out when it has no control.
    run_id : str
    metadata : dict
        The log's metadata records by name (names of states, inputs, constraints, outputs).
    counts : dict of str to int, optional
        Messages per topic.
    end : EndOfRun message or RunEnd, optional
    results, estimates : sequence, optional
        In process: the objects behind the controls and estimates (:attr:`RunLog.results`).

    Raises
    ------
    ValueError, IndexError, OverflowError
        Parts whose lengths cannot be one array (the reader turns these into a LogError).
    """
    final = bool(samples) and samples[-1].control is None
    controlled = samples[:-1] if final else samples
    K = len(controlled)
    controls = [s.control for s in controlled]
    horizons = [s.horizon for s in controlled]
    estimates_ = [s.estimate for s in controlled]
    in_process = bool(controls) and isinstance(controls[0], ControlResult)
    # Widths come from the stacked rows (one shape: the rows' own), else from the longest row.
    x, x_ref = _matrix([s.x for s in samples]), _matrix(_field(controls, "x_ref"))
    nx = max(x.shape[1], x_ref.shape[1])
    x, x_ref = _widen(x, nx), _widen(x_ref, nx)
    u = _matrix(_field(controls, "u"))
    nu = u.shape[1]
    horizon_t = _matrix(_field(horizons, "t"))
    n1 = horizon_t.shape[1]
    y = _matrix([s.y for s in samples])
    signals = _matrix([s.signals for s in samples])
    x_est = _matrix(_field(estimates_, "x"))
    if in_process:  # floats and ints of the results themselves, no per-row defaults to apply
        optimizer_ns = _scalar(controls, "optimizer_time_ns", -1, float)
        optimizer_ns[optimizer_ns < 0] = np.nan
        margin = _scalar(controls, "predicted_margin", np.nan, float)
    else:
        optimizer_ns = np.full(K, np.nan)
        margin = np.array([_margin(c) for c in controls], dtype=float)
    hu = "u_hat" if in_process else "u"
    resolved = _json(metadata.get(SCENARIO_RECORD, {}).get("resolved", ""))
    if end is not None and not isinstance(end, RunEnd):
        end = RunEnd(int(end.samples), bool(end.ok), end.reason, end.node, end.code)
    t_ns = np.array([s.t_ns for s in samples], dtype=np.int64)
    return RunLog(
        k=np.array([s.k for s in samples], dtype=np.int64),
        t_ns=t_ns,
        t=t_ns * 1e-9,
        x=x,
        y=y,
        deadline_miss=np.array([s.deadline_miss for s in samples], dtype=bool),
        wall_time_ns=np.array([s.wall_time_ns for s in samples], dtype=np.int64),
        x_ref=x_ref,
        constraint=_matrix(_field(controls, "constraint")),
        u=u,
        solve_time=_scalar(controls, "solve_time_ns", np.nan, float) * 1e-9,
        optimizer_time=optimizer_ns * 1e-9,
        iterations=_scalar(controls, "iterations", 0, np.int64),
        status=_scalar(controls, "status", "", str),
        candidate=_scalar(controls, "candidate", "", str),
        residual=_scalar(controls, "residual", np.nan, float),
        fallback=_scalar(controls, "fallback", False, bool),
        cost=_scalar(controls, "cost", np.nan, float),
        predicted_margin=margin,
        horizon_t=horizon_t,
        x_hat=_matrix(_field(horizons, "x"), n1 * nx).reshape(K, n1, nx),
        lam=_matrix(_field(horizons, "lam"), n1 * nx).reshape(K, n1, nx),
        u_hat=_matrix(_field(horizons, hu), n1 * nu).reshape(K, n1, nu),
        x_est=x_est,
        p_diag=_matrix(_field(estimates_, "p_diag"), x_est.shape[1]),
        innovation=_matrix(_field(estimates_, "innovation"), y.shape[1]),
        estimate_time=_scalar(estimates_, "time_ns", np.nan, float) * 1e-9,
        signals=signals,
        run_id=run_id,
        metadata=metadata,
        state_names=names(_find_key(resolved, "state_names"), "x", nx),
        input_names=names(_find_key(resolved, "input_names"), "u", nu),
        counts=dict(counts or {}),
        end=end,
        results=tuple(results),
        estimates=tuple(estimates),
    )


def _field(rows: list[Any], name: str) -> list[Any]:
    """Each row's ``name`` (a message's repeated field as a list, an array as is), ``()`` where missing."""
    if None not in rows and rows and isinstance(getattr(rows[0], name, None), np.ndarray):
        return list(map(attrgetter(name), rows))  # in process: every row, every field
    return [getattr(row, name, ())[:] if row is not None else () for row in rows]  # [:]: a repeated field, fast


def _matrix(values: list[Any], n: int | None = None) -> np.ndarray:
    """(len(values), n) of float from rows of n values each (arrays of any shape); short or missing rows
    are NaN-padded. ``n`` None: the rows' width (the longest row's where they differ)."""
    rows = len(values)
    if n == 0 or rows == 0:
        return np.empty((rows, n or 0))
    first = values[0]
    if isinstance(first, np.ndarray) and first.ndim and first.size and (n is None or n == first.size):
        # In process: arrays of one shape; concatenated along their first axis (a third cheaper
        # than np.array, and than flattening them first).
        try:
            flat = np.concatenate(values)
        except ValueError:  # shapes that do not line up: the general path below
            flat = None
        if flat is not None and flat.size == rows * first.size:
            return flat.reshape(rows, first.size).astype(float, copy=False)
    try:
        out = np.array(values)  # float64 from doubles; a dtype argument costs a third more
    except ValueError:  # ragged: some rows are short or missing
        out = None
    if out is not None and out.ndim and out.shape[0] == rows:
        if n is None and out.size == 0:
            return np.empty((rows, 0))
        if n is None or out.size == rows * n:
            return out.reshape(rows, -1).astype(float, copy=False)
    flat = [np.ravel(v) for v in values]
    n = max(v.size for v in flat) if n is None else n
    out = np.full((rows, n), np.nan)
    for i, v in enumerate(flat):
        used = min(v.size, n)
        out[i, :used] = v[:used]
    return out


def _widen(a: np.ndarray, n: int) -> np.ndarray:
    """``a`` (rows, m <= n) NaN-padded to n columns."""
    return a if a.shape[1] == n else np.hstack([a, np.full((a.shape[0], n - a.shape[1]), np.nan)])


def _scalar(rows: list[Any], name: str, fill: Any, dtype: Any) -> np.ndarray:
    if None not in rows:
        return np.array(list(map(attrgetter(name), rows)), dtype=dtype)
    return np.array([getattr(r, name) if r is not None else fill for r in rows], dtype=dtype)


def _margin(control: Any) -> float:
    """The predicted margin of a control: a float in process, a 0-or-1 repeated field in a message."""
    if control is None:
        return math.nan
    value = getattr(control, "predicted_margin", ())
    if isinstance(value, float):
        return value
    return float(value[0]) if len(value) else math.nan


def _json(text: str) -> Any:
    try:
        return json.loads(text) if text else None
    except json.JSONDecodeError:
        return None


def _find_key(tree: Any, key: str) -> Any:
    """The first value stored under ``key`` anywhere in a JSON tree (breadth first)."""
    queue = [tree]
    while queue:
        node = queue.pop(0)
        if isinstance(node, dict):
            if key in node:
                return node[key]
            queue.extend(node.values())
        elif isinstance(node, list):
            queue.extend(node)
    return None
