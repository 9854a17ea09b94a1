"""Fuzz campaign (issue 12, part 4): mutated and absurd datagrams into a flying lab.

Starts ``formation sitl --scenario lab --links esp32 --api-bypass --vision mavlink`` and
``formation gcs`` (subprocesses, loopback ports only; both ``--unsigned``: a signed FC
drops every forged datagram at the signature check, tests/test_fc_signing.py, so the
campaign fuzzes what lies behind it), flies the lab formation with the
operator API (mission upload, arm, start), then sends ``--datagrams`` datagrams into each
of three targets, one after the other:

* **FC 3's API port**: a quarter valid-CRC messages of every type the FC handles with
  absurd values (benchmarks/fuzz_messages.py: first the sweep, every field of every type
  with every absurd value of its C type, then random combinations), a quarter mutations of
  genuine packets, a quarter random bytes, a quarter random absurd messages again;
* **the GCS's MAVLink port**: the same for the types the GCS handles (its vehicle
  registry's handlers), as system ids outside the fleet (the GCS admits 16) and as the
  fleet's ids from a foreign socket (dropped by the address rule);
* **the GCS's Vicon port**: structure-aware Vicon datagrams (absurd frame numbers, lying
  counts and sizes, truncations, the fleet's body names with NaN/inf/1e308 mm or
  out-of-range values, unknown bodies) and random bytes.

After each chunk of ``--chunk`` datagrams a TIMESYNC (a unique ``ts1``) is sent and its
answer awaited (resent every 0.5 s): the target handled the chunk, it did not hang (no
answer in ``--hang-s`` is a hang); the Vicon chunks are paced through the GCS's MAVLink
TIMESYNC. A monitor polls the SITL's control channel every 0.5 s: every vehicle's truth,
its FC's estimate and its command must stay finite and inside the hall (x in [-5, 5],
y in [-4, 4], z <= 3 m, the lab scenario). What the FC may legitimately change is
limited to what it is told validly: the FC fuzz leaves out MISSION_CLEAR_ALL,
MISSION_SET_CURRENT, SET_MODE and the acting COMMAND ids (arm, take-off, land, mode,
reboot, ...), keeps everything else;
a parameter that changed must have been sent with that exact (valid) value, a mission
change needs a MISSION_COUNT of 0 (a clear) sent to it. A ground phase on the fleet's
other end is left to the Hypothesis tests (tests/test_fuzz_stateful.py), which send every
type and command to the FC on its real flight software.

Checks at the end: both processes alive and answering, 0 hangs, 0 non-finite or
out-of-hall samples, parameters of all five vehicles (full download) and their missions
unchanged except as above, resident memory growth < 10 MB after a warm-up of
``--warmup`` datagrams per target, and the formation (the SITL's truth metrics over the
whole run, fuzzing included, plus ``--after-s`` of flight after it) within the lab
scenario's thresholds. A JSON summary goes to ``--json``; the exit code is 0 only if all
checks pass.

    nice -n 10 python benchmarks/fuzz_campaign.py --datagrams 1000000 --seed 1 --json out.json
    python benchmarks/fuzz_campaign.py --datagrams 10000 --after-s 5     # the suite's size
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fuzz_messages import AbsurdMessages, mutate, random_bytes, vicon_datagram  # noqa: E402

from firmware_model.fc.fc_params import all_params  # noqa: E402
from firmware_model.mavlink import dialect, make_mav, param_encoding  # noqa: E402
from firmware_model.params import ParamDef  # noqa: E402
from formation_sitl.testing import reserve_ports  # noqa: E402

VEHICLES = 5
TARGET = 3
HALL = {"x": (-5.0, 5.0), "y": (-4.0, 4.0), "z": (-0.5, 3.0)}
FUZZ_SYSID = 250
BODIES = tuple(f"fc{k}" for k in range(1, VEHICLES + 1))
FC_TYPES = (
    "HEARTBEAT", "TIMESYNC", "COMMAND_LONG", "COMMAND_INT", "REQUEST_DATA_STREAM",
    "FORMATION_ELLIPSE", "FORMATION_NEIGHBOUR_STATE", "VISION_POSITION_ESTIMATE", "ODOMETRY",
    "ATT_POS_MOCAP", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "MISSION_COUNT",
    "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
    "MISSION_REQUEST", "MISSION_ACK",
)  # fmt: skip
"""What the FC dispatches (FlightControllerEndpoint.port.handled) less MISSION_CLEAR_ALL,
MISSION_SET_CURRENT and SET_MODE, whose valid use would legitimately change the flight being
checked."""
HARMLESS_COMMANDS = (
    dialect.MAV_CMD_GET_MESSAGE_INTERVAL, dialect.MAV_CMD_REQUEST_MESSAGE,
    dialect.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, dialect.MAV_CMD_SET_MESSAGE_INTERVAL,
    0, 1, 2, 65534, 65535,
)  # fmt: skip
"""Command ids of the FC fuzz: the non-acting ones of the FC's table and unknown ones."""


