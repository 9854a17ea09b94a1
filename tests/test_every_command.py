"""Every command of common.xml's MAV_CMD list, once, to a follower flying in formation.

Each is either ACCEPTED and does what the MAVLink spec says (the table below, its effect
asserted), or refused - UNSUPPORTED, DENIED, TEMPORARILY_REJECTED or FAILED - with a
STATUSTEXT saying why and the vehicle's state unchanged: mode, intended mode, armed, what
the vehicle was asked to do, the mission and its current item, home, origin, parameters
and message intervals. The follower is the real FC endpoint on the fake vehicle
(``formation_sitl.testing.endpoint``) at simulated time: deterministic and fast, a fresh
one per command. Parameters are each command's ``default`` in pymavlink's common.xml
(else 0), as a client filling in nothing would send them. (PROTOCOL_VERSION, id 300, is
not in pymavlink 2.4.50's XML: the dialect decodes it as UNKNOWN_300, docs/protocol.md 6.7.)
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pymavlink
import pytest
from pymavlink.dialects.v20 import common
from test_fc_modes import fly_mission

from firmware_model.fc import telemetry as tm
from firmware_model.mavlink import dialect
from firmware_model.modes import Phase
from formation_sitl.testing.endpoint import FcStack, booted, of_type, status_texts

D = dialect
COMMON_XML = Path(pymavlink.__file__).parent / "dialects" / "v20" / "common.xml"
COMMANDS = {
    value: entry.name
    for value, entry in common.enums["MAV_CMD"].items()
    if not entry.name.endswith("ENUM_END")
}
REFUSED = {
    D.MAV_RESULT_UNSUPPORTED,
    D.MAV_RESULT_DENIED,
    D.MAV_RESULT_TEMPORARILY_REJECTED,
    D.MAV_RESULT_FAILED,
}


def _defaults() -> dict[int, list[float]]:
    out: dict[int, list[float]] = {}
    for entry in ET.parse(COMMON_XML).getroot().iter("entry"):
        name, value = entry.get("name", ""), entry.get("value")
        if not name.startswith("MAV_CMD_") or value is None:
            continue
        params = [0.0] * 7
        for param in entry.findall("param"):
            default = param.get("default")
            if default is not None:
                params[int(param.get("index", "1")) - 1] = float(default)
        out[int(value)] = params
    return out


DEFAULTS = _defaults()


def flying(tmp_path: Path) -> FcStack:
    """A follower in MISSION on its formation orbit, the ellipse streaming."""
    stack = booted(tmp_path)
    fly_mission(stack[2])
    return stack


def snapshot(stack: FcStack) -> dict[str, object]:
    fc, vehicle, _ = stack
    return {
        "mode": fc.mode_state.mode,
        "flight mode": fc._mode_pair(),
        "armed": fc.mode_state.armed,
        "behaviour": vehicle.behaviour,
        "requests": [c[0] for c in vehicle.calls],
        "mission": fc.missions.items,
        "current": fc.missions.current_seq,
        "home": fc.home_m,
        "origin": fc.geodetic_origin,
        "params": dict(fc.params.values),
        "intervals": {m: fc.telemetry.interval_s(m) for m in tm.DEFAULT_RATES_HZ},
    }


def send(stack: FcStack, command: int) -> tuple[list[int], list]:
    """The command's ACK results (IN_PROGRESS first for a long one) and every reply."""
    _, _, gcs = stack
    out = gcs.command(command, *DEFAULTS.get(command, [0.0] * 7))
    out += gcs.run(gcs.now + 0.2, ellipse=True)
    return [a.result for a in of_type(out, "COMMAND_ACK") if a.command == command], out


def _has(out: list, kind: str) -> bool:
    return bool(of_type(out, kind))


# The commands a flying follower accepts with these parameters, and what each must do.
ACCEPTED = {
    D.MAV_CMD_NAV_LOITER_UNLIM: lambda s, out: s["mode"] is Phase.HOLD,  # here: hover
    D.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda s, out: s["mode"] is Phase.RTL,
    D.MAV_CMD_NAV_LAND: lambda s, out: s["mode"] is Phase.LAND,
    D.MAV_CMD_DO_PAUSE_CONTINUE: lambda s, out: s["mode"] is Phase.HOLD,  # p1 0: pause
    D.MAV_CMD_DO_SET_MISSION_CURRENT: lambda s, out: s["mode"] is Phase.MISSION,
    D.MAV_CMD_MISSION_START: lambda s, out: s["mode"] is Phase.MISSION,
    D.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: None,  # p1 0: "do nothing", state unchanged
    D.MAV_CMD_GET_HOME_POSITION: lambda s, out: _has(out, "HOME_POSITION"),
    D.MAV_CMD_GET_MESSAGE_INTERVAL: lambda s, out: _has(out, "MESSAGE_INTERVAL"),
    D.MAV_CMD_SET_MESSAGE_INTERVAL: None,  # HEARTBEAT (id 0) at its default: unchanged
    D.MAV_CMD_REQUEST_MESSAGE: lambda s, out: _has(out, "HEARTBEAT"),  # id 0
    D.MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda s, out: _has(out, "UNKNOWN_300"),  # (below)
    D.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda s, out: _has(out, "AUTOPILOT_VERSION"),
}


def test_the_list_is_common_xmls() -> None:
    assert len(COMMANDS) >= 150 and set(ACCEPTED) <= set(COMMANDS)
    assert DEFAULTS[D.MAV_CMD_NAV_WAYPOINT][0] == 0.0  # (defaults parsed from the XML)


@pytest.mark.parametrize("command", sorted(COMMANDS), ids=lambda c: COMMANDS[c])
def test_each_command_is_accepted_doing_its_spec_or_refused_changing_nothing(
    tmp_path: Path, command: int
) -> None:
    stack = flying(tmp_path)
    before = snapshot(stack)
    results, out = send(stack, command)
    assert results, f"{COMMANDS[command]}: no COMMAND_ACK"
    after = snapshot(stack)
    if command in ACCEPTED:
        if command == D.MAV_CMD_NAV_LAND:  # a long command: progress, then the end
            assert results[0] == D.MAV_RESULT_IN_PROGRESS
        else:
            assert results == [D.MAV_RESULT_ACCEPTED], (COMMANDS[command], status_texts(out))
        effect = ACCEPTED[command]
        if effect is None:
            assert after == before, COMMANDS[command]
        else:
            assert effect(after, out), (COMMANDS[command], after)
        return
    assert len(results) == 1 and results[0] in REFUSED, (COMMANDS[command], results)
    assert status_texts(out), f"{COMMANDS[command]}: refused without saying why"
    assert after == before, COMMANDS[command]
