"""Benchmark of the ground station (issue 5): latency, 20 Hz jitter and CPU for five vehicles.

The ``GroundStation`` runs in this process (main thread, real UDP sockets on loopback). A
child process plays the rest of the lab, paced on the wall clock at ``--speed`` x real
time, in two child processes (so that neither measures the other's GIL): one sends a
Vicon Tracker's frames (the emulator: 2.5 mm noise, 1 % dropout bursts; five bodies, the
leader on the 3 m x 2 m ellipse) at 120 Hz and the telemetry of five flight controllers
(HEARTBEAT 1 Hz, ATTITUDE 50 Hz, LOCAL_POSITION_NED 30 Hz, FORMATION_STATUS 10 Hz,
SYS_STATUS 2 Hz, neighbour broadcasts 5 Hz, TIMESYNC 1 Hz: more than the FC defaults);
the other receives on the same five FC sockets and time-stamps what the GCS sends them.
Reported:

* latency from the Vicon datagram that starts a 20 Hz cycle to the ellipse packet:
  inside the GCS (``recvfrom`` returned -> last ``sendto`` done) and end to end (child's
  ``sendto`` of the frame -> the kernel's receive time stamp of the packet at FC 1 and at
  FC 5, the first and the last target; Linux SO_TIMESTAMPNS), p50 / p99 / max;
* jitter of the 20 Hz stream: |interval - 50 ms| between consecutive packets at FC 5
  (includes the child's pacing of the Vicon frames), between the GCS's sends, and the part
  the GCS adds: the change of the frame-to-FC-1 latency from one cycle to the next;
* the GCS's CPU time per wall second (its share of one core), fit times, deferred fits.

    python benchmarks/bench_gcs.py                 # 40 s at 1x (one lap: the fit window fills)
    python benchmarks/bench_gcs.py --speed 10 --seconds 40
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import selectors
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from firmware_model.mavlink import dialect, make_mav  # noqa: E402
from gcs.app import GcsConfig, GroundStation  # noqa: E402

RATE_HZ = 120.0
LAP_S = 31.7
TELEMETRY_HZ = {"ATTITUDE": 50.0, "LPN": 30.0, "STATUS": 10.0, "SYS": 2.0, "NB": 5.0}


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _truth(t_s: float) -> dict:
    th = math.pi / 2 - 2 * math.pi * t_s / LAP_S
    w = -2 * math.pi / LAP_S
    leader = (3 * math.cos(th), 2 * math.sin(th), 1.5)
    heading = math.atan2(2 * math.cos(th) * w, -3 * math.sin(th) * w)
    out = {"fc1": (leader, (0.0, 0.0, heading))}
    for s in range(2, 6):
        lag = th + 0.15 * (s - 1)
        r = 1.0 + 0.1 * (s % 2)
        out[f"fc{s}"] = ((3 * r * math.cos(lag), 2 * r * math.sin(lag), 1.5), (0.0, 0.0, lag))
    return out


def _telemetry(kind: str, t_s: float, sysid: int) -> dialect.MAVLink_message:
    ms = int(t_s * 1e3)
    if kind == "ATTITUDE":
        return dialect.MAVLink_attitude_message(ms, 0.01, -0.02, 1.0, 0.0, 0.0, 0.1)
    if kind == "LPN":
        return dialect.MAVLink_local_position_ned_message(ms, 1.0, 2.0, -1.5, 0.3, 0.2, 0.0)
    if kind == "STATUS":
        return dialect.MAVLink_formation_status_message(
            ms, 0.01, 0.0, 0.02, 0.0, 0.0, 0.5, 0.0, 3, 9, 0.01, 7, 2, 40, 12
        )
    if kind == "SYS":
        return dialect.MAVLink_sys_status_message(0, 0, 0, 300, 12000, -1, 90, 0, 0, 0, 0, 0, 0)
    return dialect.MAVLink_formation_neighbour_state_message(
        int(t_s * 1e6), 1, 1.0, 2.0, 0.3, 0.2, 0.1, 0.5, 1.2, 3, 1
    )


def _fc_sockets() -> dict[int, tuple[socket.socket, dialect.MAVLink, dialect.MAVLink]]:
    """Five FC sockets (bound), each with an encoder and a parser."""
    fcs = {}
    for s in range(1, 6):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        sock.bind(("127.0.0.1", 0))
        fcs[s] = (sock, make_mav(s, 1), make_mav(255, 0))
    return fcs


SO_TIMESTAMPNS = 35  # Linux: kernel receive time stamps (CLOCK_REALTIME), SCM_TIMESTAMPNS too
_TIMESPEC = struct.Struct("@qq")


def _kernel_stamps(sock: socket.socket) -> bool:
    """Ask for kernel receive time stamps (Linux); False where unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def _recv_stamped(sock: socket.socket, kernel: bool) -> tuple[bytes, float]:
    """One datagram and its arrival time (kernel stamp if enabled, else now), CLOCK_REALTIME."""
    if not kernel:
        data = sock.recv(65535)
        return data, time.time()
    data, anc, _, _ = sock.recvmsg(65535, socket.CMSG_SPACE(_TIMESPEC.size))
    for level, kind, raw in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            sec, nsec = _TIMESPEC.unpack(raw[: _TIMESPEC.size])
            return data, sec + nsec * 1e-9
    return data, time.time()


