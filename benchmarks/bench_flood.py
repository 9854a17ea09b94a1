"""Flood benchmark (issue 12, row 11): memory of the GCS and the SITL under many sources.

Starts ``formation gcs`` (and, with ``--target sitl``, ``formation sitl --vicon-port 0``)
as a subprocess and floods its MAVLink port from ``--ports`` source ports (each a fresh
socket, 1,000 open at a time), ``--rounds`` times. Every source sends one HEARTBEAT forged
as one of ``--identities`` (system id, component id) pairs outside the configured fleet
and one 3-byte datagram of garbage. After each chunk of 1,000 sources a probe sends a
TIMESYNC request and waits for the answer: the process handles its socket in order, so the
answer means the chunk was handled (the flood is as fast as the process, never dropped by
a full socket buffer). Five fake vehicles heartbeat as the configured fleet (GCS) / a
client heartbeats to the API port (SITL) throughout.

Reported per round: the process's resident set (``VmRSS`` of /proc/PID/status) after the
round; for the GCS its final status (vehicles listed, parsers kept, datagrams sent). Run it
against another checkout (e.g. the code before the fix) with ``PYTHONPATH=DIR``.

    python benchmarks/bench_flood.py                    # GCS, 30,000 ports x 3 rounds
    python benchmarks/bench_flood.py --target sitl
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from firmware_model.mavlink import dialect, make_mav  # noqa: E402

CHUNK = 1000


def free_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def start(cmd: list[str], ready: str) -> subprocess.Popen:
    proc = subprocess.Popen(  # (not in this checkout's folder: PYTHONPATH picks the code)
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tempfile.gettempdir()
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith(ready):
            break
    else:
        raise RuntimeError(f"{cmd[3]} did not start")
    return proc


class Probe:
    """A socket that sends TIMESYNC requests and waits for their answers (a barrier)."""

    def __init__(self, target: tuple[str, int], sysid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.mav = make_mav(sysid, 1)
        self.parser = make_mav(255, 0)
        self.target = target
        self.n = 0

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.target)
        self.mav.seq = (self.mav.seq + 1) % 256

    def barrier(self, timeout_s: float = 60.0) -> None:
        self.n += 1
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(dialect.MAVLink_timesync_message(0, self.n))
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                try:
                    data = self.sock.recv(65535)
                except TimeoutError:
                    break
                for m in self.parser.parse_buffer(data) or []:
                    if m.get_type() == "TIMESYNC" and m.tc1 != 0 and m.ts1 == self.n:
                        return
        raise RuntimeError("no TIMESYNC answer: the process is not handling its socket")


def flood(target: tuple[str, int], ports: int, identities: int, keep_alive) -> None:
    forged = [make_mav(6 + k % 249, k // 249) for k in range(identities)]
    hb = dialect.MAVLink_heartbeat_message(2, 0, 0, 4, 4, 3)
    packets = [hb.pack(m) for m in forged]
    for start in range(0, ports, CHUNK):
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(CHUNK)]
        try:
            for i, s in enumerate(socks):
                s.bind(("127.0.0.1", 0))
                s.sendto(packets[(start + i) % identities], target)
                s.sendto(b"\xfd\x09x", target)
        finally:
            for s in socks:
                s.close()
        keep_alive()


def bench_gcs(args: argparse.Namespace) -> dict:
    port, vicon = free_ports(2)
    status_path = Path(tempfile.mkdtemp()) / "status.json"
    cmd = [sys.executable, "-m", "formation_cli.main", "gcs", "--port", str(port),
           "--vicon-port", str(vicon), "--status-json", str(status_path)]  # fmt: skip
    proc = start(cmd, "GCS ready")
    fleet = [Probe(("127.0.0.1", port), s) for s in range(1, 6)]
    hb = dialect.MAVLink_heartbeat_message(2, 0, 0, 4, 4, 3)

    def keep_alive() -> None:
        for v in fleet:
            v.send(hb)
        fleet[0].barrier()

    try:
        keep_alive()
        rounds = [{"round": 0, "rss_mb": rss_mb(proc.pid)}]
        for r in range(1, args.rounds + 1):
            t0 = time.monotonic()
            flood(("127.0.0.1", port), args.ports, args.identities, keep_alive)
            rounds.append({"round": r, "rss_mb": rss_mb(proc.pid),
                           "wall_s": time.monotonic() - t0})  # fmt: skip
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    status = json.loads(status_path.read_text())
    mav = status["mavlink"]
    return {
        "target": "gcs",
        "rounds": rounds,
        "vehicles_listed": len(status["vehicles"]),
        "parsers": mav.get("parsers"),
        "vehicles_refused": mav.get("vehicles_refused"),
        "datagrams_sent": mav["sent"]["datagrams_out"],
        "heartbeats_sent": status["heartbeats_sent"],
        "bad_by_peer_entries": len(mav["bad_by_peer"]),
    }


def bench_sitl(args: argparse.Namespace) -> dict:
    base = free_ports(1)[0]
    tmp = Path(tempfile.mkdtemp())
    cmd = [sys.executable, "-m", "formation_cli.main", "sitl", "--vehicles", "5",
           "--api-base", str(base), "--local-base", str(base + 5), "--gcs-port",
           str(base + 10), "--vicon-port", "0", "--flash-dir", str(tmp / "flash")]  # fmt: skip
    proc = start(cmd, "SITL ready")
    client = Probe(("127.0.0.1", base), 255)

    def keep_alive() -> None:
        client.barrier()

    try:
        keep_alive()
        rounds = [{"round": 0, "rss_mb": rss_mb(proc.pid)}]
        for r in range(1, args.rounds + 1):
            t0 = time.monotonic()
            flood(("127.0.0.1", base), args.ports, args.identities, keep_alive)
            rounds.append({"round": r, "rss_mb": rss_mb(proc.pid),
                           "wall_s": time.monotonic() - t0})  # fmt: skip
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    return {"target": "sitl", "rounds": rounds}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", choices=("gcs", "sitl"), default="gcs")
    p.add_argument("--ports", type=int, default=30_000)
    p.add_argument("--identities", type=int, default=5000)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    result = bench_gcs(args) if args.target == "gcs" else bench_sitl(args)
    result["code"] = os.environ.get("PYTHONPATH", "(installed)")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