# ------------------------------------------------------------------------- processes


class Process:
    """A subprocess whose output is kept; ready when a line starts with ``ready``."""

    def __init__(self, cmd: list[str], ready: str, timeout_s: float = 180.0) -> None:
        self.lines: list[str] = []
        self.process = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self._ready = threading.Event()
        self._marker = ready
        threading.Thread(target=self._read, daemon=True).start()
        if not self._ready.wait(timeout_s) or self.process.poll() is not None:
            self.process.kill()
            raise RuntimeError(f"{cmd[3]} did not start:\n" + "\n".join(self.lines[-30:]))

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip())
            if line.startswith(self._marker):
                self._ready.set()
        self._ready.set()

    def alive(self) -> bool:
        return self.process.poll() is None

    def rss_mb(self) -> float:
        """Resident memory (VmRSS) of the process, MB."""
        for line in Path(f"/proc/{self.process.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        raise RuntimeError("no VmRSS")

    def stop(self, timeout_s: float = 60.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait(10)


# ------------------------------------------------------------------------- the barrier


class Target:
    """A fuzzing socket aimed at one port; :meth:`barrier` waits for a TIMESYNC answer."""

    def __init__(self, name: str, port: int, probe_port: int | None = None) -> None:
        self.name = name
        self.addr = ("127.0.0.1", port)
        self.probe_addr = ("127.0.0.1", probe_port if probe_port is not None else port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.settimeout(0.05)
        self.probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.probe.bind(("127.0.0.1", 0))
        self.probe.settimeout(0.05)
        self.mav = make_mav(FUZZ_SYSID, 190)
        self.sent = 0
        self.barriers = 0
        self.hangs = 0
        self.max_barrier_s = 0.0
        self._ts1 = 0x7F00_0000_0000_0000

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.addr)
        except OSError:  # e.g. EMSGSIZE for an oversized datagram: not sent, not counted
            return
        self.sent += 1

    def drain(self) -> None:
        """Read and discard what the target sent back to the fuzzing socket."""
        while True:
            try:
                self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                return
            except OSError:
                return

    def barrier(self, hang_s: float) -> bool:
        """A TIMESYNC request with a unique ts1; True when it is answered."""
        self._ts1 += 1
        request = dialect.MAVLink_timesync_message(0, self._ts1).pack(self.mav)
        start = time.monotonic()
        next_send = start
        self.sock.setblocking(False)
        self.drain()
        self.sock.settimeout(0.05)
        while time.monotonic() - start < hang_s:
            if time.monotonic() >= next_send:
                self.probe.sendto(request, self.probe_addr)
                next_send = time.monotonic() + 0.5
            try:
                data, _ = self.probe.recvfrom(65535)
            except TimeoutError:
                continue
            if struct.pack("<q", self._ts1) in data:
                self.barriers += 1
                self.max_barrier_s = max(self.max_barrier_s, time.monotonic() - start)
                return True
        self.hangs += 1
        return False


# ------------------------------------------------------------------------- generators


def genuine_packets(target_sysid: int) -> list[bytes]:
    """A small genuine session to the FC (mutation seeds): nothing in it changes state."""
    mav = make_mav(FUZZ_SYSID, 190)
    msgs = [
        dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
        dialect.MAVLink_timesync_message(0, 123456789),
        dialect.MAVLink_param_request_read_message(target_sysid, 1, b"FORM_K1", -1),
        dialect.MAVLink_param_request_list_message(target_sysid, 1),
        dialect.MAVLink_mission_request_list_message(target_sysid, 1, 0),
        dialect.MAVLink_command_long_message(
            target_sysid, 1, dialect.MAV_CMD_REQUEST_MESSAGE, 0, 1, 0, 0, 0, 0, 0, 0
        ),
        dialect.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -1.5, 0.1, 0.2, 0.0),
        dialect.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 100, 80, 0, 0, 0, 0, 0, 0),
    ]
    return [m.pack(mav) for m in msgs]


