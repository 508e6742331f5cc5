"""What an MCAP log holds (``cosim inspect LOG.mcap [--json]``)."""
from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from cosim.log.reader import RunLog, read_log
from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD


@dataclass(frozen=True)
class LogSummary:
    """The numbers ``cosim inspect`` prints.

    Attributes
    ----------
    run_id : str
    samples : int
    duration : float
        ``t`` of the last sample minus ``t`` of the first [s].
    Ts : float
        Sampling period [s] (median sample spacing).
    channels : dict of str to int
        Messages per topic.
    tracking_error : float
        Mean over samples of ``||x - x_ref||`` (the paper's "Mean Ref. Tr. Er.").
    constraint_margin : float
        ``min_k -max_i C_i(x_k)``: > 0 means the run stayed admissible (NaN if no constraint).
    violations : int
        Samples with some ``C_i > 0``.
    solve_time_mean, solve_time_median, solve_time_p99, solve_time_max : float
        Solve-time statistics [s].
    fallbacks, deadline_misses : int
    statuses : dict of str to int
        Samples per solver status.
    start_time, host : str
        Wall clock and host of the run (from the metadata).
    scenario : str
        The scenario as given (TOML text).
    ended : str
        How the run ended (its EndOfRun), or ``"no end-of-run message"``.
    """

    run_id: str
    samples: int
    duration: float
    Ts: float
    channels: dict[str, int]
    tracking_error: float
    constraint_margin: float
    violations: int
    solve_time_mean: float
    solve_time_median: float
    solve_time_p99: float
    solve_time_max: float
    fallbacks: int
    deadline_misses: int
    statuses: dict[str, int]
    start_time: str
    host: str
    scenario: str
    ended: str


def _stat(values: np.ndarray, fn: str) -> float:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return math.nan
    if fn == "p99":
        return float(np.percentile(finite, 99))
    return float(getattr(np, fn)(finite))


def tracking_errors(run: RunLog) -> np.ndarray:
    """``||x_k - x_ref(t_k)||`` per sample, shape (K,)."""
    return np.linalg.norm(run.x - run.x_ref, axis=1) if run.x.shape[1] else np.full(run.samples, np.nan)


def summarize(run: RunLog) -> LogSummary:
    """Summary statistics of one run."""
    worst = np.max(run.constraint, axis=1) if run.constraint.shape[1] else np.full(run.samples, np.nan)
    margin = -_stat(worst, "max")
    statuses: dict[str, int] = {}
    for status in run.status.tolist():
        statuses[status or "missing"] = statuses.get(status or "missing", 0) + 1
    meta = run.metadata.get(RUN_RECORD, {})
    ended = "no end-of-run message"
    if run.end is not None:
        ended = f"{'ok' if run.end.ok else 'failed'} after {run.end.samples} samples ({run.end.node}: {run.end.reason})"
    return LogSummary(
        run_id=run.run_id,
        samples=run.samples,
        duration=float(run.t_ns[-1] - run.t_ns[0]) * 1e-9 if run.samples else 0.0,
        Ts=run.Ts,
        channels=dict(run.counts),
        tracking_error=_stat(tracking_errors(run), "mean"),
        constraint_margin=margin,
        violations=int(np.sum(worst > 0)),
        solve_time_mean=_stat(run.solve_time, "mean"),
        solve_time_median=_stat(run.solve_time, "median"),
        solve_time_p99=_stat(run.solve_time, "p99"),
        solve_time_max=_stat(run.solve_time, "max"),
        fallbacks=int(run.fallback.sum()),
        deadline_misses=int(run.deadline_miss.sum()),
        statuses=statuses,
        start_time=meta.get("start_time", ""),
        host=meta.get("host", ""),
        scenario=run.metadata.get(SCENARIO_RECORD, {}).get("toml", ""),
        ended=ended,
    )


def _json_safe(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    return value


def format_summary(summary: LogSummary) -> str:
    """The text ``cosim inspect`` prints."""
    ms = 1e3
    lines = [
        f"run id            {summary.run_id}",
        f"started           {summary.start_time} on {summary.host}",
        f"samples           {summary.samples} over {summary.duration:.6g} s (Ts = {summary.Ts * ms:.6g} ms)",
        f"ended             {summary.ended}",
        "channels",
        *(f"  {topic:<40} {count}" for topic, count in summary.channels.items()),
        f"tracking error    {summary.tracking_error:.6g} (mean |x - x_ref|)",
        f"constraint margin {summary.constraint_margin:.6g} (min -max_i C_i; > 0 admissible), "
        f"{summary.violations} samples violating",
        f"solve time [ms]   mean {summary.solve_time_mean * ms:.4g}  median {summary.solve_time_median * ms:.4g}  "
        f"p99 {summary.solve_time_p99 * ms:.4g}  max {summary.solve_time_max * ms:.4g}",
        f"solver status     {', '.join(f'{k}: {v}' for k, v in summary.statuses.items())}",
        f"fallbacks         {summary.fallbacks}",
        f"deadline misses   {summary.deadline_misses}",
    ]
    if summary.scenario:
        lines += ["scenario (as given)", *(f"  {line}" for line in summary.scenario.splitlines())]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim inspect``."""
    parser.add_argument("log", metavar="LOG.mcap", help="a cosim MCAP log")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def main(args: argparse.Namespace) -> int:
    """Run ``cosim inspect``."""
    summary = summarize(read_log(args.log))
    if args.json:
        print(json.dumps(_json_safe(asdict(summary)), indent=2))
    else:
        print(format_summary(summary))
    return 0
