"""Client side of the MAVLink command protocol (COMMAND_LONG), with the FC's commands.

A command is sent with ``confirmation`` 0 and, on every retry, the next confirmation
number (the vehicle answers a retransmission from its record instead of acting twice).
``ack_timeout_s`` without a COMMAND_ACK: send again, up to ``retries`` times. An ACK with
MAV_RESULT_IN_PROGRESS (take-off, landing) switches to the longer ``progress_timeout_s``
between progress reports, until the final ACK or ``long_timeout_s`` in all; silence in
between is answered by sending the command again (the vehicle replies IN_PROGRESS for the
running command). A rejection's reason comes from the STATUSTEXT the vehicle sends with it.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from dataclasses import dataclass

from firmware_model.mavlink import Message, dialect
from firmware_model.mavlink.statustext_join import StatusTextJoiner
from firmware_model.mission import MAX_ALTITUDE_M
from gcs.operator.connection import VEHICLE_COMPID, OperatorConnection
from gcs.operator.results import CommandResult
from gcs.vehicles import MODE_NAMES

ACCEPTED = dialect.MAV_RESULT_ACCEPTED
IN_PROGRESS = dialect.MAV_RESULT_IN_PROGRESS
FORCE_DISARM = 21196.0
REASON_WAIT_S = 0.1
"""How long a rejection waits for the STATUSTEXT with its reason."""

MODE_BY_NAME = {name: value for value, name in MODE_NAMES.items()}


def result_name(code: int | None) -> str:
    if code is None:
        return "no ACK"
    entry = dialect.enums["MAV_RESULT"].get(code)
    return entry.name.removeprefix("MAV_RESULT_") if entry else f"result {code}"


def mode_number(mode: str | int) -> int:
    """A FORMATION_CUSTOM_MODE by name (case-insensitive) or number; ValueError otherwise."""
    if isinstance(mode, bool):
        raise ValueError(f"mode {mode!r}")
    if isinstance(mode, int):
        if mode not in MODE_NAMES:
            raise ValueError(f"mode {mode}: not a FORMATION_CUSTOM_MODE ({_modes()})")
        return mode
    text = str(mode).strip().upper()
    if text.isdigit():
        return mode_number(int(text))
    if text not in MODE_BY_NAME:
        raise ValueError(f"mode {mode!r}: not a FORMATION_CUSTOM_MODE ({_modes()})")
    return MODE_BY_NAME[text]


def _modes() -> str:
    return ", ".join(f"{n} = {v}" for v, n in sorted(MODE_NAMES.items()))


@dataclass(frozen=True)
class CommandTiming:
    """Timeouts [s] and retries of the command client."""

    ack_timeout_s: float = 1.0
    retries: int = 5
    progress_timeout_s: float = 3.0
    """After IN_PROGRESS: silence this long -> send the command again."""
    long_timeout_s: float = 120.0
    """Whole duration allowed for a long-running command (take-off, landing)."""


@dataclass(frozen=True)
class Command:
    """A MAV_CMD with its seven parameters."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    label: str

    @classmethod
    def of(cls, command: int, label: str, *params: float) -> Command:
        values = [float(p) for p in params] + [0.0] * (7 - len(params))
        return cls(command, tuple(values), label)  # type: ignore[arg-type]


def arm(force: bool = False) -> Command:
    return Command.of(dialect.MAV_CMD_COMPONENT_ARM_DISARM, "arm", 1.0, FORCE_DISARM * force)


def disarm(force: bool = False) -> Command:
    return Command.of(
        dialect.MAV_CMD_COMPONENT_ARM_DISARM, "disarm", 0.0, FORCE_DISARM if force else 0.0
    )


def takeoff(altitude_m: float | None = None) -> Command:
    """NAV_TAKEOFF to ``altitude_m`` (None: the vehicle's TKO_ALT)."""
    alt = math.nan if altitude_m is None else float(altitude_m)
    if altitude_m is not None and not (math.isfinite(alt) and 0 < alt <= MAX_ALTITUDE_M):
        raise ValueError(f"takeoff altitude {altitude_m!r} m must be in (0, {MAX_ALTITUDE_M:g}]")
    return Command.of(
        dialect.MAV_CMD_NAV_TAKEOFF, "takeoff", 0, 0, 0, math.nan, math.nan, math.nan, alt
    )


def start_formation(first_item: int = 0) -> Command:
    return Command.of(dialect.MAV_CMD_MISSION_START, "start", float(first_item), 0.0)