def mavlink_stream(
    fuzz: AbsurdMessages, genuine: list[bytes], rng: random.Random
) -> Iterator[bytes]:
    """The sweep once, then a quarter each of absurd, mutated, random and absurd again."""
    yield from fuzz.sweep()
    while True:
        kind = rng.randrange(4)
        if kind == 1:
            yield mutate(rng.choice(genuine), rng)
        elif kind == 2:
            yield random_bytes(rng)
        else:
            yield fuzz.random()


def vicon_stream(rng: random.Random) -> Iterator[bytes]:
    frame = rng.randrange(2**32)
    while True:
        frame = (frame + rng.choice((1, 1, 1, 2, 13, -1))) % 2**32
        if rng.random() < 0.1:
            yield random_bytes(rng, 1200)
        else:
            yield vicon_datagram(rng, frame, BODIES + ("ghost", "x" * 23), absurd=True)


def harmless_vicon(data: bytes) -> bool:
    """Whether a fuzz Vicon datagram could be taken as a genuine pose (a real body name
    with a finite pose in the hall): those are left out, since the Vicon stream has no
    authentication (docs/reliability.md); everything else goes."""
    from gcs.vicon_client import ViconDecodeError, decode_object_stream

    try:
        packet = decode_object_stream(data)
    except ViconDecodeError:
        return True
    return not any(o.name in BODIES for o in packet.objects)


# ------------------------------------------------------------------------- monitor


