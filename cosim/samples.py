"""Encode one sample (plant state, controller result) into the wire/log messages.

The zenoh nodes and the in-process benchmarks both log through these functions, so a
log is the same whichever way the run was made. Times are integer nanoseconds from
``k`` and ``Ts``, never accumulated floats.
"""
from __future__ import annotations

import time

import numpy as np

from controller.result import ControlResult
from cosim import messages


def sample_time_ns(k: int, Ts: float) -> int:
    """``k Ts`` in integer nanoseconds."""
    return int(k) * round(Ts * 1e9)


def plant_state(run_id: str, k: int, Ts: float, x: np.ndarray, *, held_control: np.ndarray | None = None,
                deadline_miss: bool = False, status: str = "ok"):
    """The PlantState message of sample ``k``: measured state ``x`` (nx,)."""
    return messages.PlantState(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), wall_time_ns=time.time_ns(),
        x=np.asarray(x, dtype=float).tolist(), deadline_miss=deadline_miss,
        held_control=[] if held_control is None else np.asarray(held_control, dtype=float).tolist(),
        status=status,
    )


def control(run_id: str, k: int, Ts: float, result: ControlResult):
    """The Control message answering sample ``k``."""
    return messages.Control(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), wall_time_ns=time.time_ns(),
        u=result.u.tolist(), solve_time_ns=int(result.solve_time_ns), iterations=int(result.iterations),
        status=result.status, message=result.message, residual=float(result.residual),
        fallback=bool(result.fallback), cost=float(result.cost), x_ref=result.x_ref.tolist(),
        constraint=result.constraint.tolist(), candidate=result.candidate,
    )


def horizon(run_id: str, k: int, Ts: float, result: ControlResult):
    """The HorizonSolution message behind Control ``k`` (time-major arrays, flattened)."""
    return messages.HorizonSolution(
        run_id=run_id, k=k, t_ns=sample_time_ns(k, Ts), nx=result.x.shape[1], nu=result.u_hat.shape[1],
        t=result.t.tolist(), x=result.x.ravel().tolist(), lam=result.lam.ravel().tolist(),
        u=result.u_hat.ravel().tolist(),
    )


def end_of_run(run_id: str, samples: int, ok: bool, reason: str, node: str):
    """The EndOfRun message."""
    return messages.EndOfRun(run_id=run_id, samples=samples, ok=ok, reason=reason, node=node)


def log_closed_loop(path, run_id: str, Ts: float, result, *, metadata=None, scenario_toml: str = "",
                    scenario_resolved="") -> None:
    """Write an in-process closed loop (``controller.closed_loop.ClosedLoopResult``) as MCAP.

    The messages are those a zenoh run would carry for the same samples: states 0..K
    (the final state x_K too, uncontrolled), controls and horizons 0..K-1, one end-of-run;
    so ``cosim replay`` and ``cosim inspect`` treat both alike.
    """
    from cosim.log import LogWriter

    samples = len(result.results)
    with LogWriter(path, run_id, metadata, scenario_toml=scenario_toml, scenario_resolved=scenario_resolved) as log:
        for k in range(samples + 1):
            t_ns = sample_time_ns(k, Ts)
            held = None if k == 0 else result.u[k - 1]
            log.write("PlantState", t_ns, plant_state(run_id, k, Ts, result.x[k], held_control=held).SerializeToString())
            if k < samples:
                step = result.results[k]
                log.write("Control", t_ns, control(run_id, k, Ts, step).SerializeToString())
                log.write("HorizonSolution", t_ns, horizon(run_id, k, Ts, step).SerializeToString())
        log.write("EndOfRun", sample_time_ns(samples, Ts),
                  end_of_run(run_id, samples, True, "completed", "closed_loop").SerializeToString())
