"""A synthetic closed-loop run for the log, replay and plot tests.

The real controller and plant live elsewhere; these tests only need realistic messages:
a Lotka-Volterra trajectory integrated with RK4 under a proportional feedback towards the
paper's reference (eq. 28), with a fake horizon prediction. Run as a script it writes one
log: ``python tests/synthetic_log.py OUT.mcap SAMPLES [--hold]``.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass

import numpy as np

from cosim import messages
from cosim.log.writer import LogWriter

TS_NS = 1_000_000
HORIZON = 10
CENTER = (100.0, 51.5)
RADIUS = 5.0
RESOLVED = {
    "name": "synthetic",
    "plant": {"state_names": ["prey", "predator"], "input_names": ["u_prey", "u_predator"]},
    "controller": {
        "Ts": TS_NS * 1e-9,
        "penalties": [{"kind": "gaussian", "shape": "disk", "center": list(CENTER), "radius": RADIUS,
                       "a": 5e5, "b": 10.0}],
    },
}
TOML = '[run]\nname = "synthetic"\n'
_ALPHA, _BETA, _GAMMA, _DELTA = 0.25, 0.25, 0.008, 0.008


@dataclass(frozen=True)
class SynthRun:
    """The arrays behind the messages (time-major, one row per sample)."""

    t_ns: np.ndarray     # (K,)
    x: np.ndarray        # (K, 2)
    x_ref: np.ndarray    # (K, 2)
    u: np.ndarray        # (K, 2)
    constraint: np.ndarray  # (K, 1)
    solve_time_ns: np.ndarray  # (K,)
    status: list[str]
    horizon_t: np.ndarray  # (K, N+1)
    x_hat: np.ndarray    # (K, N+1, 2)
    lam: np.ndarray      # (K, N+1, 2)
    u_hat: np.ndarray    # (K, N+1, 2)


def _field(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.array([x[0] * (_ALPHA - _BETA * x[1] + u[0]), x[1] * (_GAMMA * x[0] - _DELTA + u[1])])


def _reference(t: float) -> np.ndarray:
    return np.array([10 * np.cos(t) + 100, 10 * np.sin(t) + 50])


def synth(samples: int, seed: int = 0) -> SynthRun:
    """Integrate the closed loop for ``samples`` samples at Ts = 1 ms."""
    rng = np.random.default_rng(seed)
    Ts = TS_NS * 1e-9
    K, N1 = samples, HORIZON + 1
    x = np.empty((K, 2))
    x_ref = np.empty((K, 2))
    u = np.empty((K, 2))
    x_hat = np.empty((K, N1, 2))
    state = np.array([40.0, 40.0])
    for k in range(K):
        t = k * Ts
        x[k] = state
        x_ref[k] = _reference(t)
        # feedback linearisation: each population approaches its reference at rate 5/s
        u[k] = np.clip(
            [_BETA * state[1] - _ALPHA, _DELTA - _GAMMA * state[0]] + 5.0 * (x_ref[k] - state) / state, -20, 20
        )
        grid = state.copy()
        for j in range(N1):
            x_hat[k, j] = grid
            grid = grid + Ts * _field(grid, u[k])
        for _ in range(4):  # four RK4 substeps per sample
            h = Ts / 4
            a = _field(state, u[k])
            b = _field(state + h / 2 * a, u[k])
            c = _field(state + h / 2 * b, u[k])
            d = _field(state + h * c, u[k])
            state = state + h / 6 * (a + 2 * b + 2 * c + d)
    t_ns = np.arange(K, dtype=np.int64) * TS_NS
    constraint = (RADIUS - np.linalg.norm(x - np.array(CENTER), axis=1))[:, None]
    solve_time_ns = rng.lognormal(np.log(60e3), 0.4, K).astype(np.int64)
    status = ["converged" if rng.random() > 0.02 else "max_iterations" for _ in range(K)]
    horizon_t = (t_ns[:, None] * 1e-9 + np.arange(N1) * Ts)
    lam = (x_hat - x_ref[:, None, :]) * 2.0 + rng.normal(0, 0.01, (K, N1, 2))
    u_hat = np.repeat(u[:, None, :], N1, axis=1)
    return SynthRun(t_ns, x, x_ref, u, constraint, solve_time_ns, status, horizon_t, x_hat, lam, u_hat)


def payloads(run: SynthRun, run_id: str, k: int) -> list[tuple[str, int, bytes]]:
    """The (type, log time, bytes) of sample k, in the order they travel in lockstep."""
    t_ns = int(run.t_ns[k])
    state = messages.PlantState(
        run_id=run_id, k=k, t_ns=t_ns, wall_time_ns=time.time_ns(), x=run.x[k],
        deadline_miss=(k % 97 == 5), held_control=run.u[k - 1] if k else [0.0, 0.0], status="ok",
    )
    control = messages.Control(
        run_id=run_id, k=k, t_ns=t_ns, wall_time_ns=time.time_ns(), u=run.u[k],
        solve_time_ns=int(run.solve_time_ns[k]), iterations=3 + k % 5, status=run.status[k],
        message="synthetic", residual=1e-10 * (1 + k % 3), fallback=run.status[k] != "converged",
        cost=float(k) * 0.5, x_ref=run.x_ref[k], constraint=run.constraint[k], candidate="warm",
    )
    horizon = messages.HorizonSolution(
        run_id=run_id, k=k, t_ns=t_ns, nx=2, nu=2, t=run.horizon_t[k], x=run.x_hat[k].ravel(),
        lam=run.lam[k].ravel(), u=run.u_hat[k].ravel(),
    )
    return [
        ("PlantState", t_ns, state.SerializeToString()),
        ("Control", t_ns, control.SerializeToString()),
        ("HorizonSolution", t_ns, horizon.SerializeToString()),
    ]


def write_run(path: str, run: SynthRun, run_id: str = "synth", end: bool = True) -> None:
    """Write ``run`` as a finished cosim log."""
    with LogWriter(path, run_id, {"mode": "lockstep"}, scenario_toml=TOML, scenario_resolved=RESOLVED) as log:
        for k in range(run.t_ns.size):
            for message_type, t_ns, payload in payloads(run, run_id, k):
                log.write(message_type, t_ns, payload)
        if end:
            message = messages.EndOfRun(run_id=run_id, samples=run.t_ns.size, ok=True, reason="done", node="plant")
            log.write("EndOfRun", int(run.t_ns[-1]), message.SerializeToString())


def _writer_process(path: str, samples: int, hold: bool) -> None:
    """Write ``samples`` samples without finishing, then report and wait to be killed."""
    run = synth(samples)
    log = LogWriter(path, "killed", scenario_toml=TOML, scenario_resolved=json.dumps(RESOLVED))
    for k in range(samples):
        for message_type, t_ns, payload in payloads(run, "killed", k):
            log.write(message_type, t_ns, payload)
        if not hold:
            print(k, flush=True)
    print("written", flush=True)
    time.sleep(600)


if __name__ == "__main__":
    _writer_process(sys.argv[1], int(sys.argv[2]), "--hold" in sys.argv)
