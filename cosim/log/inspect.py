"""What an MCAP log holds (``cosim inspect LOG.mcap [--json]``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from controller.estimator import EstimationErrors
from controller.metrics import RunMetrics
from cosim.log.margins import named_metrics
from cosim.log.reader import RunLog
from cosim.log.writer import RUN_RECORD, SCENARIO_RECORD
from cosim.scenario.render import to_toml
from cosim.scenario.schema import READER_KEYS


@dataclass(frozen=True)
class LogSummary:
    """The numbers ``cosim inspect`` prints.

    Attributes
    ----------
    run_id : str
    samples : int
        Rows of the log (states 0..K: one more than the controlled samples of a whole run).
    duration : float
        ``t`` of the last row minus ``t`` of the first [s].
    Ts : float
        Sampling period [s] (median row spacing).
    channels : dict of str to int
        Messages per topic.
    metrics : RunMetrics
        Over the controlled rows (:mod:`controller.metrics`); where the controller solved from
        an estimate or a measurement, each constraint of the true state and of that
        (:func:`cosim.log.margins.named_metrics`).
    start_time, host : str
        Wall clock and host of the run (from the metadata).
    scenario : str
        The scenario as run: the resolved scenario (overrides, plant swaps and defaults in), as TOML.
    scenario_given : str
        The scenario as given (its TOML text, before overrides).
    ended : str
        How the run ended (its EndOfRun), or ``"no end-of-run message"``.
    parameters : dict
        ``{"plant": ..., "controller": ...}``: each side's model parameters (they differ
        when the plant is not the controller's model).
    measured : str
        What the controller received (outputs, noise, delay), in words.
    estimation : EstimationErrors or None
        Estimate against true state, for a run with an estimator.
    """

    run_id: str
    samples: int
    duration: float
    Ts: float
    channels: dict[str, int]
    metrics: RunMetrics
    start_time: str
    host: str
    scenario: str
    scenario_given: str
    ended: str
    parameters: dict[str, Any] = field(default_factory=dict)
    measured: str = ""
    estimation: EstimationErrors | None = None


def summarize(run: RunLog) -> LogSummary:
    """Summary of one run."""
    meta = run.metadata.get(RUN_RECORD, {})
    resolved = run.scenario_resolved
    ended = "no end-of-run message"
    if run.end is not None:
        ended = f"{'ok' if run.end.ok else 'failed'} after {run.end.samples} samples ({run.end.node}: {run.end.reason})"
    return LogSummary(
        run_id=run.run_id,
        samples=run.samples,
        duration=float(run.t_ns[-1] - run.t_ns[0]) * 1e-9 if run.samples else 0.0,
        Ts=run.Ts,
        channels=dict(run.counts),
        metrics=named_metrics(run),
        start_time=meta.get("start_time", ""),
        host=meta.get("host", ""),
        scenario=to_toml({k: v for k, v in resolved.items() if k not in READER_KEYS}) if resolved else "",
        scenario_given=run.metadata.get(SCENARIO_RECORD, {}).get("toml", ""),
        ended=ended,
        **_uncertainty(run, resolved),
    )


def _uncertainty(run: RunLog, resolved: dict[str, Any]) -> dict[str, Any]:
    """Both parameter sets, what was measured, and the estimation errors (schema version 2)."""
    plant, controller = resolved.get("plant", {}), resolved.get("controller", {})
    parameters = {"plant": plant.get("params", plant.get("parameters", {})), "controller": controller.get("params", {})}
    noise, measurement = plant.get("noise", {}), plant.get("measurement", {})
    measured = ", ".join(run.output_names or run.state_names)
    if noise:
        measured += f"; noise std {noise.get('std')} (seed {noise.get('seed')})"
    if measurement.get("delay"):
        measured += f"; {measurement['delay']} samples late"
    disturbances = plant.get("disturbance", [])
    if disturbances:
        measured += "; disturbances " + ", ".join(f"{d.get('shape')} on {d.get('target')}" for d in disturbances)
    estimation = None
    if run.x_est.shape[1] == run.x.shape[1] and run.x_est.shape[1]:
        estimation = EstimationErrors.of(run.x[: run.x_est.shape[0]], run.x_est, run.p_diag, run.state_names)
    return {"parameters": parameters, "measured": measured, "estimation": estimation}


def format_summary(summary: LogSummary, given: bool = False) -> str:
    """The text ``cosim inspect`` prints."""
    ms, m = 1e3, summary.metrics
    lines = [
        f"run id            {summary.run_id}",
        f"started           {summary.start_time} on {summary.host}",
        f"samples           {summary.samples} over {summary.duration:.6g} s (Ts = {summary.Ts * ms:.6g} ms), "
        f"{m.samples} controlled",
        f"ended             {summary.ended}",
        "channels",
        *(f"  {topic:<40} {count}" for topic, count in summary.channels.items()),
        *m.in_words,
        f"solver status     {', '.join(f'{k}: {v}' for k, v in m.statuses.items())}",
        f"fallbacks         {m.fallbacks}",
        f"deadline misses   {m.deadline_misses}",
        *_uncertainty_lines(summary),
    ]
    text, title = (summary.scenario_given, "as given") if given else (summary.scenario, "as run: resolved")
    if text:
        lines += [f"scenario ({title})", *(f"  {line}" for line in text.splitlines())]
    return "\n".join(lines)


def _uncertainty_lines(summary: LogSummary) -> list[str]:
    p = summary.parameters
    lines = [f"parameters        plant {p.get('plant')}; controller {p.get('controller')}"] if p else []
    if summary.measured:
        lines.append(f"measured          {summary.measured}")
    e = summary.estimation
    if e is not None:
        lines.append(f"estimation error  over {e.samples} samples (x_est - x)")
        lines += [
            f"  {name:<15} rms {rms:.4g}  bias {bias:+.4g}  max {worst:.4g}  within 2 sigma {inside:.1%}"
            for name, rms, bias, worst, inside in zip(e.state_names, e.rms, e.bias, e.max_abs, e.within_2_sigma)
        ]
    return lines
