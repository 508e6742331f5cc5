"""Replay of a 20,000-sample log (20 s at Ts = 1 ms) to .rrd, and the cost of writing it.

Stages, each the median of a few runs: ``read_log`` (mcap reader + protobuf decoders into
arrays), ``send`` (``rr.send_columns`` into a file sink), the whole ``cosim.log.replay.save``,
and ``cosim replay LOG --save OUT`` as a fresh process (imports included). Baseline in the
same run: the same per-sample entities logged row by row with ``rr.log`` (measured on
2,000 samples and scaled to 20,000). The log is synthetic (tests/test_log_synth.py).
Target: <= 2 s for the replay. Run: ``python benchmarks/replay.py``.
"""
from __future__ import annotations

import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_log_synth import payloads, synth, write_run  # noqa: E402

from cosim.log.reader import read_log  # noqa: E402
from cosim.log.replay import recording, save, send  # noqa: E402
from cosim.log.writer import LogWriter  # noqa: E402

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


def write_cost(data, path: str) -> float:
    """Median cost of LogWriter.write for one sample's three messages [s]."""
    prepared = [payloads(data, "bench", k) for k in range(SAMPLES)]
    start = time.perf_counter()
    with LogWriter(path, "bench") as log:
        for sample in prepared:
            for message_type, t_ns, payload in sample:
                log.write(message_type, t_ns, payload)
    return (time.perf_counter() - start) / SAMPLES


def main() -> None:
    tmp = tempfile.mkdtemp(prefix="cosim-bench-replay-")
    log_path, rrd_path = os.path.join(tmp, "run.mcap"), os.path.join(tmp, "run.rrd")
    data = synth(SAMPLES)
    write_run(log_path, data)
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
    t_write = float(np.median([write_cost(data, os.path.join(tmp, "write.mcap")) for _ in range(3)]))

    print(f"replay of a {SAMPLES}-sample log ({os.path.getsize(log_path) / 1e6:.1f} MB MCAP, "
          f"{os.path.getsize(rrd_path) / 1e6:.1f} MB .rrd); {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, rerun-sdk {rr.__version__}; medians")
    print(f"{'stage':52s} {'seconds':>8s} {'vs baseline':>12s}")
    rows = [
        ("read_log (mcap reader + protobuf decoders)", t_read),
        ("send (rr.send_columns, file sink)", t_send),
        ("cosim.log.replay.save (read + send), target <= 2 s", t_save),
        ("`cosim replay LOG --save OUT` process (with imports)", t_cli),
        (f"baseline: per-sample rr.log, send part (x{SAMPLES // BASELINE_SAMPLES} of {BASELINE_SAMPLES})", t_base),
    ]
    for name, seconds in rows:
        print(f"{name:52s} {seconds:8.3f} {t_base / seconds:11.1f}x")
    print(f"LogWriter.write, 3 messages per sample: {t_write * 1e6:.1f} us per sample")
    print(f"load average during the run (other work on the machine): {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
