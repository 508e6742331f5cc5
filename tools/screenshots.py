"""Screenshots of ``cosim replay --serve`` as a person sees it: the web viewer in headless Chromium.

Runs a scenario in process (the default one unless ``--scenario``), serves its log with
``cosim replay --serve`` (Rerun's gRPC proxy and web viewer on loopback), opens the web viewer
in headless Chromium driven over the DevTools protocol (a fresh profile, software WebGL), waits
for the WASM viewer to load and draw, and writes PNGs: the whole layout and the phase plane
alone around the forbidden disk at the first sample whose plan entered it, under ``docs/`` by default::

    python tools/screenshots.py                 # docs/replay.png, docs/replay_phase.png
    python tools/screenshots.py --scenario paper_keepout_noise_ekf --name replay_ekf

Needs a Chromium (``apt-get install chromium``; ``--chromium PATH`` otherwise). Look at the
pictures before committing them: this script checks that they were drawn, not that they are right.
"""
from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

#: Chromium's flags for a headless run without a GPU, a desktop session or any network of its own.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--hide-scrollbars", "--mute-audio")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class DevTools:
    """A minimal client of Chromium's DevTools protocol over one WebSocket (RFC 6455, text frames)."""

    def __init__(self, url: str) -> None:
        parsed = urllib.parse.urlparse(url)
        self.sock = socket.create_connection((parsed.hostname, parsed.port), timeout=120)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET {parsed.path} HTTP/1.1\r\nHost: {parsed.netloc}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n")
                          .encode())
        reply = b""
        while b"\r\n\r\n" not in reply:
            reply += self.sock.recv(4096)
        if b" 101 " not in reply.split(b"\r\n", 1)[0]:
            raise RuntimeError(f"DevTools refused the WebSocket: {reply.splitlines()[0].decode()}")
        self.buffer = reply.split(b"\r\n\r\n", 1)[1]
        self.next_id = 0

    def _read(self, n: int) -> bytes:
        while len(self.buffer) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise RuntimeError("DevTools closed the connection")
            self.buffer += chunk
        out, self.buffer = self.buffer[:n], self.buffer[n:]
        return out

    def _message(self) -> dict:
        payload = b""
        while True:
            head = self._read(2)
            fin, length = head[0] & 0x80, head[1] & 0x7F
            if length == 126:
                length = struct.unpack(">H", self._read(2))[0]
            elif length == 127:
                length = struct.unpack(">Q", self._read(8))[0]
            payload += self._read(length)
            if fin:
                return json.loads(payload)

    def call(self, method: str, **params: object) -> dict:
        """Send one command and return its result (events in between are dropped)."""
        self.next_id += 1
        data = json.dumps({"id": self.next_id, "method": method, "params": params}).encode()
        mask = os.urandom(4)
        n = len(data)
        header = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
                                  if n < 1 << 16 else bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))
        while True:
            message = self._message()
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"DevTools {method}: {message['error']}")
                return message.get("result", {})


def page_socket(port: int, deadline: float) -> str:
    """The DevTools WebSocket URL of Chromium's first page, once it listens on ``port``."""
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as reply:
                pages = [p for p in json.load(reply) if p.get("type") == "page"]
            if pages:
                return pages[0]["webSocketDebuggerUrl"]
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"Chromium's DevTools did not answer on port {port}")
        time.sleep(0.2)


def serve(log: Path) -> tuple[subprocess.Popen, str]:
    """``cosim replay LOG --serve`` on free loopback ports, and its web viewer's URL."""
    child = subprocess.Popen([sys.executable, "-m", "cosim.cli", "replay", str(log), "--serve",
                              "--port", str(free_port()), "--web-port", str(free_port())],
                             stdout=subprocess.PIPE, text=True)
    for line in child.stdout:
        if "web viewer:" in line:
            return child, line.split("web viewer:", 1)[1].strip()
    raise RuntimeError(f"cosim replay --serve exited (status {child.wait()}) without a web viewer")


