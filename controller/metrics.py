"""The numbers that judge a closed loop, computed in one place.

Every report of a run - the in-process loop, the summary of ``cosim run``, ``cosim inspect``
and the benchmark tables - takes its tracking error, constraint margin, violations,
solve-time statistics and fallback counts from :meth:`RunMetrics.of`, so the same run gives
the same numbers whichever way it was made or read.

Conventions: times in seconds; a margin is ``min_k -max_i C_i(x_k)`` (negative: a forbidden
region was entered) and is ``inf`` when the problem has no constraint; a statistic over no
samples is NaN. The arrays are those of the controlled samples ``k = 0 .. K-1`` (the final
state ``x_K`` has no control and no reference of its own).

**Stalled.** A run that kept its constraints can still fail by stopping in front of one (a
driftless vehicle heading at an obstacle: a local minimum of the penalised cost). Such a run
is *stalled*: it has a constraint and entered none, it ends away from its reference (its
final distance ``||x_k - x_ref(t_k)||`` is more than :data:`AT_REFERENCE` of the largest
over the run), and over the last :data:`STALL_SHARE` of its samples it came no closer to the
reference than ``1 - STALL_PROGRESS`` of the closest it had been before and did not move:
every state of that stretch lies within :data:`STALL_MOTION` of the final distance from the
final state. Runs of fewer than :data:`STALL_MIN_SAMPLES` samples are not judged. (Without the
motion test, a vehicle accelerating from rest over a short run, whose distance to a goal at
rest grows with its speed, was "stalled"; there the states spread 1.5-14 % of the distance
over the stretch, a parked unicycle's less than 0.005 %.) The distance is over every state, weighted
or not (a heading the cost does not weigh counts too: a unicycle at its goal ends ~0.3 rad off,
3 % of its 10 m start). A stalled run is reported as such, never as a plain success.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: Stalled: judged over this last share of the run's samples...
STALL_SHARE = 0.2
#: ... in which the closest distance to the reference must improve on the closest before by this fraction...
STALL_PROGRESS = 0.01
#: ... unless the run ends within this fraction of its largest distance (at its reference)...
AT_REFERENCE = 0.1
#: ... or moved over it farther than this fraction of its final distance from its final state.
STALL_MOTION = 0.003
#: Runs shorter than this are not judged.
STALL_MIN_SAMPLES = 100


@dataclass(frozen=True)
class SolveTimeStats:
    """Solve-time statistics over a run [s]; NaN over no samples.

    Attributes
    ----------
    mean, median, p99, max, sd : float
        Mean, median, 99th percentile, maximum and standard deviation [s].
    """

    mean: float
    median: float
    p99: float
    max: float
    sd: float

    @classmethod
    def of(cls, seconds: np.ndarray) -> SolveTimeStats:
        """Statistics of the finite entries of ``seconds`` (K,) [s]."""
        s = np.asarray(seconds, dtype=float)
        s = s[np.isfinite(s)]
        if s.size == 0:
            return cls(*(np.nan,) * 5)
        return cls(float(s.mean()), float(np.median(s)), float(np.percentile(s, 99)), float(s.max()), float(s.std()))

    @property
    def in_words(self) -> str:
        """The statistics as ``cosim run`` and ``cosim inspect`` print them, in microseconds."""
        us = 1e6
        return (f"median {self.median * us:.1f} us, p99 {self.p99 * us:.1f} us, max {self.max * us:.1f} us "
                f"(mean {self.mean * us:.1f} us)")


def tracking_errors(x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """``||x_k - x_ref(t_k)||`` per sample, shape (K,), from ``x`` and ``x_ref`` (K, nx)."""
    x, x_ref = np.asarray(x, dtype=float), np.asarray(x_ref, dtype=float)
    if x.shape[1] == 0:
        return np.full(x.shape[0], np.nan)
    return np.linalg.norm(x - x_ref, axis=1)


def constraint_margins(constraint: np.ndarray) -> np.ndarray:
    """``-max_i C_i(x_k)`` per sample, shape (K,), from ``constraint`` (K, nc); ``inf`` if ``nc = 0``."""
    c = np.asarray(constraint, dtype=float)
    if c.shape[1] == 0:
        return np.full(c.shape[0], np.inf)
    return -c.max(axis=1)


@dataclass(frozen=True)
class ConstraintMetrics:
    """How one constraint ``C_i(x) <= 0`` fared over a run.

    Attributes
    ----------
    name : str
    margin : float
        ``min_k -C_i(x_k)``: > 0 kept out, < 0 entered.
    violations : int
        Samples with ``C_i(x_k) > 0``.
    """

    name: str
    margin: float
    violations: int

    @property
    def kept(self) -> bool:
        """True if no sample violated the constraint."""
        return self.violations == 0

    @property
    def verdict(self) -> str:
        """In words: kept out, or ENTERED and for how many samples."""
        if self.kept:
            return f"kept out: min margin {self.margin:.3g}"
        return f"ENTERED: min margin {self.margin:.3g}, {self.violations} samples inside"


@dataclass(frozen=True)
class RunMetrics:
    """How well a closed loop tracked, kept its constraints and solved in time.

    Attributes
    ----------
    samples : int
        Controlled samples K.
    tracking_error : float
        Mean over the samples of ``||x_k - x_ref(t_k)||`` (the paper's "Mean Ref. Tr. Er."),
        over the samples where both are finite.
    constraint_margin : float
        ``min_k -max_i C_i(x_k)``: > 0 stayed admissible, < 0 entered a forbidden region;
        ``inf`` without constraints.
    violations : int
        Samples with some ``C_i(x_k) > 0``.
    solve_time : SolveTimeStats
        [s].
    fallbacks : int
        Samples whose control came from the shifted previous solution.
    not_converged : int
        Samples whose solver status is not ``"converged"``.
    deadline_misses : int
        Real-time mode: samples over which the previous control was held.
    statuses : dict of str to int
        Samples per solver status.
    constraints : tuple of ConstraintMetrics
        Each constraint's margin and violations, in the problem's order.
    predicted_margin : float
        ``min_k`` of each sample's predicted-path margin (``ControlResult.predicted_margin``:
        every constraint along the horizon; the logged runs carry it on the fine grid,
        ``cosim.execution.closed_loop.check_plan``): > 0 the predicted paths kept out too; NaN where
        the run does not carry it.
    predicted_violations : int
        Samples whose predicted path entered a forbidden region.
    final_error : float
        ``||x_k - x_ref(t_k)||`` at the last controlled sample (NaN if not finite).
    at_reference : bool
        The run ends at its reference: ``final_error`` is at most :data:`AT_REFERENCE` of the
        largest distance over the run.
    stalled : bool
        Kept out, but stopped approaching its reference (module docstring).
    """

    samples: int
    tracking_error: float
    constraint_margin: float
    violations: int
    solve_time: SolveTimeStats
    fallbacks: int
    not_converged: int
    deadline_misses: int = 0
    statuses: dict[str, int] = field(default_factory=dict)
    constraints: tuple[ConstraintMetrics, ...] = ()
    predicted_margin: float = float("nan")
    predicted_violations: int = 0
    final_error: float = float("nan")
    at_reference: bool = False
    stalled: bool = False

    @property
    def progress_verdict(self) -> str:
        """In words: whether the run stalled (empty when it is not judged: no constraint, entered, short)."""
        if self.stalled:
            return (f"STALLED: kept out, but stopped, no closer to the reference over the last {STALL_SHARE:.0%} of "
                    f"the run; it ends {self.final_error:.3g} away")
        if self.constraints and self.violations == 0 and self.samples >= STALL_MIN_SAMPLES:
            where = "at the reference" if self.at_reference else "still approaching the reference"
            return f"not stalled: ends {where} ({self.final_error:.3g} away)"
        return ""

    @property
    def predicted_verdict(self) -> str:
        """In words: whether the predicted paths kept out too (empty if the run does not carry them)."""
        if not np.isfinite(self.predicted_margin) and not np.isinf(self.predicted_margin):
            return ""
        if self.predicted_violations == 0:
            return f"kept out: min margin {self.predicted_margin:.3g}"
        share = self.predicted_violations / max(self.samples, 1)
        return (f"ENTERED in {self.predicted_violations} of {self.samples} samples ({share:.2%}), min margin "
                f"{self.predicted_margin:.3g}: a plan, re-solved every sample (only its first input is applied)")

    @property
    def in_words(self) -> list[str]:
        """Tracking error, each constraint's verdict, the predicted paths' and the solve times, a
        line each, as ``cosim run`` and ``cosim inspect`` print them (labels padded to 17)."""
        labelled = [
            ("tracking error", f"{self.tracking_error:.6g} (mean |x - x_ref|)"),
            *((c.name, c.verdict) for c in self.constraints),
            *([("predicted paths", self.predicted_verdict)] if self.constraints and self.predicted_verdict else []),
            *([("progress", self.progress_verdict)] if self.progress_verdict else []),
            ("solve time", self.solve_time.in_words),
        ]
        return [f"{label:<17} {text}" for label, text in labelled]

    @classmethod
    def empty(cls) -> RunMetrics:
        """The metrics of a run that logged no sample (all statistics NaN)."""
        nan = float("nan")
        return cls(0, nan, nan, 0, SolveTimeStats.of(np.zeros(0)), 0, 0)

    @classmethod
    def of(
        cls,
        x: np.ndarray,
        x_ref: np.ndarray,
        constraint: np.ndarray,
        solve_time: np.ndarray,
        fallback: np.ndarray,
        status: np.ndarray,
        deadline_miss: np.ndarray | None = None,
        constraint_names: Sequence[str] | None = None,
        predicted_margin: np.ndarray | None = None,
    ) -> RunMetrics:
        """The metrics of K controlled samples.

        Parameters
        ----------
        x, x_ref : ndarray, shape (K, nx)
            State and reference at the samples.
        constraint : ndarray, shape (K, nc)
            ``C_i(x_k)``.
        solve_time : ndarray, shape (K,)
            [s].
        fallback : ndarray of bool, shape (K,)
        status : ndarray of str, shape (K,)
        deadline_miss : ndarray of bool, shape (K,), optional
        constraint_names : sequence of str, optional
            The nc constraints' names (default ``C1 ... Cnc``).
        predicted_margin : ndarray, shape (K,), optional
            Each sample's predicted-path margin; NaN entries (not checked) are skipped.
        """
        errors = tracking_errors(x, x_ref)
        errors = errors[np.isfinite(errors)]
        margins = constraint_margins(constraint)
        violations = int(np.count_nonzero(margins < 0))
        status = np.asarray(status, dtype=str)
        samples = int(status.shape[0])
        c = np.asarray(constraint, dtype=float)
        names = list(constraint_names or []) + [f"C{i + 1}" for i in range(len(constraint_names or []), c.shape[1])]
        each = tuple(
            ConstraintMetrics(names[i], float(-c[:, i].max()) if samples else float("nan"), int(np.count_nonzero(c[:, i] > 0)))
            for i in range(c.shape[1])
        )
        return cls(
            samples=samples,
            tracking_error=float(errors.mean()) if errors.size else float("nan"),
            constraint_margin=float(margins.min()) if samples else float("nan"),
            violations=violations,
            solve_time=SolveTimeStats.of(solve_time),
            fallbacks=int(np.count_nonzero(fallback)),
            not_converged=int(np.count_nonzero(status != "converged")),
            deadline_misses=0 if deadline_miss is None else int(np.count_nonzero(deadline_miss)),
            statuses=dict(sorted(Counter(status.tolist()).items())),
            constraints=each,
            **_predicted(predicted_margin),
            **_progress(np.asarray(x, dtype=float), tracking_errors(x, x_ref),
                        judged=c.shape[1] > 0 and violations == 0),
        )


def _predicted(margin: np.ndarray | None) -> dict[str, float | int]:
    """The predicted-path fields of :class:`RunMetrics` from the per-sample margins (K,)."""
    m = np.zeros(0) if margin is None else np.asarray(margin, dtype=float)
    m = m[~np.isnan(m)]
    if m.size == 0:
        return {}
    return {"predicted_margin": float(m.min()), "predicted_violations": int(np.count_nonzero(m < 0))}


def _progress(x: np.ndarray, errors: np.ndarray, judged: bool) -> dict[str, float | bool]:
    """The progress fields of :class:`RunMetrics` from the states ``x`` (K, nx) and their distances
    to the reference (K,), over the samples where the distance is finite; ``judged``: the run has
    a constraint and entered none (module docstring, "Stalled")."""
    finite = np.isfinite(errors)
    x, errors = x[finite], errors[finite]
    if errors.size == 0:
        return {}
    final, largest = float(errors[-1]), float(errors.max())
    at_reference = final <= AT_REFERENCE * largest
    stalled = False
    if judged and not at_reference and errors.size >= STALL_MIN_SAMPLES:
        last = int(np.ceil(STALL_SHARE * errors.size))
        no_closer = errors[-last:].min() >= (1 - STALL_PROGRESS) * errors[:-last].min()
        still = np.linalg.norm(x[-last:] - x[-1], axis=1).max() <= STALL_MOTION * final
        stalled = bool(no_closer and still)
    return {"final_error": final, "at_reference": bool(at_reference), "stalled": stalled}
