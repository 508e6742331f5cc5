"""Replay of a 20,000-sample log (20 s at Ts = 1 ms) to .rrd, and the cost of writing it.

Stages, each the median of a few runs: ``read_log`` (mcap reader + protobuf decoders into
arrays), ``send`` (``rr.send_columns`` into a file sink), the whole ``cosim.view.replay.save``,
and ``cosim replay LOG --save OUT`` as a fresh process (imports included). Baseline in the
same run: the same per-sample entities logged row by row with ``rr.log`` (measured on
2,000 samples and scaled to 20,000). The log is that of a real closed loop: the paper's
scenario for 20 s, in process (the same messages a zenoh run logs).
Target: <= 2 s for the replay. Run: ``python benchmarks/replay.py``.
"""
from __future__ import annotations

import os
import platform
import subprocess
import tempfile
import time

import numpy as np
import rerun as rr

from controller import make_controller
from cosim.inprocess import closed_loop
from cosim.log.rows import RunLog
from cosim import messages
from cosim.log.reader import read_log
from cosim.view.replay import recording, save, send
from cosim.log.writer import LogWriter, write_closed_loop
from cosim.scenario import load_scenario
from plants.spec import open_plant

SAMPLES, REPEATS, BASELINE_SAMPLES = 20_000, 5, 2_000


def timed(fn, repeats: int = REPEATS) -> float:
    """Median wall time of ``fn()`` [s]."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def per_sample_log(run, out: str) -> None:
    """The baseline: the same per-sample entities with one ``rr.log`` call per sample and entity."""
    rec = rr.RecordingStream("cosim-baseline")
    rec.save(out)
    for i in range(BASELINE_SAMPLES):
        rec.set_time("time", duration=np.timedelta64(int(run.t_ns[i]), "ns"))
        rec.set_time("sample", sequence=int(run.k[i]))
        rec.log("b/state", rr.Scalars(run.x[i]))
        rec.log("b/reference", rr.Scalars(run.x_ref[i]))
        rec.log("b/error", rr.Scalars(np.append(run.x[i] - run.x_ref[i], np.linalg.norm(run.x[i] - run.x_ref[i]))))
        rec.log("b/control", rr.Scalars(run.u[i]))
        rec.log("b/costate", rr.Scalars(run.lam[i, 0]))
        rec.log("b/solve_time", rr.Scalars(run.solve_time[i] * 1e3))
        rec.log("b/iterations", rr.Scalars(float(run.iterations[i])))
        rec.log("b/status", rr.TextLog(str(run.status[i])))
        rec.log("b/phase/trajectory", rr.LineStrips2D([run.x[max(i - 1, 0):i + 1]]))
        rec.log("b/phase/state", rr.Points2D([run.x[i]]))
        rec.log("b/phase/reference_point", rr.Points2D([run.x_ref[i]]))
        rec.log("b/phase/horizon", rr.LineStrips2D([run.x_hat[i]]))
    rec.flush()
    rec.disconnect()


def paper_run() -> RunLog:
    """The paper's scenario, in process, for SAMPLES samples."""
    scenario = load_scenario("paper")
    controller = make_controller(scenario.problem, scenario.solver)
    with open_plant(scenario.plant, scenario.base_dir) as plant:
        return closed_loop(controller, plant, scenario.x0, SAMPLES * scenario.Ts, scenario.Ts)


def write_cost(result: RunLog, Ts: float, path: str) -> float:
    """Cost of LogWriter.write for one sample's three messages (encoded beforehand) [s]."""
    prepared = []
    for k, step in enumerate(result.results):
        t_ns = messages.sample_time_ns(k, Ts)
        prepared += [("PlantState", t_ns, messages.plant_state("bench", k, Ts, result.x[k]).SerializeToString()),
                     ("Control", t_ns, messages.control("bench", k, Ts, step).SerializeToString()),
                     ("HorizonSolution", t_ns, messages.horizon("bench", k, Ts, step).SerializeToString())]
    start = time.perf_counter()
    with LogWriter(path, "bench") as log:
        for message_type, t_ns, payload in prepared:
            log.write(message_type, t_ns, payload)
    return (time.perf_counter() - start) / SAMPLES


def main() -> None:
    tmp = tempfile.mkdtemp(prefix="cosim-bench-replay-")
    log_path, rrd_path = os.path.join(tmp, "run.mcap"), os.path.join(tmp, "run.rrd")
    result = paper_run()
    Ts = float(result.t[1] - result.t[0])
    write_closed_loop(log_path, "bench", Ts, result)
    run = read_log(log_path)

    def send_only() -> None:
        rec, layout = recording([run])
        rec.save(rrd_path, default_blueprint=layout)
        send(rec, [run])
        rec.flush()
        rec.disconnect()

    t_read = timed(lambda: read_log(log_path))
    t_send = timed(send_only)
    t_save = timed(lambda: save([read_log(log_path)], rrd_path))
    t_cli = timed(lambda: subprocess.run(["cosim", "replay", log_path, "--save", rrd_path], check=True,
                                         capture_output=True), repeats=3)
    t_base = timed(lambda: per_sample_log(run, os.path.join(tmp, "baseline.rrd")), repeats=1)
    t_base *= SAMPLES / BASELINE_SAMPLES
    t_write = float(np.median([write_cost(result, Ts, os.path.join(tmp, "write.mcap")) for _ in range(3)]))

    print(f"replay of a {SAMPLES}-sample log ({os.path.getsize(log_path) / 1e6:.1f} MB MCAP, "
          f"{os.path.getsize(rrd_path) / 1e6:.1f} MB .rrd); {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, rerun-sdk {rr.__version__}; medians")
    print(f"{'stage':52s} {'seconds':>8s} {'vs baseline':>12s}")
    rows = [
        ("read_log (mcap reader + protobuf decoders)", t_read),
        ("send (rr.send_columns, file sink)", t_send),
        ("cosim.view.replay.save (read + send), target <= 2 s", t_save),
        ("`cosim replay LOG --save OUT` process (with imports)", t_cli),
        (f"baseline: per-sample rr.log, send part (x{SAMPLES // BASELINE_SAMPLES} of {BASELINE_SAMPLES})", t_base),
    ]
    for name, seconds in rows:
        print(f"{name:52s} {seconds:8.3f} {t_base / seconds:11.1f}x")
    print(f"LogWriter.write, 3 messages per sample: {t_write * 1e6:.1f} us per sample")
    print(f"load average during the run (other work on the machine): {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