def sink(conn, fcs: dict, seconds_wall: float) -> None:
    """Child process: receive on the five FC sockets, time-stamp every ellipse packet with
    the kernel's receive time (so that the sink's own scheduling does not count)."""
    sel = selectors.DefaultSelector()
    kernel = True
    for s, (sock, _, _) in fcs.items():
        sock.setblocking(False)
        kernel = _kernel_stamps(sock) and kernel
        sel.register(sock, selectors.EVENT_READ, s)
    received: dict[int, list[tuple[float, int]]] = {s: [] for s in fcs}  # (wall, seq)
    poses = dict.fromkeys(fcs, 0)
    conn.send("ready")
    end = conn.recv() + seconds_wall
    while time.time() < end:
        for key, _ in sel.select(0.05):
            sock, _, parser = fcs[key.data]
            while True:
                try:
                    data, now = _recv_stamped(sock, kernel)
                except BlockingIOError:
                    break
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "FORMATION_ELLIPSE":
                        received[key.data].append((now, m.seq))
                    elif m.get_type() == "VISION_POSITION_ESTIMATE":
                        poses[key.data] += 1
    conn.send({"received": received, "poses": poses, "kernel_stamps": kernel})


def lab(conn, fcs: dict, mav_port: int, vicon_port: int, seconds: float, speed: float) -> None:
    """Child process: Vicon + the five FCs' telemetry, paced at ``speed`` x wall time."""
    from sitl.mocap.vicon import ViconConfig, ViconEmulator, encode_frame_datagrams

    emu = ViconEmulator(ViconConfig())
    rng = np.random.default_rng(0)
    vicon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_addr = ("127.0.0.1", mav_port)
    events: list[tuple[float, str, int]] = []  # (t, kind, arg) on the simulated timeline
    n_frames = int(seconds * RATE_HZ)
    events += [(k / RATE_HZ, "frame", k) for k in range(n_frames)]
    for s in range(1, 6):
        phase = 0.013 * s
        events += [(phase + i, "HEARTBEAT", s) for i in range(int(seconds))]
        events += [(phase + 0.5 + i, "TIMESYNC", s) for i in range(int(seconds))]
        for kind, hz in TELEMETRY_HZ.items():
            events += [(phase + i / hz, kind, s) for i in range(int(seconds * hz))]
    events.sort()
    frame_sent = np.zeros(n_frames)
    for sock, mav, _ in fcs.values():  # discovery before the clock starts
        sock.sendto(dialect.MAVLink_heartbeat_message(2, 0, 129, 4, 4, 3).pack(mav), gcs_addr)
    conn.send("ready")
    wall0 = conn.recv()
    for t, kind, arg in events:
        due = wall0 + t / speed
        left = due - time.time()
        if left > 0:
            time.sleep(left)  # no spinning: two vCPUs are shared by three processes
        if kind == "frame":
            frame = emu.frame(t, _truth(t), rng)
            data = encode_frame_datagrams(frame.frame_number, frame.items())
            frame_sent[arg] = time.time()
            for d in data:
                vicon.sendto(d, ("127.0.0.1", vicon_port))
            continue
        sock, mav, _ = fcs[arg]
        if kind == "HEARTBEAT":
            msg = dialect.MAVLink_heartbeat_message(2, 0, 129, 4, 4, 3)
        elif kind == "TIMESYNC":
            msg = dialect.MAVLink_timesync_message(0, int(t * 1e9))
        else:
            msg = _telemetry(kind, t, arg)
        packet = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        sock.sendto(packet, gcs_addr)
    conn.send(frame_sent.tolist())


def _pct(values: list[float] | np.ndarray, scale: float = 1e3) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    if not v.size:
        return {}
    return {
        "n": int(v.size),
        "p50": round(float(np.percentile(v, 50)) * scale, 3),
        "p99": round(float(np.percentile(v, 99)) * scale, 3),
        "max": round(float(v.max()) * scale, 3),
    }