def shoot(url: str, path: Path, chromium: str, width: int, height: int, wait_s: float) -> None:
    """Open ``url`` in headless Chromium, give the viewer ``wait_s`` to load and draw, write the PNG ``path``."""
    port = free_port()
    with tempfile.TemporaryDirectory() as profile:
        browser = subprocess.Popen([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                                    f"--remote-debugging-port={port}", f"--window-size={width},{height}",
                                    "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            tools = DevTools(page_socket(port, time.monotonic() + 60))
            tools.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                       mobile=False)
            tools.call("Page.navigate", url=url)
            time.sleep(wait_s)  # the WASM viewer loads, then receives and draws the recording
            png = base64.b64decode(tools.call("Page.captureScreenshot", format="png")["data"])
            path.write_bytes(png)
            print(f"wrote {path} ({len(png) // 1024} KiB)")
        finally:
            browser.terminate()
            browser.wait(timeout=10)


def serve_zoomed(log: Path):
    """The run up to one sample, served in this process with a layout of the phase plane alone
    around its forbidden disks (the whole run without any): the first sample whose plan entered
    a disk, else the closest approach. Returns that sample, the web viewer's URL and the server
    to close."""
    import numpy as np
    import rerun.blueprint as rrb

    from cosim.view import replay
    from cosim.log.reader import read_log
    from cosim.log.regions import disks
    from cosim.view.blueprint import phase_bounds, phase_view
    from cosim.view.series import rows
    from cosim.view.sinks import Sinks

    run = read_log(log)
    entered = np.flatnonzero(np.nan_to_num(run.predicted_margin, nan=0.0) < 0)
    at = int(entered[0]) if entered.size else int(np.argmax(run.constraint.max(axis=1))) if run.constraint.size else 0
    found = [(c[:2], r) for c, r in disks(run) if c.size >= 2]
    if found:
        bounds = (np.min([c - 2.5 * r for c, r in found], axis=0), np.max([c + 2.5 * r for c, r in found], axis=0))
    else:
        bounds = phase_bounds([run.x[:, :2]])
    upto = rows(run.by_row(), run.k <= at)  # the cursor rests on the last sample sent
    layout = rrb.Blueprint(phase_view(replay.labels([upto]), bounds), rrb.BlueprintPanel(state="collapsed"),
                           rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state="collapsed"))
    rec, _ = replay.recording([upto])
    sinks = Sinks(serve=True)
    sinks.attach(rec, layout)
    replay.send(rec, [upto])
    rec.flush()
    return at, sinks.urls["web"], sinks


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=None, help="a shipped scenario's name or a TOML file (default: cosim run's)")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs"), help="folder of the PNGs")
    parser.add_argument("--name", default="replay", help="file name stem of the PNGs (default replay)")
    parser.add_argument("--chromium", default=shutil.which("chromium") or "chromium")
    parser.add_argument("--size", default="1600x1000", help="window size WIDTHxHEIGHT (default 1600x1000)")
    parser.add_argument("--wait", type=float, default=45.0, help="seconds for the viewer to load and draw")
    args = parser.parse_args()
    import numpy as np

    import cosim
    from cosim.scenario.load import DEFAULT_SCENARIO

    name = args.scenario or DEFAULT_SCENARIO
    width, height = (int(v) for v in args.size.split("x"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        log = cosim.simulate(cosim.load_scenario(name)).save(Path(tmp) / "run.mcap", run_id=Path(name).stem)
        from cosim.log.reader import read_log

        solve = read_log(log).solve_time
        print(f"solve time in the log: max {solve.max() * 1e3:.3f} ms at sample {solve.argmax()}, "
              f"median {np.median(solve) * 1e6:.1f} us")
        server, url = serve(log)
        try:
            shoot(url, out / f"{args.name}.png", args.chromium, width, height, args.wait)
        finally:
            server.terminate()
            server.wait(timeout=10)
        at, url, sinks = serve_zoomed(log)
        print(f"phase plane at sample {at}")
        with sinks:
            shoot(url, out / f"{args.name}_phase.png", args.chromium, width, height, args.wait)
    return 0


if __name__ == "__main__":
    sys.exit(main())
