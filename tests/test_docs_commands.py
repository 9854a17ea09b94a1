"""Every command the README and docs/*.md mark runnable is run as written and must succeed.

A fenced block whose info string is ``sh runnable`` is a sequence of shell commands, one
per line (a trailing backslash continues a line). The conventions, also stated in the
README:

* One test per file. Its runnable blocks run in file order, in one fresh temporary working
  directory, each line with ``bash -o pipefail -c`` (so ``&&``, pipes and comments work as
  in a shell, and every command of a pipeline must succeed), and must exit 0.
* A line ending in ``&`` is a service (``formation sitl``, ``formation gcs``): started in
  the background, waited for until it prints its ``... ready`` line, kept for the file's
  later lines and blocks, then stopped with SIGINT (Ctrl-C) after the file's last block; it
  must exit 0 then. No output may contain a traceback.
* Ports: the ``FORMATION_*`` port variables (``formation_cli/ports.py``) point every default
  at a free block of the test's own, and the literal default ports a command spells
  (14540-14549, 14550, 18570-18579, 51001, 8080) are moved into the same block.
* After the operator quick start's ``formation cmd arm && formation cmd start`` the test
  also watches the fleet (issue 14, row 2): every vehicle reaches FORMATION and stays there
  for longer than both failsafe timeouts.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from sitl_harness import free_port_block

from firmware_model.mavlink import dialect, make_mav

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```sh runnable\s*$")
COMMAND_TIMEOUT_S = 300.0
SERVICE_READY_TIMEOUT_S = 180.0
READY = re.compile(r"\bready\b")
MAX_VEHICLES = 100
"""The largest fleet a documented command starts (README: twenty formations)."""
FORMATION_MODE = dialect.FORMATION_CUSTOM_MODE_MISSION  # started by MISSION_START
STAY_S = 8.0
"""Longer than FS_ELL_TIMEOUT (1 s) and FS_GCS_TIMEOUT (5 s)."""


@dataclass(frozen=True)
class Command:
    file: Path
    line: int
    text: str

    @property
    def service(self) -> bool:
        return self.text.rstrip().endswith("&")

    @property
    def where(self) -> str:
        return f"{self.file.relative_to(ROOT)}:{self.line}"


def runnable_commands(path: Path) -> list[Command]:
    """The commands of every ``sh runnable`` block of ``path``, in order."""
    commands: list[Command] = []
    inside = False
    pending, start = "", 0
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not inside:
            inside = bool(FENCE.match(line))
            continue
        if line.startswith("```"):
            inside = False
            continue
        if not pending:
            start = number
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1].strip() + " "
            continue
        text = _strip_comment(pending + line.strip()).strip()
        pending = ""
        if text:
            commands.append(Command(path, start, text))
    return commands


def _strip_comment(line: str) -> str:
    """The line without its shell comment: a ``#`` outside quotes, at the start or after a
    blank."""
    quote = None
    for k, ch in enumerate(line):
        if quote is not None:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (k == 0 or line[k - 1].isspace()):
            return line[:k]
    return line


FILES_WITH_COMMANDS = [p for p in DOCS if runnable_commands(p)]


# --------------------------------------------------------------------------- ports


@dataclass(frozen=True)
class Ports:
    """The test's own ports: every default the documented commands use, moved here."""

    base: int

    @property
    def api(self) -> int:
        return self.base

    @property
    def local(self) -> int:
        return self.base + MAX_VEHICLES

    @property
    def gcs(self) -> int:
        return self.base + 2 * MAX_VEHICLES

    @property
    def vicon(self) -> int:
        return self.gcs + 1

    @property
    def view(self) -> int:
        return self.gcs + 2

    @classmethod
    def block(cls) -> Ports:
        return cls(free_port_block(2 * MAX_VEHICLES + 3))

    def environment(self) -> dict[str, str]:
        return {
            "FORMATION_API_BASE": str(self.api),
            "FORMATION_LOCAL_BASE": str(self.local),
            "FORMATION_GCS_PORT": str(self.gcs),
            "FORMATION_VICON_PORT": str(self.vicon),
            "FORMATION_VIEW_PORT": str(self.view),
        }

    def literal(self, port: int) -> int:
        """A documented default port moved into the block (others unchanged)."""
        if 14540 <= port <= 14549:
            return self.api + port - 14540
        if 18570 <= port <= 18579:
            return self.local + port - 18570
        return {14550: self.gcs, 51001: self.vicon, 8080: self.view}.get(port, port)

    def rewrite(self, command: str) -> str:
        return re.sub(r"\b\d{4,5}\b", lambda m: str(self.literal(int(m.group()))), command)


