"""The end of a sweep in words: counts, the distribution of each metric, the worst runs and
how to look at them again (``cosim sweep`` prints it; ``cosim inspect DIR`` too)."""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cosim.scenario.overrides import format_override

#: Metrics whose distribution is shown, with their unit scale and label.
SHOWN = (
    ("tracking_error", 1.0, "tracking error"),
    ("constraint_margin", 1.0, "constraint margin"),
    ("violations", 1.0, "violations [samples]"),
    ("solve_time_median", 1e6, "solve median [us]"),
    ("solve_time_p99", 1e6, "solve p99 [us]"),
    ("solve_time_max", 1e6, "solve max [us]"),
    ("fallbacks", 1.0, "fallbacks"),
    ("deadline_misses", 1.0, "deadline misses"),
    ("wall_s", 1.0, "wall time [s]"),
)
#: Worst runs listed per criterion.
WORST = 3


def _quantiles(values: Sequence[float]) -> list[float]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return [math.nan] * 5
    return [float(q) for q in np.percentile(v, [0, 10, 50, 90, 100])]


def replay_hint(folder: Path, row: Mapping[str, Any], source: str, overrides: Sequence[tuple[str, Any]]) -> list[str]:
    """How to look at one run again: its log in Rerun, and the ``cosim run`` that remakes it."""
    out = []
    if row.get("log"):
        out.append(f"cosim replay {folder / row['log']}")
    settings = " ".join(f"--set '{format_override(k, v)}'" for k, v in overrides)
    out.append(f"cosim run {source} {settings}".rstrip())
    return out


def format_summary(folder: Path, rows: Sequence[Mapping[str, Any]], record: Mapping[str, Any],
                   wall_s: float | None = None) -> str:
    """The summary of a sweep's table ``rows``.

    Parameters
    ----------
    folder : Path
        The sweep folder.
    rows : sequence of dict
        The table (:mod:`.results`).
    record : mapping
        The folder's ``sweep.json`` (source, varied keys, each run's overrides).
    wall_s : float, optional
        Wall time of the invocation [s].
    """
    source, keys = record["source"], record["keys"]
    overrides = {run["run_id"]: [tuple(o) for o in run["overrides"]] for run in record["runs"]}
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    retried = sum(1 for row in rows if (row.get("attempts") or 1) > 1)
    nodes = len({row["node_id"] for row in rows if row.get("node_id")})
    took = f" in {wall_s:.1f} s" if wall_s is not None else ""
    stalled = [row for row in rows if row["status"] == "ok" and row.get("stalled")]
    parts = ", ".join(f"{n} {status}" + (f" ({len(stalled)} of them STALLED)" if status == "ok" and stalled else "")
                      for status, n in sorted(counts.items()))
    lines = [f"sweep {folder.name}: {len(rows)} runs ({parts or 'none'}){took} on {nodes} node(s); "
             f"{retried} retried by Ray",
             f"  folder {folder}  (results.parquet; logs in runs/)"]
    ok = [row for row in rows if row["status"] == "ok"]
    if ok:
        lines.append(f"  {'metric over ok runs':<24}{'min':>11}{'p10':>11}{'median':>11}{'p90':>11}{'max':>11}")
        for name, scale, label in SHOWN:
            q = _quantiles([row[name] * scale if row[name] is not None else None for row in ok])
            if all(math.isnan(x) for x in q):
                continue
            lines.append(f"  {label:<24}" + "".join(f"{x:>11.4g}" for x in q))
    failed = [row for row in rows if row["status"] != "ok"]
    for row in failed[:WORST]:
        lines.append(f"  {row['status'].upper()} {row['run_id']} {_values(row, keys)}: {row['message']}")
    if len(failed) > WORST:
        lines.append(f"  ... and {len(failed) - WORST} more not ok (cosim inspect {folder} --where status=failed)")
    for row in stalled[:WORST]:
        lines.append(f"  STALLED {row['run_id']} {_values(row, keys)}: kept out, but stopped approaching the "
                     f"reference; ends {row['final_error']:.4g} away")
    if len(stalled) > WORST:
        lines.append(f"  ... and {len(stalled) - WORST} more stalled (cosim inspect {folder} --where stalled=true)")
    criteria = [("tracking_error", True, "highest tracking error"), ("constraint_margin", False, "lowest margin")]
    for name, highest, title in criteria:
        ranked = [row for row in ok if row[name] is not None and math.isfinite(row[name])]
        if len(ranked) < 2:
            continue
        ranked.sort(key=lambda r: r[name], reverse=highest)
        lines.append(f"  {title}:")
        for row in ranked[:WORST]:
            lines.append(f"    {row['run_id']} {name} {row[name]:.4g} {_values(row, keys)}")
            lines += [f"      {hint}" for hint in replay_hint(folder, row, source, overrides.get(row["run_id"], ()))]
    return "\n".join(lines)


def _values(row: Mapping[str, Any], keys: Sequence[str]) -> str:
    return "(" + ", ".join(f"{k}={_short(row.get(k))}" for k in keys) + ")"


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    return str(value)


def inspect_sweep(folder: str | Path, where: Sequence[str] = (), as_json: bool = False) -> str:
    """What ``cosim inspect DIR`` prints of a sweep folder: the summary of the chosen rows (or JSON lines)."""
    from cosim import jsonable
    from cosim.sweep.driver import read_record
    from cosim.sweep.results import read_results
    from cosim.sweep.select import select

    rows = select(read_results(folder), where)
    if as_json:
        return "\n".join(jsonable.dumps(row) for row in rows)
    return format_summary(Path(folder), rows, read_record(folder))
