"""``formation demo`` and ``formation gcs --view-port`` as subprocesses: the headless demo
meets the lab thresholds, Ctrl-C shuts everything down (ports free again), a .tlog replays
into the view, the GCS serves its view."""

from __future__ import annotations

import json
import os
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


# --------------------------------------------------------------------------- issue 14


def _metric_rows(text: str) -> dict[int, tuple[float, float]]:
    """Follower id -> (max path error, max arc error) from the printed table."""
    rows = re.findall(r"^\s+([2-5])\s+(\d+\.\d{3})\s+\S+\s+(\d+\.\d{3})", text, re.M)
    return {int(k): (float(path), float(arc)) for k, path, arc in rows}


@pytest.mark.slow
def test_the_paper_demo_flies_every_follower_in_formation(tmp_path) -> None:
    """Issue 14 row 1: the paper demo (no mocap, the ground station sends the mission
    ellipse) flies; every follower's path error after 30 s is within the paper's 0.3 m."""
    metrics_path = tmp_path / "paper.json"
    demo = Proc(
        "demo", "--scenario", "paper", "--headless", "--duration", "120", "--speed", "4",
        "--metrics-json", str(metrics_path),
    )  # fmt: skip
    code = demo.finish(400.0)
    out = demo.text
    assert code == 0, out
    assert "Failsafe" not in out and "all thresholds met" in out, out
    metrics = json.loads(metrics_path.read_text())
    rows = {r["id"]: r for r in metrics["followers"]}
    assert sorted(rows) == [2, 3, 4, 5]
    for r in rows.values():  # measured after 30 s in formation, in the paper's error band
        # (at 4x the operator flow's wall time costs simulated time: the formation starts
        # 5-40 s into the run, depending on the machine's load)
        assert r["samples"] >= 20 * 100, r
        assert r["max_path_error_m"] <= 0.3, r
        assert r["max_arc_error_m"] <= 0.5, r
    assert {e["id"]: e["samples"] > 0 for e in metrics["estimators"]} == dict.fromkeys(
        range(1, 6), True
    )
    printed = _metric_rows(out)
    assert printed.keys() == rows.keys() and all(p <= 0.3 for p, _ in printed.values())


def _tree_sockets(pid: int) -> list[tuple[str, str, int]]:
    """(kind, address, port) of every inet socket of a process and its children."""
    import psutil

    root = psutil.Process(pid)
    found = []
    for proc in [root, *root.children(recursive=True)]:
        for c in proc.net_connections(kind="inet"):
            kind = "udp" if c.type == socket.SOCK_DGRAM else "tcp"
            found.append((kind, c.laddr.ip, c.laddr.port))
    return found


def test_demo_ports_confine_every_socket_and_ctrl_c_to_the_group_keeps_the_report() -> None:
    """Issue 14 rows 4 and 5: with --api-base and --view-port every socket of the demo and
    of its SITL is on 127.0.0.1 inside the given ports; SIGINT to the whole process group
    (a terminal's Ctrl-C) reaches the SITL once, through the demo: it prints the metrics,
    says that a flight shorter than the metrics window is not checked, and exits 0."""
    n = 5
    base = free_port_block(2 * n + 7)
    view_port = base + 2 * n + 6
    demo = subprocess.Popen(
        [*FORMATION, "demo", "--api-base", str(base), "--view-port", str(view_port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # its own group, as a terminal gives a foreground job
    )
    lines: list[str] = []
    running = threading.Event()

    def read() -> None:
        for line in demo.stdout:
            lines.append(line.rstrip())
            if line.startswith("running; Ctrl-C stops"):
                running.set()
        running.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        assert running.wait(180.0) and demo.poll() is None, "\n".join(lines)
        allowed = set(range(base, base + 2 * n + 6))
        sockets = _tree_sockets(demo.pid)
        udp = {(ip, port) for kind, ip, port in sockets if kind == "udp"}
        tcp = {(ip, port) for kind, ip, port in sockets if kind == "tcp"}
        assert len(udp) == 2 * n + 6, sorted(udp)  # SITL 2N + Vicon source + control; GCS 2;
        # the operator's and the SITL control client's sockets
        assert all(ip == "127.0.0.1" and port in allowed for ip, port in udp), sorted(udp)
        assert tcp == {("127.0.0.1", view_port)}, sorted(tcp)
        from test_docs_commands import fleet_modes

        stream = fleet_modes(base)
        deadline = time.monotonic() + 60.0
        modes: dict[int, int] = {}
        while time.monotonic() < deadline and not (
            len(modes) == n and all(m == D.FORMATION_CUSTOM_MODE_MISSION for m in modes.values())
        ):
            modes = next(stream)
        stream.close()
        assert all(m == D.FORMATION_CUSTOM_MODE_MISSION for m in modes.values()), modes
        os.killpg(demo.pid, signal.SIGINT)
        code = demo.wait(60.0)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
    text = "\n".join(lines)
    assert code == 0, text
    assert "the SITL exited" not in text and "SITL truth metrics" in text, text
    assert "not checked: vehicles 2, 3, 4, 5 flew" in text, text
    assert "never in formation" not in text, text
    assert all(_udp_free(p) for p in allowed) and _tcp_free(view_port)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--view-port", "99999"], "argument --view-port: 99999 must be an integer in 0..65535"),
        (["--api-base", "70000"], "argument --api-base: 70000 must be an integer in 1..65535"),
        (["--api-base", "65533"], "demo ports: api 65533-65537 is not in 1-65535"),
        (["--gcs-port", "30000"], "need --api-base"),
    ],
)
def test_bad_demo_ports_are_refused_before_the_sitl_starts(args, message) -> None:
    demo = Proc("demo", "--headless", *args)
    assert demo.finish(60.0) == 2, demo.text
    assert message in demo.text and "starting the SITL" not in demo.text, demo.text


def test_a_taken_demo_port_is_refused_before_the_sitl_starts() -> None:
    base = free_port_block(16)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", base + 11))  # the Vicon port of the layout
    try:
        demo = Proc("demo", "--headless", "--api-base", str(base))
        assert demo.finish(60.0) == 2, demo.text
    finally:
        taken.close()
    assert f"the vicon port {base + 11} is taken" in demo.text, demo.text
    assert "starting the SITL" not in demo.text