def test_the_literal_ports_move_into_the_block() -> None:
    ports = Ports(30000)
    assert ports.rewrite("formation gcs --view-port 8080 --vehicles 100") == (
        f"formation gcs --view-port {ports.view} --vehicles 100"
    )
    assert ports.rewrite("udpout:127.0.0.1:14541, 14550, 51001") == (
        f"udpout:127.0.0.1:{ports.api + 1}, {ports.gcs}, {ports.vicon}"
    )


# --------------------------------------------------------------------------- running


@dataclass
class Service:
    command: Command
    process: subprocess.Popen
    lines: list[str] = field(default_factory=list)
    ready: threading.Event = field(default_factory=threading.Event)

    def read(self) -> None:
        for line in self.process.stdout:
            self.lines.append(line.rstrip())
            if READY.search(line):
                self.ready.set()
        self.ready.set()

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


class DocRun:
    """The services and the working directory of one documentation file's commands."""

    def __init__(self, cwd: Path, ports: Ports) -> None:
        self.cwd = cwd
        self.ports = ports
        self.env = {
            **os.environ,
            **ports.environment(),
            "PATH": os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""),
        }
        self.services: list[Service] = []

    def run(self, command: Command) -> None:
        text = self.ports.rewrite(command.text)
        if command.service:
            self.start(command, text.rstrip()[:-1])
            return
        done = subprocess.run(
            ["bash", "-o", "pipefail", "-c", text],
            cwd=self.cwd,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=COMMAND_TIMEOUT_S,
        )
        output = done.stdout + done.stderr
        assert done.returncode == 0, (
            f"{command.where}: `{text}` exited {done.returncode}:\n{output}"
        )
        assert "Traceback" not in output, f"{command.where}: `{text}`:\n{output}"

    def start(self, command: Command, text: str) -> None:
        process = subprocess.Popen(
            ["bash", "-c", f"exec {text}"],
            cwd=self.cwd,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        service = Service(command, process)
        self.services.append(service)
        threading.Thread(target=service.read, daemon=True).start()
        ready = service.ready.wait(SERVICE_READY_TIMEOUT_S)
        assert ready and process.poll() is None, (
            f"{command.where}: `{text}` did not get ready:\n{service.text}"
        )

    def stop(self) -> None:
        """Ctrl-C every service (the last started first); each must exit 0."""
        failures = []
        for service in reversed(self.services):
            if service.process.poll() is None:
                os.killpg(service.process.pid, signal.SIGINT)
            try:
                code = service.process.wait(timeout=60.0)
            except subprocess.TimeoutExpired:
                os.killpg(service.process.pid, signal.SIGKILL)
                code = service.process.wait()
            if code != 0 or "Traceback" in service.text:
                failures.append(
                    f"{service.command.where}: exited {code} after Ctrl-C:\n{service.text}"
                )
        self.services.clear()
        assert not failures, "\n".join(failures)


# --------------------------------------------------------------------------- checks


def fleet_modes(api_base: int, count: int = 5) -> Iterator[dict[int, int]]:
    """The vehicles' latest custom modes, read from their API ports as a non-GCS peer (an
    onboard computer: its heartbeat refreshes no GCS failsafe), once per 0.1 s."""
    socks = []
    mav = make_mav(200, 191)
    hello = dialect.MAVLink_heartbeat_message(
        dialect.MAV_TYPE_ONBOARD_CONTROLLER, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    ).pack(mav)
    for _ in range(count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    parser = {k: make_mav(200, 191) for k in range(count)}
    modes: dict[int, int] = {}
    try:
        last_hello = -1.0
        while True:
            now = time.monotonic()
            if now - last_hello >= 1.0:
                for k, s in enumerate(socks):
                    s.sendto(hello, ("127.0.0.1", api_base + k))
                last_hello = now
            deadline = now + 0.1
            while time.monotonic() < deadline:
                for k, s in enumerate(socks):
                    try:
                        data = s.recv(65535)
                    except BlockingIOError:
                        continue
                    for msg in parser[k].parse_buffer(data) or []:
                        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                            modes[msg.get_srcSystem()] = msg.custom_mode
                time.sleep(0.005)
            yield dict(modes)
    finally:
        for s in socks:
            s.close()


def check_the_fleet_flies(run: DocRun) -> None:
    """Every vehicle reaches FORMATION within 60 s and stays in it for STAY_S."""
    stream = fleet_modes(run.ports.api)
    deadline = time.monotonic() + 60.0
    modes: dict[int, int] = {}
    while time.monotonic() < deadline:
        modes = next(stream)
        if len(modes) == 5 and all(m == FORMATION_MODE for m in modes.values()):
            break
    else:
        pytest.fail(f"not every vehicle reached FORMATION in 60 s: {modes}")
    until = time.monotonic() + STAY_S
    while time.monotonic() < until:
        modes = next(stream)
        assert all(m == FORMATION_MODE for m in modes.values()), (
            f"a vehicle left FORMATION (a failsafe?): {modes}\n"
            + "\n".join(s.text for s in run.services)
        )
    stream.close()


AFTER: dict[tuple[str, str], Callable[[DocRun], None]] = {
    ("docs/operator.md", "formation cmd arm && formation cmd start"): check_the_fleet_flies,
}
"""Checks run after a documented command (file, the command's text)."""


# --------------------------------------------------------------------------- tests


@pytest.mark.parametrize(
    "path", FILES_WITH_COMMANDS, ids=[str(p.relative_to(ROOT)) for p in FILES_WITH_COMMANDS]
)
def test_documented_commands_run_as_written(path: Path, tmp_path: Path) -> None:
    run = DocRun(tmp_path, Ports.block())
    try:
        for command in runnable_commands(path):
            run.run(command)
            check = AFTER.get((str(path.relative_to(ROOT)), command.text))
            if check is not None:
                check(run)
    finally:
        run.stop()


def test_at_least_twenty_documented_commands_are_run() -> None:
    commands = [c for p in DOCS for c in runnable_commands(p)]
    texts = [c.text for c in commands]
    assert len(commands) >= 20, texts
    assert "formation demo --scenario paper --headless --duration 120 --speed 4" in texts
    quick_start = [c.text for c in runnable_commands(ROOT / "docs" / "operator.md")][:7]
    assert quick_start[:2] == [
        "formation sitl --scenario lab --vision mavlink &",
        "formation gcs &",
    ]
    assert "formation cmd arm && formation cmd start" in quick_start
    for key in AFTER:  # every check is attached to a command that exists
        assert key[1] in [c.text for c in runnable_commands(ROOT / key[0])], key


def test_block_parsing_continuations_comments_and_services(tmp_path: Path) -> None:
    doc = tmp_path / "x.md"
    doc.write_text(
        "text\n```sh\nnot runnable\n```\n```sh runnable\n"
        "formation sitl --x 1 &   # a service\n"
        "formation cmd arm \\\n  --vehicle 2\n\n# only a comment\n"
        "echo '# not a comment' | head -1\n```\n"
    )
    commands = runnable_commands(doc)
    assert [c.text for c in commands] == [
        "formation sitl --x 1 &",
        "formation cmd arm --vehicle 2",
        "echo '# not a comment' | head -1",
    ]
    assert [c.service for c in commands] == [True, False, False]
    assert [c.line for c in commands] == [6, 7, 11]