def run(seconds: float, speed: float) -> dict:
    mav_port, vicon_port = _free_ports(2)
    ctx = mp.get_context("fork")  # the children share the FC sockets; no thread runs yet
    fcs = _fc_sockets()
    wall_s = seconds / speed
    sink_conn, sink_child = ctx.Pipe()
    lab_conn, lab_child = ctx.Pipe()
    sink_proc = ctx.Process(target=sink, args=(sink_child, fcs, wall_s + 0.5))
    lab_proc = ctx.Process(target=lab, args=(lab_child, fcs, mav_port, vicon_port, seconds, speed))
    sink_proc.start()
    lab_proc.start()
    for sock, _, _ in fcs.values():
        sock.close()
    gcs = GroundStation(GcsConfig(port=mav_port, vicon_port=vicon_port))
    stop = threading.Event()
    try:
        assert sink_conn.recv() == "ready" and lab_conn.recv() == "ready"
        deadline = time.monotonic() + 10
        while len(gcs.registry.vehicles) < 5 and time.monotonic() < deadline:
            gcs.poll(0.05)
        wall0 = time.time() + 0.1  # CLOCK_REALTIME, the clock of the kernel stamps
        sink_conn.send(wall0)
        lab_conn.send(wall0)
        gcs.run(stop, duration_s=wall_s + 0.3)
        frame_sent = lab_conn.recv()
        result = sink_conn.recv()
        lab_proc.join(30)
        sink_proc.join(30)
    finally:
        gcs.close()
    status = gcs.status()
    sent = np.asarray(frame_sent)
    rx1 = dict((seq, w) for w, seq in result["received"][1])
    rx5 = dict((seq, w) for w, seq in result["received"][5])
    e2e_first, e2e_last, added = [], [], []
    previous: tuple[int, float] | None = None
    for seq, gcs_t, _ in gcs.uplink.stats.cycle_log:
        k = round(gcs_t * RATE_HZ)
        if not (0 <= k < sent.size and sent[k] > 0 and seq in rx1 and seq in rx5):
            continue
        if rx1[seq] < sent[k]:
            continue  # a cycle on the wall clock before the first frame
        e2e_first.append(rx1[seq] - sent[k])
        e2e_last.append(rx5[seq] - sent[k])
        if previous is not None and previous[0] == seq - 1:
            added.append(abs(e2e_first[-1] - previous[1]))  # interval error the GCS added
        previous = (seq, e2e_first[-1])
    walls = sorted(rx5.values())
    period = 0.05 / speed
    jitter = np.abs(np.diff(walls) - period)[1:] if len(walls) > 2 else np.array([])
    send_walls = [w for _, t, w in gcs.uplink.stats.cycle_log if t > 0.1]
    send_jitter = np.abs(np.diff(send_walls) - period)[2:] if len(send_walls) > 3 else []
    ellipse = status["ellipse"]
    timing = status["timing"]
    return {
        "seconds_mocap": seconds,
        "speed": speed,
        "gcs_latency_ms": ellipse["latency_ms"],
        "e2e_latency_ms_fc1": _pct(e2e_first),
        "e2e_latency_ms_fc5": _pct(e2e_last),
        "jitter_ms": _pct(jitter),
        "send_jitter_ms": _pct(send_jitter),
        "gcs_added_jitter_ms": _pct(added),
        "kernel_stamps": result["kernel_stamps"],
        "ellipse_rate_hz_gcs_time": ellipse["rate_hz_gcs_time"],
        "ellipse_cycles": ellipse["cycles"],
        "cycles_skipped": status["clock"]["ellipse_cycles_skipped"],
        "flags": ellipse["flags"],
        "fit_ms": ellipse["fit"]["fit_time_ms"],
        "fits": ellipse["fit"]["fits"],
        "fits_deferred": ellipse["fit"]["deferred_for_cpu"],
        "fits_coalesced": ellipse["fit"]["coalesced"],
        "poses_received": result["poses"],
        "vicon_frames": status["vicon"]["frames"],
        "missed_frames": status["vicon"]["missed_frames"],
        "mavlink_messages": status["mavlink"]["messages"],
        "cpu_share": timing["cpu_share"],
        "cpu_s": timing["cpu_s"],
        "wall_s": timing["wall_s"],
        "last_fit": ellipse["fit"]["last_good"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=40.0, help="mocap seconds to run (40)")
    ap.add_argument("--speed", type=float, default=1.0, help="mocap / wall time factor (1)")
    ap.add_argument("--json", type=Path, help="write the result here")
    args = ap.parse_args()
    result = run(args.seconds, args.speed)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text)


if __name__ == "__main__":
    main()