def land() -> Command:
    return Command.of(dialect.MAV_CMD_NAV_LAND, "land", 0, 0, 0, math.nan, math.nan, math.nan, 0)


def set_mode(mode: str | int) -> Command:
    number = mode_number(mode)
    return Command.of(
        dialect.MAV_CMD_DO_SET_MODE,
        f"mode {MODE_NAMES[number]}",
        float(dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
        float(number),
    )


def hold() -> Command:
    """DO_SET_MODE HOLD: hover where the vehicle is (on the ground: nothing to do)."""
    return set_mode("HOLD")


def return_to_launch() -> Command:
    """NAV_RETURN_TO_LAUNCH: fly back over home at the current altitude and land there."""
    return Command.of(dialect.MAV_CMD_NAV_RETURN_TO_LAUNCH, "rtl")


def reboot() -> Command:
    return Command.of(dialect.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, "reboot", 1.0)


class CommandClient:
    """Commands to the vehicles of one connection."""

    def __init__(self, conn: OperatorConnection, timing: CommandTiming | None = None) -> None:
        self.conn = conn
        self.timing = timing or CommandTiming()
        self.compid = VEHICLE_COMPID

    def _message(self, sysid: int, cmd: Command, confirmation: int) -> Message:
        return dialect.MAVLink_command_long_message(
            sysid, self.compid, cmd.command, confirmation % 256, *cmd.params
        )

    async def send(self, sysid: int, cmd: Command, *, wait: bool = True) -> CommandResult:
        """Send ``cmd`` to ``sysid``; with ``wait`` a long command is followed to its end."""
        t = self.timing
        loop = asyncio.get_running_loop()
        conn = self.conn

        def for_this(msg: Message) -> bool:
            if msg.get_type() == "STATUSTEXT":
                return True
            return msg.command == cmd.command and msg.target_system in (0, conn.sysid)

        with conn.subscribe(sysid, ("COMMAND_ACK", "STATUSTEXT"), for_this) as sub:
            confirmation = 0
            conn.send(sysid, self._message(sysid, cmd, confirmation))
            in_progress = False
            percent = 0
            started = loop.time()
            sends = 1
            reason = ""
            texts = StatusTextJoiner()
            while True:
                timeout = t.progress_timeout_s if in_progress else t.ack_timeout_s
                msg = await sub.get(timeout)
                if msg is None:
                    if in_progress and loop.time() - started > t.long_timeout_s:
                        return CommandResult(
                            False,
                            IN_PROGRESS,
                            f"{cmd.label}: not finished after {t.long_timeout_s:g} s",
                        )
                    if not in_progress and sends > t.retries:
                        return CommandResult(
                            False, None, f"{cmd.label}: no COMMAND_ACK after {sends} tries"
                        )
                    confirmation += 1
                    sends += 1
                    conn.send(sysid, self._message(sysid, cmd, confirmation))
                    continue
                if msg.get_type() == "STATUSTEXT":
                    reason = _joined(texts, msg) or reason
                    continue
                result = int(msg.result)
                if result == IN_PROGRESS:
                    in_progress = True
                    percent = int(msg.progress)
                    if not wait:
                        return CommandResult(True, IN_PROGRESS, f"{cmd.label}: in progress")
                    if loop.time() - started > t.long_timeout_s:
                        return CommandResult(
                            False,
                            IN_PROGRESS,
                            f"{cmd.label}: not finished after {t.long_timeout_s:g} s ({percent} %)",
                        )
                    continue
                if result == ACCEPTED:
                    return CommandResult(True, result, f"{cmd.label}: accepted")
                if not reason:
                    end = loop.time() + REASON_WAIT_S
                    while not reason and (left := end - loop.time()) > 0:
                        extra = await sub.get(left)
                        if extra is not None and extra.get_type() == "STATUSTEXT":
                            reason = _joined(texts, extra)
                detail = f"{cmd.label}: {result_name(result)}" + (f" ({reason})" if reason else "")
                return CommandResult(False, result, detail)

    async def send_many(
        self, sysids: Sequence[int], cmd: Command, *, wait: bool = True
    ) -> dict[int, CommandResult]:
        """``cmd`` to every vehicle of ``sysids`` at once."""
        results = await asyncio.gather(*(self.send(s, cmd, wait=wait) for s in sysids))
        return dict(zip(sysids, results, strict=True))


def _joined(texts: StatusTextJoiner, msg: Message) -> str:
    """The text ``msg`` completes (chunks joined by id), stripped; "" if incomplete."""
    text = texts.add(msg)
    return text.strip() if text is not None else ""


def param_text(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()
