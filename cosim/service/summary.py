"""The summary of a ``cosim run``: how each node ended, and the run's metrics from its log."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from controller.metrics import RunMetrics
from cosim import jsonable
from cosim.errors import LogError
from cosim.service.nodes.common import NodeResult


@dataclass(frozen=True)
class RunSummary:
    """What a run did, from the nodes' results and the log.

    Attributes
    ----------
    ok : bool
    run_id : str
    plant : str
        Which plant ran: the Python model or the FMU with its mapping.
    log : str
        The MCAP log's path.
    replay : str
        The command that replays the log in Rerun.
    wall_s : float
        Wall time of the sample loop [s]: from the plant's first to its last published state.
    total_s : float
        Wall time of the whole command, process starts included [s].
    samples_per_s : float
        Controlled samples per second of ``wall_s``.
    metrics : RunMetrics
        Tracking error, constraint margins, solve times [s], fallbacks, misses, from the log; in a
        run whose controller solved from an estimate or a measurement each constraint of the
        true state and of that (:func:`cosim.log.margins.named_metrics`).
    rejected : int
        Messages rejected by all nodes (another run, an unexpected k, undecodable).
    skipped : int
        Real time: states the controller logged but did not solve, a newer one being queued.
    reason : str
        How it ended, in words: each failing node's own cause once, or the plant's "completed".
    """

    ok: bool
    run_id: str
    plant: str
    log: str
    replay: str
    wall_s: float
    total_s: float
    samples_per_s: float
    metrics: RunMetrics
    rejected: int
    skipped: int
    reason: str

    @property
    def samples(self) -> int:
        """Controlled samples logged (``K`` when the run completed)."""
        return self.metrics.samples

    def to_json(self) -> str:
        """The summary as strict JSON, the metrics' fields at the top level (times in s)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "metrics"}
        return jsonable.dumps({**fields, **dataclasses.asdict(self.metrics)}, indent=2)

    def to_text(self) -> str:
        """The summary as a few lines for a terminal."""
        m = self.metrics
        headline = (f"run {self.run_id} FAILED: {self.reason}" if not self.ok else
                    f"run {self.run_id} completed but STALLED: kept out, yet it stopped approaching its reference"
                    if m.stalled else f"run {self.run_id} completed")
        lines = [
            headline,
            f"  plant             {self.plant}",
            f"  samples           {m.samples} in {self.wall_s:.3f} s ({self.samples_per_s:.0f} samples/s; "
            f"{self.total_s:.2f} s with process start)",
            *(f"  {line}" for line in m.in_words),
            f"  fallbacks         {m.fallbacks}",
            f"  deadline misses   {m.deadline_misses}",
            f"  rejected messages {self.rejected}",
            *([f"  skipped states    {self.skipped} (real time: the controller solved a newer state instead)"]
              if self.skipped else []),
            f"  log               {self.log}",
            f"  replay with       {self.replay}",
        ]
        return "\n".join(lines)



def summarize(run_id: str, plant: str, log_path: Path, results: dict[str, NodeResult | None],
              exit_codes: dict[str, int], stderr_tails: dict[str, str], total_s: float,
              interrupted: bool) -> RunSummary:
    """The summary of a finished run.

    Parameters
    ----------
    run_id : str
    plant : str
        Which plant ran, in words.
    log_path : Path
        The recorder's MCAP file; the metrics are read from it.
    results : dict of str to NodeResult or None
        Each node's result (None: it printed none, e.g. it crashed or was killed).
    exit_codes : dict of str to int
        Each node process's exit status.
    stderr_tails : dict of str to str
        Each node's last line on stderr (for a node without a result).
    total_s : float
        Wall time of the whole command [s].
    interrupted : bool
        The user stopped the run (Ctrl-C, SIGTERM).
    """
    from cosim.log.margins import named_metrics
    from cosim.log.reader import read_log

    reasons = ["interrupted"] if interrupted else []
    for node, result in results.items():
        code = exit_codes[node]
        if result is not None and not result.ok and result.code != "ended_by_peer":
            reasons.append(f"{node}: {result.message}")  # the cause, once: relays are not repeated
        elif result is None and code != 0:
            reasons.append(f"{node} exited with status {code}: {stderr_tails.get(node) or 'no output'}")
    metrics, log_wall = RunMetrics.empty(), math.nan
    try:
        log = read_log(log_path, salvage=True)
        metrics, log_wall = named_metrics(log), log.wall_s
        if log.truncated:
            reasons.append(f"the log {log_path} is truncated (its writer was killed, or it is damaged): its "
                           f"{metrics.samples} complete samples are counted here; `cosim recover {log_path} "
                           "FIXED.mcap` writes a finished copy")
    except LogError as exc:
        reasons.append(f"log: {exc}")
    node = results.get("plant")
    # The sample loop's wall time: from the log's publish times, whoever died; else what the plant said.
    wall = log_wall if math.isfinite(log_wall) else node.wall_s if node is not None else total_s
    ok = not reasons and all(code == 0 for code in exit_codes.values())
    reason = "; ".join(reasons) if reasons else (node.message if node is not None else "")
    return RunSummary(
        ok=ok, run_id=run_id, plant=plant, log=str(log_path), replay=f"cosim replay {log_path}", wall_s=wall, total_s=total_s,
        samples_per_s=metrics.samples / wall if wall > 0 else 0.0, metrics=metrics,
        rejected=sum(r.rejected for r in results.values() if r is not None),
        skipped=sum(r.skipped for r in results.values() if r is not None), reason=reason,
    )
