"""kill -9 campaign (issue 12): SIGKILL the SITL while it writes its flash, then check.

Each iteration starts ``formation sitl --scenario lab --links none --api-bypass`` on one
flash folder (kept across iterations), runs one *action* against vehicle 1's API port and
SIGKILLs the SITL's process group at a seeded random moment inside it. The lab is signed:
the campaign makes two keys A and B from its seed (files in the run's folder, never the
user's key), starts the SITL with ``--signing-key A`` (which goes into the flash of an FC
that has no key yet; an FC keeps the key it stores) and signs everything it sends with the
key vehicle 1's flash holds. Before the next boot it checks the folder with the FC's own
loaders, read-only (on an in-memory copy):

* no document corrupt, no stored value or mission invalid;
* every stored item old or new: each parameter holds its value from before the iteration
  or one of the values sent to it, and the mission is the one stored before or the whole
  new one; the other vehicles' documents are byte-identical;
* leftover ``.tmp`` files are counted (evidence of a kill inside a write).

After the next "SITL ready" no ``.tmp`` file may remain (the boot removes them) and the
FC answers a PARAM_REQUEST_READ signed with the stored key (after a key change also: it
does not answer one signed with the other key). The actions cycle; each is a class with
``drive`` (run the workload, kill at the chosen moment, return what was sent) and ``check``:

* ``params``: a burst of 300 PARAM_SETs over 10 float parameters, each alternating two
  valid values (every accepted set is a 12 ms fsynced flash write, so the burst keeps the
  FC writing for seconds); killed uniformly within the expected processing time;
* ``mission``: a 401-item mission upload (two missions alternating) answered item by item;
  killed uniformly within the upload, or (every other time) 0-100 ms after the last item,
  when the FC commits the mission to flash;
* ``key``: a signing-key change A -> B or B -> A with ``gcs.operator.key_install.install_key``
  (what ``formation keys install`` runs: SETUP_SIGNING signed with the current key, then a
  status request signed with the new one). Killed uniformly within 1.5 times the last
  confirmed install's duration (a few ms over loopback), or (every other time) 0-15 ms
  after the signing document's ``.tmp`` file appears, i.e. inside the fsynced write or just
  after its rename. The stored key must be the old one
  (with the document byte-identical) or the new one, and every other document unchanged.

    nice -n 10 python benchmarks/kill9_campaign.py --iterations 100 --seed 1 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from firmware_model.fc.fc_params import all_params  # noqa: E402
from firmware_model.fc.flash import (  # noqa: E402
    MemoryFlash,
    MissionFlash,
    ParamFlash,
    SigningFlash,
    SigningRecord,
    mission_document,
    param_document,
    signing_document,
)
from firmware_model.mavlink import dialect, encode, make_mav, parse_datagram  # noqa: E402
from firmware_model.mavlink.signing import SigningKey, SigningState  # noqa: E402
from firmware_model.mission import (  # noqa: E402
    MissionItem,
    land_item,
    orbit_item,
    slot_item,
    takeoff_item,
    validate_mission,
)
from firmware_model.params import ParamDef  # noqa: E402
from formation_cli.signing_args import write_key_file  # noqa: E402
from formation_sitl.testing import reserve_ports  # noqa: E402
from gcs.operator.key_install import install_key  # noqa: E402

VEHICLES = 5
TARGET = 1
MISSION_CAPACITY = 500
READY_TIMEOUT_S = 120.0
CLIENT_LINK_ID = 1


class Sitl:
    """A ``formation sitl`` process group on free loopback ports; ``key`` is the one vehicle
    ``TARGET`` stores (what the campaign signs with)."""

    def __init__(self, flash_dir: Path, log_dir: Path, key_file: Path, key: SigningKey) -> None:
        self.ports = reserve_ports(2 * VEHICLES + 1)  # (the fixture's locked blocks)
        base = self.api_base = self.ports.base
        self.key = key
        cmd = [
            sys.executable, "-m", "formation_cli.main", "sitl",
            "--scenario", "lab", "--links", "none", "--api-bypass",
            "--vehicles", str(VEHICLES),
            "--api-base", str(base), "--local-base", str(base + VEHICLES),
            "--gcs-port", str(base + 2 * VEHICLES), "--vicon-port", "0",
            "--flash-dir", str(flash_dir), "--no-truth-metrics", "--signing-key", str(key_file),
        ]  # fmt: skip
        self.log_path = log_dir / "sitl-last.log"
        self.lines: list[str] = []
        self.process = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,  # its own process group: SIGKILL reaches any worker
        )
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        if not self._ready.wait(READY_TIMEOUT_S) or self.process.poll() is not None:
            self.kill()
            raise RuntimeError("SITL did not start:\n" + "\n".join(self.lines[-30:]))

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip())
            if line.startswith("SITL ready"):
                self._ready.set()
        self._ready.set()

    def kill(self) -> None:
        """SIGKILL the whole process group (this process's own child) and reap it."""
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(30)
        self.ports.release()
        self.log_path.write_text("\n".join(self.lines) + "\n")


_SIGNERS: dict[SigningKey, SigningState] = {}


def signer(key: SigningKey) -> SigningState:
    """One signing state per key for the whole run (its timestamps only grow, so no client
    of a later iteration looks like a replay of an earlier one)."""
    if key not in _SIGNERS:
        _SIGNERS[key] = SigningState(key, time.time, link_id=CLIENT_LINK_ID)
    return _SIGNERS[key]


class Client:
    """A raw MAVLink peer of vehicle ``TARGET``'s API port (system 255), signing with
    ``key`` (default: the key the SITL's vehicle stores)."""

    def __init__(self, sitl: Sitl, key: SigningKey | None = None) -> None:
        self.addr = ("127.0.0.1", sitl.api_base + TARGET - 1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.mav = make_mav(255, 190)
        self.signing = signer(key or sitl.key)

    def send(self, msg: Any) -> None:
        self.sock.sendto(encode(msg, self.mav, self.signing), self.addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def receive(self) -> list[Any]:
        try:
            data, _ = self.sock.recvfrom(65535)
        except (TimeoutError, BlockingIOError):
            return []
        return parse_datagram(self.mav, data)[0]

    def close(self) -> None:
        self.sock.close()


# ------------------------------------------------------------------------- the flash


def snapshot(flash_dir: Path) -> dict[str, bytes]:
    """The folder's documents (not the temporary files), as bytes."""
    return {
        p.name: p.read_bytes()
        for p in flash_dir.iterdir()
        if p.is_file() and not p.name.endswith(".tmp")
    }


def temp_files(flash_dir: Path) -> list[str]:
    return sorted(p.name for p in flash_dir.iterdir() if p.name.endswith(".tmp"))


def load_params(docs: dict[str, bytes], sysid: int) -> tuple[dict[str, float], list[str]]:
    """Vehicle ``sysid``'s stored parameters from a copy of the folder; problems found."""
    report = ParamFlash(MemoryFlash(docs), sysid, all_params()).load()
    problems = []
    if report.corrupt:
        problems.append(f"{param_document(sysid)} corrupt")
    if report.invalid or report.unknown:
        problems.append(
            f"{param_document(sysid)}: invalid {report.invalid}, unknown {report.unknown}"
        )
    return report.values, problems


def load_mission(docs: dict[str, bytes], sysid: int) -> tuple[tuple[MissionItem, ...], list[str]]:
    report = MissionFlash(MemoryFlash(docs), sysid, MISSION_CAPACITY).load()
    problems = []
    if report.corrupt:
        problems.append(f"{mission_document(sysid)} corrupt")
    if report.rejected:
        problems.append(f"{mission_document(sysid)} rejected: {report.rejected}")
    return report.items, problems


def load_signing(docs: dict[str, bytes], sysid: int) -> SigningRecord:
    return SigningFlash(MemoryFlash(docs), sysid).load()


def common_checks(before: dict[str, bytes], after: dict[str, bytes]) -> list[str]:
    """Every vehicle's documents load cleanly; the other vehicles' are byte-identical."""
    problems: list[str] = []
    for sysid in range(1, VEHICLES + 1):
        problems += load_params(after, sysid)[1] + load_mission(after, sysid)[1]
        record = load_signing(after, sysid)
        if record.corrupt or record.key is None:
            problems.append(f"{signing_document(sysid)}: corrupt or no key")
        if sysid != TARGET:
            names = (param_document(sysid), mission_document(sysid), signing_document(sysid))
            for name in names:
                if before.get(name) != after.get(name):
                    problems.append(f"{name} changed though nothing was sent to vehicle {sysid}")
    corrupt = [name for name in after if name.endswith(".corrupt")]
    if corrupt:
        problems.append(f"corrupt documents moved aside: {corrupt}")
    return problems


# ------------------------------------------------------------------------- actions


class Action(Protocol):
    name: str

    def drive(self, sitl: Sitl, rng: random.Random) -> dict[str, Any]:
        """Run the workload against ``sitl`` and SIGKILL it at a random moment inside it;
        what was sent (for :meth:`check`) and how far it got."""
        ...

    def check(
        self, before: dict[str, bytes], after: dict[str, bytes], sent: dict[str, Any]
    ) -> list[str]:
        """Problems of the stored items: each must be old or new."""
        ...


def f32(value: float) -> float:
    import struct

    return struct.unpack("<f", struct.pack("<f", value))[0]


def burst_params() -> list[tuple[ParamDef, tuple[float, float]]]:
    """Ten float parameters with two valid float32-exact values each."""
    chosen = []
    for definition in all_params():
        if definition.kind != "float" or definition.choices:
            continue
        span = definition.max - definition.min
        if not (0 < span < 1e6):
            continue
        values = tuple(f32(round((definition.min + q * span) * 256) / 256) for q in (0.3, 0.7))
        if all(definition.min <= v <= definition.max for v in values) and values[0] != values[1]:
            chosen.append((definition, values))
        if len(chosen) == 10:
            break
    return chosen


@dataclass
class ParamBurst:
    name: str = "params"
    sets: int = 300
    expected_s: float = 3.0
    """A little less than 300 fsynced writes take: kills land inside the burst."""
    params: list[tuple[ParamDef, tuple[float, float]]] = field(default_factory=burst_params)

    def drive(self, sitl: Sitl, rng: random.Random) -> dict[str, Any]:
        client = Client(sitl)
        kill_after_s = rng.uniform(0.0, self.expected_s)
        sent: dict[str, list[float]] = {}
        echoes = 0
        start = time.monotonic()
        try:
            flip = rng.randrange(2)
            for j in range(self.sets):
                definition, values = self.params[j % len(self.params)]
                value = values[(j // len(self.params) + flip) % 2]
                client.send(
                    dialect.MAVLink_param_set_message(
                        TARGET, 1, definition.name.encode(), value, dialect.MAV_PARAM_TYPE_REAL32
                    )
                )
                sent.setdefault(definition.name, []).append(value)
                if j % 20 == 19:  # leave the FC's socket buffer room
                    echoes += sum(m.get_type() == "PARAM_VALUE" for m in client.receive())
            while time.monotonic() - start < kill_after_s:
                echoes += sum(m.get_type() == "PARAM_VALUE" for m in client.receive())
        finally:
            sitl.kill()
            client.close()
        return {"sent": sent, "kill_after_s": kill_after_s, "echoes": echoes}

    def check(
        self, before: dict[str, bytes], after: dict[str, bytes], sent: dict[str, Any]
    ) -> list[str]:
        old, _ = load_params(before, TARGET)
        new, _ = load_params(after, TARGET)
        problems = []
        for name, value in new.items():
            allowed = {old[name], *sent["sent"].get(name, [])}
            if value not in allowed:
                problems.append(f"{name} = {value!r}: neither old {old[name]!r} nor a value sent")
        return problems


def upload_mission(variant: int) -> list[MissionItem]:
    """A valid 401-item mission; the variants differ in every orbit item."""
    items = [takeoff_item(0, 1.5), slot_item(1, 0.0, -0.5, -1, 1)]
    for k in range(398):
        items.append(
            orbit_item(len(items), 0.002 * k, -0.003 * k + 0.5 * variant, 3.0, 2.0, 0.001 * k,
                       0.5 + 0.1 * variant, 1.5)
        )  # fmt: skip
    items.append(land_item(len(items)))
    check = validate_mission(items, MISSION_CAPACITY)
    assert check.ok, check.reason
    return items


def as_stored(items: list[MissionItem]) -> tuple[MissionItem, ...]:
    """The items as the FC stores them: through MISSION_ITEM_INT (float32 parameters)."""
    mav = make_mav(255, 190)
    out = []
    for item in items:
        (msg,) = mav.parse_buffer(item.to_message(TARGET, 1).pack(mav))
        out.append(MissionItem.from_message(msg))
    return tuple(out)


def same_items(a: tuple[MissionItem, ...], b: tuple[MissionItem, ...]) -> bool:
    """Equal as stored (a DO_FORMATION_SLOT's z is NaN, which == does not match)."""
    return [i.to_dict() for i in a] == [i.to_dict() for i in b]


@dataclass
class MissionUpload:
    name: str = "mission"
    expected_s: float = 2.0
    """Updated with each completed upload's duration."""
    count: int = 0

    def drive(self, sitl: Sitl, rng: random.Random) -> dict[str, Any]:
        self.count += 1
        variant = (self.count // 2) % 2  # both variants in both kill modes
        items = upload_mission(variant)
        at_commit = self.count % 2 == 0
        kill_after_s = rng.uniform(0.0, self.expected_s)
        kill_after_last_s = rng.uniform(0.0, 0.1)
        client = Client(sitl)
        start = time.monotonic()
        last_sent: float | None = None
        served = 0
        acked = None
        count_msg = dialect.MAVLink_mission_count_message(TARGET, 1, len(items), 0)
        client.send(count_msg)
        resend = start + 0.5
        try:
            while True:
                now = time.monotonic()
                if at_commit and last_sent is not None and now - last_sent >= kill_after_last_s:
                    break
                if not at_commit and now - start >= kill_after_s:
                    break
                if acked is not None or now - start > 30.0:
                    break
                if served == 0 and now > resend:
                    client.send(count_msg)
                    resend = now + 0.5
                for msg in client.receive():
                    kind = msg.get_type()
                    if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and msg.seq < len(items):
                        client.send(items[msg.seq].to_message(TARGET, 1))
                        served += 1
                        if msg.seq == len(items) - 1 and last_sent is None:
                            last_sent = time.monotonic()
                    elif kind == "MISSION_ACK":
                        acked = int(msg.type)
        finally:
            sitl.kill()
            client.close()
        if acked == dialect.MAV_MISSION_ACCEPTED:
            self.expected_s = time.monotonic() - start
        return {
            "variant": variant,
            "mode": "at_commit" if at_commit else "uniform",
            "kill_after_s": time.monotonic() - start,
            "items_served": served,
            "acked": acked,
        }

    def check(
        self, before: dict[str, bytes], after: dict[str, bytes], sent: dict[str, Any]
    ) -> list[str]:
        old, _ = load_mission(before, TARGET)
        new, _ = load_mission(after, TARGET)
        if same_items(new, old) or same_items(new, as_stored(upload_mission(sent["variant"]))):
            return []
        return [f"mission of {len(new)} items is neither the old ({len(old)}) nor the new one"]


def campaign_keys(seed: int) -> tuple[SigningKey, SigningKey]:
    """The run's keys A and B (from its seed: a run is reproducible, and never the user's)."""
    rng = random.Random(f"kill9 keys {seed}")
    return SigningKey(rng.randbytes(32)), SigningKey(rng.randbytes(32))


@dataclass
class KeyChange:
    name: str = "key"
    keys: tuple[SigningKey, SigningKey] = field(default_factory=lambda: campaign_keys(0))
    install_s: float = 0.05
    """How long an install takes (updated with each one confirmed before its kill): the
    uniform kills fall within 1.5 times that, so most land inside the install."""
    after_tmp_s: float = 0.015
    """About one fsynced write: a kill this soon after the ``.tmp`` appears lands inside
    the write or just after the rename."""
    count: int = 0
    flash_dir: Path | None = None

    def drive(self, sitl: Sitl, rng: random.Random) -> dict[str, Any]:
        assert self.flash_dir is not None
        self.count += 1
        old = sitl.key
        new = self.keys[1] if old == self.keys[0] else self.keys[0]
        at_write = self.count % 2 == 0
        kill_after_s = rng.uniform(0.0, 1.5 * self.install_s)
        kill_after_tmp_s = rng.uniform(0.0, self.after_tmp_s)
        addr = ("127.0.0.1", sitl.api_base + TARGET - 1)
        outcome: dict[int, Any] = {}
        done_at: list[float] = []

        def install() -> None:
            outcome.update(install_key({TARGET: addr}, new, old, attempts=3, timeout_s=0.5))
            done_at.append(time.monotonic())

        prefix = "." + signing_document(TARGET) + "."
        tmp_seen_at: float | None = None
        worker = threading.Thread(target=install, daemon=True)
        start = time.monotonic()
        worker.start()
        try:
            while True:
                now = time.monotonic()
                if not at_write and now - start >= kill_after_s:
                    break
                if at_write:
                    if tmp_seen_at is None and any(
                        n.startswith(prefix) and n.endswith(".tmp")
                        for n in os.listdir(self.flash_dir)
                    ):
                        tmp_seen_at = now
                    if tmp_seen_at is not None and now - tmp_seen_at >= kill_after_tmp_s:
                        break
                    if now - start > 3.0 or (done_at and tmp_seen_at is None):
                        break  # (no write seen: the install failed, or the write was missed)
        finally:
            killed_at = time.monotonic()
            sitl.kill()
        worker.join(5.0)
        confirmed = bool(outcome.get(TARGET) and outcome[TARGET].ok)
        if confirmed and done_at[0] <= killed_at:
            self.install_s = done_at[0] - start
        return {
            "old": old.key_id_hex,
            "new": new.key_id_hex,
            "mode": "at_write" if at_write else "uniform",
            "kill_after_s": round(killed_at - start, 4),
            "tmp_seen_after_s": None if tmp_seen_at is None else round(tmp_seen_at - start, 4),
            "confirmed_before_kill": bool(done_at and done_at[0] <= killed_at and confirmed),
        }

    def check(
        self, before: dict[str, bytes], after: dict[str, bytes], sent: dict[str, Any]
    ) -> list[str]:
        name = signing_document(TARGET)
        record = load_signing(after, TARGET)
        problems = []
        stored = record.key.key_id_hex if record.key is not None else None
        if record.corrupt or stored not in (sent["old"], sent["new"]):
            problems.append(f"{name}: key {stored} (corrupt {record.corrupt}) neither old nor new")
        elif stored == sent["old"] and before.get(name) != after.get(name):
            problems.append(f"{name} changed but still holds the old key")
        for doc in set(before) | set(after):
            if doc != name and before.get(doc) != after.get(doc):
                problems.append(f"{doc} changed by a key change")
        return problems


ACTIONS: dict[str, Callable[[], Action]] = {
    "params": ParamBurst,
    "mission": MissionUpload,
    "key": KeyChange,
}


def answers_param_read(sitl: Sitl, key: SigningKey, timeout_s: float = 5.0) -> bool:
    """Vehicle ``TARGET`` answers a PARAM_REQUEST_READ signed with ``key``."""
    client = Client(sitl, key)
    try:
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                client.send(dialect.MAVLink_param_request_read_message(TARGET, 1, b"", 0))
                next_send = time.monotonic() + 0.5
            if any(m.get_type() == "PARAM_VALUE" for m in client.receive()):
                return True
        return False
    finally:
        client.close()


def prime(sitl: Sitl) -> None:
    """Make vehicle 1 store its parameters and a mission (a first boot keeps its scenario
    values in RAM only): one PARAM_SET of a burst parameter and a whole upload, acknowledged."""
    client = Client(sitl)
    definition, values = burst_params()[0]
    items = upload_mission(0)
    deadline = time.monotonic() + 30.0
    echoed = acked = False
    next_send = 0.0
    try:
        while not (echoed and acked) and time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                next_send = time.monotonic() + 1.0
                if not echoed:
                    client.send(
                        dialect.MAVLink_param_set_message(
                            TARGET, 1, definition.name.encode(), values[0],
                            dialect.MAV_PARAM_TYPE_REAL32,
                        )
                    )  # fmt: skip
                if not acked:
                    client.send(dialect.MAVLink_mission_count_message(TARGET, 1, len(items), 0))
            for msg in client.receive():
                kind = msg.get_type()
                if kind == "PARAM_VALUE" and msg.param_id == definition.name:
                    echoed = True
                elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and msg.seq < len(items):
                    client.send(items[msg.seq].to_message(TARGET, 1))
                elif kind == "MISSION_ACK":
                    acked = int(msg.type) == dialect.MAV_MISSION_ACCEPTED
    finally:
        client.close()
    if not (echoed and acked):
        raise RuntimeError("priming failed: no PARAM_SET echo or mission ACK")


def run(iterations: int, seed: int, actions: list[str], flash_dir: Path) -> dict[str, Any]:
    rng = random.Random(seed)
    keys = campaign_keys(seed)
    workloads = [ACTIONS[name]() for name in actions]
    flash_dir.mkdir(parents=True, exist_ok=True)
    log_dir = flash_dir.parent
    key_file = log_dir / "key-a.key"
    write_key_file(key_file, keys[0], force=True)
    for workload in workloads:
        if isinstance(workload, KeyChange):
            workload.keys, workload.flash_dir = keys, flash_dir
    results: list[dict[str, Any]] = []
    problems_total = 0
    started = time.monotonic()

    def boot() -> Sitl:
        """The SITL on the folder, signing with the key vehicle ``TARGET`` stores (A on a
        first boot, which provisions it)."""
        stored = load_signing(snapshot(flash_dir), TARGET).key
        return Sitl(flash_dir, log_dir, key_file, stored or keys[0])

    def other(key: SigningKey) -> SigningKey:
        return keys[1] if key == keys[0] else keys[0]

    sitl = boot()
    if not snapshot(flash_dir).get(param_document(TARGET)):
        prime(sitl)
        sitl.kill()
        sitl = boot()
    refuse_check = False
    for i in range(iterations):
        action = workloads[i % len(workloads)]
        record: dict[str, Any] = {"iteration": i, "action": action.name}
        record["tmp_after_boot"] = temp_files(flash_dir)
        record["answers"] = answers_param_read(sitl, sitl.key)
        if refuse_check:  # (the previous iteration changed keys: the other one is refused)
            record["refuses_other_key"] = not answers_param_read(sitl, other(sitl.key), 1.5)
        before = snapshot(flash_dir)
        sent = action.drive(sitl, rng)
        after = snapshot(flash_dir)
        record["tmp_after_kill"] = len(temp_files(flash_dir))
        problems = common_checks(before, after) + action.check(before, after, sent)
        if record["tmp_after_boot"]:
            problems.append(f".tmp left after the boot: {record['tmp_after_boot']}")
        if not record["answers"]:
            problems.append("the FC did not answer PARAM_REQUEST_READ after the boot")
        if not record.get("refuses_other_key", True):
            problems.append("the FC answered a PARAM_REQUEST_READ signed with the other key")
        record.update(
            {k: v for k, v in sent.items() if k != "sent"}, changed=before != after,
            problems=problems,
        )  # fmt: skip
        stored = load_signing(after, TARGET).key
        record["stored_key"] = None if stored is None else stored.key_id_hex
        problems_total += len(problems)
        results.append(record)
        print(json.dumps(record), flush=True)
        refuse_check = isinstance(action, KeyChange)
        sitl = boot()  # the next boot (also the last iteration's check)
    final_tmp = temp_files(flash_dir)
    final_answers = answers_param_read(sitl, sitl.key)
    final_refuses = not refuse_check or not answers_param_read(sitl, other(sitl.key), 1.5)
    sitl.kill()
    problems_total += bool(final_tmp) + (not final_answers) + (not final_refuses)
    by_action = {}
    for name in actions:
        rows = [r for r in results if r["action"] == name]
        by_action[name] = {
            "iterations": len(rows),
            "changed": sum(r["changed"] for r in rows),
            "tmp_after_kill": sum(r["tmp_after_kill"] for r in rows),
            "kills_with_tmp": sum(r["tmp_after_kill"] > 0 for r in rows),
        }
        if name == "key":
            by_action[name]["new_key_stored"] = sum(r["stored_key"] == r["new"] for r in rows)
            by_action[name]["confirmed_before_kill"] = sum(r["confirmed_before_kill"] for r in rows)
            by_action[name]["write_seen"] = sum(r["tmp_seen_after_s"] is not None for r in rows)
    return {
        "iterations": iterations,
        "seed": seed,
        "problems": problems_total,
        "tmp_after_boot": sum(len(r["tmp_after_boot"]) for r in results) + len(final_tmp),
        "by_action": by_action,
        "wall_s": round(time.monotonic() - started, 1),
        "results": results,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--actions", default=",".join(ACTIONS), help="comma-separated, cycled")
    parser.add_argument("--flash-dir", type=Path, help="default: a new temporary folder")
    parser.add_argument("--json", type=Path, help="write the summary here")
    args = parser.parse_args(argv)
    actions = [a for a in args.actions.split(",") if a]
    unknown = [a for a in actions if a not in ACTIONS]
    if unknown or args.iterations < 1:
        parser.error(f"unknown actions {unknown} (known: {list(ACTIONS)}) or iterations < 1")
    with tempfile.TemporaryDirectory(prefix="kill9-") as tmp:
        flash_dir = args.flash_dir or Path(tmp) / "flash"
        summary = run(args.iterations, args.seed, actions, flash_dir)
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1) + "\n")
    brief = {k: v for k, v in summary.items() if k != "results"}
    print(json.dumps(brief, indent=1))
    return 0 if summary["problems"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