class Monitor:
    """Polls the SITL's control channel; records every non-finite or out-of-hall sample."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)
        self.addr = ("127.0.0.1", port)
        self.samples = 0
        self.unanswered = 0
        self.non_finite: list[dict] = []
        self.outside: list[dict] = []
        self.extent = {"x": [0.0, 0.0], "y": [0.0, 0.0], "z": [0.0, 0.0]}
        self._stop = threading.Event()
        self._id = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def status(self) -> dict | None:
        self._id += 1
        self.sock.sendto(json.dumps({"id": self._id, "cmd": "status"}).encode(), self.addr)
        try:
            while True:
                reply = json.loads(self.sock.recvfrom(65535)[0])
                if reply.get("id") == self._id:
                    return reply.get("result")
        except (TimeoutError, ValueError):
            return None

    def _run(self) -> None:
        while not self._stop.wait(0.5):
            status = self.status()
            if status is None:
                self.unanswered += 1
                continue
            self.samples += 1
            for sysid, v in status["vehicles"].items():
                if not v.get("finite", True):
                    self.non_finite.append({"t_s": status["t_s"], "vehicle": sysid, **v})
                    continue
                for axis, value in zip("xyz", v["position_m"], strict=True):
                    lo, hi = HALL[axis]
                    ext = self.extent[axis]
                    ext[0], ext[1] = min(ext[0], value), max(ext[1], value)
                    if not lo <= value <= hi:
                        self.outside.append({"t_s": status["t_s"], "vehicle": sysid, **v})

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(5.0)


# ------------------------------------------------------------------------- the campaign


def fuzz_target(
    target: Target,
    stream: Iterator[bytes],
    count: int,
    chunk: int,
    hang_s: float,
    alive: Callable[[], bool],
    keep: Callable[[bytes], bool] = lambda _: True,
    on_sent: Callable[[bytes], None] = lambda _: None,
    budget_s: float = float("inf"),
) -> dict[str, Any]:
    start = time.monotonic()
    first_sent = target.sent
    sent = 0
    while sent < count and time.monotonic() - start < budget_s:
        n = 0
        while n < chunk and sent < count:
            data = next(stream)
            if not keep(data):
                continue
            target.send(data)
            on_sent(data)
            n += 1
            sent += 1
        if not target.barrier(hang_s) and not alive():
            break
    return {
        "sent": target.sent - first_sent,
        "wall_s": round(time.monotonic() - start, 1),
        "rate_per_s": round((target.sent - first_sent) / max(time.monotonic() - start, 1e-9)),
        "hangs": target.hangs,
        "max_barrier_s": round(target.max_barrier_s, 3),
    }


class ParamSetLog:
    """The (name, float32 value) of every PARAM_SET the FC fuzz sent to the target."""

    def __init__(self) -> None:
        self.sent: dict[str, set[float]] = {}
        self._mav = make_mav(1, 1)
        self.clears = 0

    def note(self, data: bytes) -> None:
        if len(data) < 10 or data[0] != 0xFD:
            return
        msg_id = int.from_bytes(data[7:10], "little")
        if msg_id not in (dialect.MAVLINK_MSG_ID_PARAM_SET, dialect.MAVLINK_MSG_ID_MISSION_COUNT):
            return
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a mutated packet: not a valid message
            self._mav = make_mav(1, 1)
            return
        for msg in msgs:
            if getattr(msg, "target_system", TARGET) not in (0, TARGET):
                continue
            if msg.get_type() == "PARAM_SET":
                raw = msg.param_id
                name = raw.decode("latin-1") if isinstance(raw, bytes) else raw
                name = name.split("\x00", 1)[0].strip()
                try:  # the number the FC takes from it (byte-wise by param_type)
                    number = param_encoding.decode(float(msg.param_value), msg.param_type)
                except param_encoding.ParamEncodingError:
                    continue  # (a type the FC rejects: nothing is set)
                self.sent.setdefault(name, set()).add(number)
            elif msg.get_type() == "MISSION_COUNT" and msg.count == 0:
                self.clears += 1


def parameter_problems(
    before: dict[int, dict[str, float]], after: dict[int, dict[str, float]], log: ParamSetLog
) -> list[str]:
    table: dict[str, ParamDef] = {p.name: p for p in all_params()}
    problems = []
    for sysid, values in before.items():
        for name, old in values.items():
            new = after[sysid].get(name)
            if new == old:
                continue
            sent = log.sent.get(name, set()) if sysid == TARGET else set()
            struct_new = struct.unpack("<f", struct.pack("<f", new))[0] if new is not None else None
            if struct_new not in sent:
                problems.append(f"vehicle {sysid}: {name} {old!r} -> {new!r} (never sent)")
                continue
            try:
                table[name].validate(new)
            except ValueError as exc:
                problems.append(f"vehicle {sysid}: {name} -> {new!r} invalid: {exc}")
    return problems


def run(args: argparse.Namespace) -> dict[str, Any]:
    rng = random.Random(args.seed)
    base = reserve_ports(2 * VEHICLES + 6).base  # (held until this script exits)
    api_base, local_base = base, base + VEHICLES
    gcs_port, vicon_port, control_port = (
        base + 2 * VEHICLES,
        base + 2 * VEHICLES + 1,
        base + 2 * VEHICLES + 2,
    )
    operator_port = base + 2 * VEHICLES + 3
    tmp = Path(tempfile.mkdtemp(prefix="fuzz-campaign-"))
    metrics_path = tmp / "metrics.json"
    gcs_status = tmp / "gcs-status.json"
    sitl_cmd = [
        sys.executable, "-m", "formation_cli.main", "sitl", "--scenario", "lab",
        "--links", "esp32", "--api-bypass", "--vision", "mavlink",
        "--vehicles", str(VEHICLES), "--seed", str(args.seed),
        "--api-base", str(api_base), "--local-base", str(local_base),
        "--gcs-port", str(gcs_port), "--vicon-port", str(vicon_port),
        "--control-port", str(control_port), "--flash-dir", str(tmp / "flash"),
        "--metrics-json", str(metrics_path),
        "--unsigned",  # (fuzz the parsers and services, not only the signature check)
    ]  # fmt: skip
    gcs_cmd = [
        sys.executable, "-m", "formation_cli.main", "gcs", "--port", str(gcs_port),
        "--vicon-port", str(vicon_port), "--mission", "0,0,3,2,0,1.5",
        "--status-json", str(gcs_status), "--unsigned",
    ]  # fmt: skip
    summary: dict[str, Any] = {"seed": args.seed, "datagrams_per_target": args.datagrams}
    started = time.monotonic()
    sitl = Process(sitl_cmd, "SITL ready")
    gcs = Process(gcs_cmd, "GCS ready")
    monitor = Monitor(control_port)
    from formation_cli.demo_cmd import formation_mission, wait_until_ready
    from gcs.operator import OperatorThread
    from sitl.scenario import load_scenario

    scenario = load_scenario("lab", [])
    op = OperatorThread.start(
        api_host="127.0.0.1", api_base=api_base, count=VEHICLES, bind=("127.0.0.1", operator_port)
    )
    try:
        if op.call(lambda o: o.wait_heartbeats("all", 30.0), 60.0):
            raise RuntimeError("the vehicles do not heartbeat")
        mission_result = op.call(lambda o: o.upload_mission(formation_mission(scenario)), 120)
        summary["start"] = start_formation(op, wait_until_ready)
        time.sleep(args.settle_s)  # into formation before the fuzzing starts

        def params() -> dict[int, dict[str, float]]:
            return {
                k: op.call(lambda o, k=k: o.fetch_params(k), 120) for k in range(1, VEHICLES + 1)
            }

        def missions() -> dict[int, list]:
            return {
                k: [i.to_dict() for i in op.call(lambda o, k=k: o.download_mission(k), 120)]
                for k in range(1, VEHICLES + 1)
            }

        params_before, missions_before = params(), missions()
        fc = Target("fc", api_base + TARGET - 1)
        gcs_mav = Target("gcs", gcs_port)
        vicon = Target("vicon", vicon_port, probe_port=gcs_port)
        log = ParamSetLog()
        fc_fuzz = AbsurdMessages(
            FC_TYPES, TARGET, 1, source=(FUZZ_SYSID, 190), command_ids=HARMLESS_COMMANDS,
            param_names=[p.name for p in all_params()] + ["BOGUS"], seed=args.seed,
        )  # fmt: skip
        gcs_types = sorted(set(gcs_registry_types()) | {"PARAM_VALUE", "MISSION_ACK"})
        streams = {
            "fc": mavlink_stream(fc_fuzz, genuine_packets(TARGET), random.Random(rng.random())),
            "gcs": gcs_stream(gcs_types, args.seed, random.Random(rng.random())),
            "vicon": vicon_stream(random.Random(rng.random())),
        }
        targets = {"fc": fc, "gcs": gcs_mav, "vicon": vicon}
        chunks = {"fc": args.chunk, "gcs": args.gcs_chunk, "vicon": args.gcs_chunk}
        alive = {"fc": sitl.alive, "gcs": gcs.alive, "vicon": gcs.alive}
        keep = {"vicon": harmless_vicon}
        note = {"fc": log.note}
        # warm-up, then the RSS baseline
        for name, target in targets.items():
            fuzz_target(target, streams[name], args.warmup, chunks[name], args.hang_s, alive[name],
                        keep.get(name, lambda _: True), note.get(name, lambda _: None))  # fmt: skip
        rss_before = {"sitl": sitl.rss_mb(), "gcs": gcs.rss_mb()}
        phases = {}
        for name, target in targets.items():
            phases[name] = fuzz_target(
                target, streams[name], args.datagrams, chunks[name], args.hang_s, alive[name],
                keep.get(name, lambda _: True), note.get(name, lambda _: None),
                budget_s=args.budget_s,
            )  # fmt: skip
            print(json.dumps({name: phases[name]}), flush=True)
        rss_after = {"sitl": sitl.rss_mb(), "gcs": gcs.rss_mb()}
        answers = {name: t.barrier(args.hang_s) for name, t in targets.items()}
        time.sleep(args.after_s)  # the formation after the fuzzing
        params_after, missions_after = params(), missions()
        summary.update(
            mission_upload=str(mission_result),
            phases=phases,
            answers_after=answers,
            rss_mb={"before": rss_before, "after": rss_after},
            rss_growth_mb={k: round(rss_after[k] - rss_before[k], 2) for k in rss_before},
            param_problems=parameter_problems(params_before, params_after, log),
            params_changed=sum(
                params_before[k][n] != params_after[k].get(n)
                for k in params_before
                for n in params_before[k]
            ),  # fmt: skip
            mission_clears_sent=log.clears,
            missions_unchanged={
                k: missions_before[k] == missions_after[k] for k in missions_before
            },
        )
    finally:
        op.close()
        monitor.stop()
        sitl_code = sitl.stop()  # first: it writes the metrics while the GCS still feeds it
        gcs_code = gcs.stop()
    metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else {}
    from sitl.batch.metrics import check_sitl_rows

    if not args.check_formation:
        failures = []
    elif metrics:
        failures = check_sitl_rows(
            metrics["followers"], scenario.thresholds, scenario.metrics_after_s
        )
    else:
        failures = ["no metrics"]
    gcs_report = json.loads(gcs_status.read_text()) if gcs_status.exists() else {}
    summary.update(
        exit_codes={"sitl": sitl_code, "gcs": gcs_code},
        monitor={
            "samples": monitor.samples,
            "unanswered": monitor.unanswered,
            "non_finite": monitor.non_finite[:5],
            "non_finite_count": len(monitor.non_finite),
            "outside_hall": monitor.outside[:5],
            "outside_hall_count": len(monitor.outside),
            "extent_m": monitor.extent,
        },
        formation={"followers": metrics.get("followers"), "failures": failures},
        fc_endpoints=metrics.get("endpoints"),
        api_ports=metrics.get("api_ports"),
        gcs_status={k: gcs_report.get(k) for k in ("rx", "vicon", "vehicles") if k in gcs_report},
        wall_s=round(time.monotonic() - started, 1),
        output={"sitl": sitl.lines[-60:], "gcs": gcs.lines[-60:]},
    )
    summary["problems"] = campaign_problems(summary)
    return summary


def start_formation(op: Any, wait_until_ready: Callable) -> dict[str, str]:
    """Arm and start every vehicle as an operator would: wait for healthy estimators, and
    retry the ones that refuse (a loaded machine can delay a vision fix)."""
    pending = list(range(1, VEHICLES + 1))
    results: dict[str, str] = {}
    for _ in range(10):
        op.call(lambda o: wait_until_ready(o, 30.0), 60.0)
        armed = op.call(lambda o, sel=pending: o.arm(sel), 60)
        ready = [k for k in pending if armed[k].ok]
        started = op.call(lambda o, sel=ready: o.start_formation(sel), 60) if ready else {}
        for k, result in started.items():
            results[str(k)] = result.detail
        pending = [k for k in pending if not (armed[k].ok and started.get(k) and started[k].ok)]
        if not pending:
            return results
        time.sleep(2.0)
    raise RuntimeError(f"vehicles {pending} cannot be armed and started: {results}")


def gcs_registry_types() -> list[str]:
    from gcs.vehicles import VehicleRegistry

    return list(VehicleRegistry().handlers)


def gcs_stream(types: list[str], seed: int, rng: random.Random) -> Iterator[bytes]:
    """As strangers (sysids 6..30) and as the fleet from a foreign socket."""
    fuzzers = [
        AbsurdMessages(types, 255, 190, source=(sysid, 1), seed=seed + sysid)
        for sysid in [*range(1, VEHICLES + 1), *range(6, 31)]
    ]
    genuine = [
        dialect.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(make_mav(s, 1))
        for s in (3, 7, 250)
    ]
    for f in fuzzers:
        yield from f.sweep()
    while True:
        kind = rng.randrange(4)
        if kind == 1:
            yield mutate(rng.choice(genuine), rng)
        elif kind == 2:
            yield random_bytes(rng)
        else:
            yield rng.choice(fuzzers).random()


def campaign_problems(s: dict[str, Any]) -> list[str]:
    problems = []
    if s["exit_codes"] != {"sitl": 0, "gcs": 0}:
        problems.append(f"exit codes {s['exit_codes']}")
    for name, phase in s.get("phases", {}).items():
        if phase["hangs"]:
            problems.append(f"{name}: {phase['hangs']} hangs")
    if not all(s.get("answers_after", {}).values()):
        problems.append(f"not answering afterwards: {s.get('answers_after')}")
    if s["monitor"]["non_finite_count"] or s["monitor"]["outside_hall_count"]:
        problems.append("non-finite or out-of-hall samples")
    if s["monitor"]["samples"] == 0:
        problems.append("the monitor got no status")
    problems += s.get("param_problems", [])
    if not all(s.get("missions_unchanged", {}).values()) and not s.get("mission_clears_sent"):
        problems.append(f"missions changed: {s.get('missions_unchanged')}")
    for name, growth in s.get("rss_growth_mb", {}).items():
        if growth >= 10.0:
            problems.append(f"{name} RSS grew {growth} MB")
    problems += [f"formation: {f}" for f in s["formation"]["failures"]]
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--datagrams", type=int, default=1_000_000, help="per target")
    p.add_argument("--warmup", type=int, default=10_000, help="per target, before the RSS baseline")
    p.add_argument("--chunk", type=int, default=200, help="datagrams between barriers (FC)")
    p.add_argument("--gcs-chunk", type=int, default=500, help="the same for the GCS's ports")
    p.add_argument(
        "--check-formation",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="check the lab thresholds (needs --settle-s + --after-s beyond the metrics' 30 s)",
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--hang-s", type=float, default=5.0, help="barrier timeout = a hang")
    p.add_argument("--budget-s", type=float, default=1800.0, help="wall-time bound per target")
    p.add_argument("--settle-s", type=float, default=20.0, help="formation flight before")
    p.add_argument("--after-s", type=float, default=60.0, help="formation flight after")
    p.add_argument("--json", type=Path, help="write the summary here")
    args = p.parse_args(argv)
    summary = run(args)
    text = json.dumps(summary, indent=1, default=str)
    if args.json:
        args.json.write_text(text + "\n")
    print(json.dumps({k: summary[k] for k in ("phases", "rss_growth_mb", "problems", "wall_s")
                      if k in summary}, indent=1, default=str))  # fmt: skip
    return 0 if not summary["problems"] else 1


if __name__ == "__main__":
    sys.exit(main())
