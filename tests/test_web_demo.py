"""``formation demo`` and ``formation gcs --view-port`` as subprocesses: the headless demo
meets the lab thresholds, Ctrl-C shuts everything down (ports free again), a .tlog replays
into the view, the GCS serves its view."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request

import pytest
from sitl_harness import free_port_block

from firmware_model.mavlink import dialect, make_mav, world_to_ned
from gcs.operator.tlog import TlogWriter

D = dialect
FORMATION = [sys.executable, "-m", "formation_cli.main"]
TOKEN_URL = r"web view: (http://127\.0\.0\.1:(\d+)/\?token=[\w-]{32})$"
"""The printed operator URL: the page with the view's token."""


class Proc:
    """A child process whose output lines are collected by a thread."""

    def __init__(self, *args: str) -> None:
        self.p = subprocess.Popen(
            [*FORMATION, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: list[str] = []
        self._cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            with self._cond:
                self.lines.append(line.rstrip())
                self._cond.notify_all()
        with self._cond:
            self.lines.append("<eof>")
            self._cond.notify_all()

    def wait_line(self, pattern: str, timeout_s: float) -> re.Match:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in self.lines:
                    m = re.search(pattern, line)
                    if m:
                        return m
                left = deadline - time.monotonic()
                assert left > 0 and "<eof>" not in self.lines, "\n".join(self.lines)
                self._cond.wait(left)

    def finish(self, timeout_s: float) -> int:
        code = self.p.wait(timeout=timeout_s)
        self.wait_line("<eof>", 5.0)
        return code

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


def _udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _tcp_free(port: int) -> bool:
    """Nothing listens on ``port`` (SO_REUSEADDR: closed connections in TIME_WAIT do not
    count, as for any server that binds it next)."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


@pytest.mark.slow
def test_headless_demo_meets_the_lab_thresholds_through_the_operator_flow() -> None:
    demo = Proc("demo", "--headless", "--duration", "60")
    code = demo.finish(240.0)
    out = demo.text
    assert code == 0, out
    assert "links esp32" in out and "Vicon to" in out
    for action in ("upload mission: 5/5 ok", "arm: 5/5 ok", "start: 5/5 ok"):
        assert action in out, out
    rows = re.findall(r"^\s+([2-5])\s+(\d\.\d{3})\s+\S+\s+(\d\.\d{3})", out, re.M)
    assert [r[0] for r in rows] == ["2", "3", "4", "5"], out
    assert all(float(path) <= 0.1 and float(arc) <= 0.15 for _, path, arc in rows), out
    assert "all thresholds met" in out
    api = int(re.search(r"API 127\.0\.0\.1:(\d+)-", out).group(1))
    assert all(_udp_free(p) for p in range(api, api + 5))


def test_ctrl_c_stops_the_demo_and_frees_every_port() -> None:
    demo = Proc("demo", "--view-port", "0", "--no-start")
    url = demo.wait_line(TOKEN_URL, 120.0)
    with urllib.request.urlopen(url.group(1), timeout=10) as response:
        assert b"<html" in response.read()[:200].lower()
        assert response.headers["Set-Cookie"].startswith(f"formation_view_{url.group(2)}=")
    demo.wait_line(r"upload mission: 5/5 ok", 60.0)
    demo.wait_line(r"running; Ctrl-C stops", 30.0)
    api = int(re.search(r"API 127\.0\.0\.1:(\d+)-", demo.text).group(1))
    demo.p.send_signal(signal.SIGINT)
    code = demo.finish(60.0)
    assert code == 1, demo.text  # nobody flew: the thresholds are missed, and said so
    assert "SITL truth metrics" in demo.text and "no truth samples" in demo.text
    assert _tcp_free(int(url.group(2)))
    assert all(_udp_free(p) for p in range(api, api + 13))  # API, links, GCS, Vicon, control


def test_a_tlog_replays_into_the_view(tmp_path) -> None:
    path = tmp_path / "short.tlog"
    writer = TlogWriter(path)
    for k in range(50):
        for sysid in (1, 2, 3):
            mav = make_mav(sysid, 1)
            hb = D.MAVLink_heartbeat_message(D.MAV_TYPE_QUADROTOR, 0, 129, 4, 4, 3)
            n, e, d = world_to_ned(0.1 * k, sysid, 1.5)
            lpn = D.MAVLink_local_position_ned_message(k * 100, n, e, d, 0, 0, 0)
            writer.write_datagram(hb.pack(mav) + lpn.pack(mav), 1000.0 + k / 10)
    writer.close()
    demo = Proc("demo", "--replay", str(path), "--view-port", "0", "--duration", "4")
    m = demo.wait_line(r"replaying .*short\.tlog \(4\.9 s\) at (http://\S+\?token=[\w-]{32})", 60.0)
    assert b"<html" in urllib.request.urlopen(m.group(1), timeout=10).read()[:200].lower()
    assert demo.finish(30.0) == 0, demo.text
    bad = Proc("demo", "--replay", str(tmp_path / "missing.tlog"))
    assert bad.finish(30.0) == 2 and "no such file" in bad.text


def test_gcs_serves_its_web_view() -> None:
    base = free_port_block(2)
    gcs = Proc(
        "gcs", "--port", str(base), "--vicon-port", str(base + 1), "--view-port", "0",
        "--duration", "6",
    )  # fmt: skip
    m = gcs.wait_line(TOKEN_URL, 60.0)
    with urllib.request.urlopen(m.group(1), timeout=10) as response:
        assert b"<html" in response.read()[:200].lower()
        assert response.headers["Set-Cookie"].startswith(f"formation_view_{m.group(2)}=")
    assert gcs.finish(60.0) == 0, gcs.text
    assert _tcp_free(int(m.group(2))) and _udp_free(base) and _udp_free(base + 1)
