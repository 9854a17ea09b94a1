"""Start a real SITL subprocess on free UDP ports and wait until it is ready."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

READY_TIMEOUT_S = 120.0
SIGNING_OPTIONS = ("--signing-key", "--signing-passphrase", "--unsigned")


def free_port_block(count: int) -> int:
    """A base port such that base..base+count-1 are all free for UDP on 127.0.0.1."""
    for _ in range(200):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        base = probe.getsockname()[1]
        probe.close()
        if base + count >= 65535:
            continue
        held = []
        try:
            for port in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                held.append(s)
                s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise RuntimeError("no free block of UDP ports")


@dataclass
class SitlHandle:
    """A running SITL subprocess and its ports."""

    process: subprocess.Popen
    api_base: int
    local_base: int
    gcs_port: int
    vehicles: int
    flash_dir: Path
    metrics_path: Path
    lines: list[str] = field(default_factory=list)

    def api_port(self, sysid: int) -> int:
        return self.api_base + sysid - 1

    def stop(self, timeout_s: float = 30.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        return self.process.wait(timeout=timeout_s)

    def metrics(self) -> dict:
        return json.loads(self.metrics_path.read_text())


def _start(tmp: Path, vehicles: int, args: list[str], flash_dir: Path | None) -> SitlHandle:
    base = free_port_block(2 * vehicles + 1)
    api_base, local_base, gcs_port = base, base + vehicles, base + 2 * vehicles
    flash = flash_dir or tmp / "flash"
    metrics = tmp / f"sitl-metrics-{base}.json"
    cmd = [
        sys.executable, "-m", "formation_cli.main", "sitl",
        "--vehicles", str(vehicles),
        "--api-base", str(api_base),
        "--local-base", str(local_base),
        "--gcs-port", str(gcs_port),
        "--flash-dir", str(flash),
        "--metrics-json", str(metrics),
        "--vicon-port", "0",  # off unless the test asks for it (a later --vicon-port wins)
        *args,
    ]  # fmt: skip
    if not any(arg.split("=")[0] in SIGNING_OPTIONS for arg in args):
        cmd.append("--unsigned")  # the lab signs by default; a test that wants it says so
    process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    handle = SitlHandle(process, api_base, local_base, gcs_port, vehicles, flash, metrics)
    ready = threading.Event()

    def read() -> None:
        for line in process.stdout:
            handle.lines.append(line.rstrip())
            if line.startswith("SITL ready"):
                ready.set()
        ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(READY_TIMEOUT_S) or process.poll() is not None:
        process.kill()
        raise RuntimeError("SITL did not start:\n" + "\n".join(handle.lines))
    return handle


@contextmanager
def running_sitl(tmp: Path, *args: str, vehicles: int = 5, flash_dir: Path | None = None):
    """A SITL subprocess for the duration of the block; it must exit cleanly (code 0)."""
    handle = _start(tmp, vehicles, list(args), flash_dir)
    try:
        yield handle
    finally:
        code = handle.stop()
    output = "\n".join(handle.lines)
    assert code == 0, f"SITL exited with {code}:\n{output}"
